// The SLAT walker's page: the marker disc and the live advice from walk.json.
"use strict";
(function () {
  const advice = document.getElementById("advice");
  const marker = document.getElementById("marker");
  const step = document.getElementById("step");
  let version = -1;

  async function poll() {
    try {
      const r = await fetch("walk.json", {cache: "no-store"});
      const st = await r.json();
      if (st.version !== version) {
        version = st.version;
        marker.style.background = st.marker;
        // textContent, never innerHTML: the text is the rig's, shown as text
        advice.textContent = st.ended ? "The walk is over. " + st.advice
          : st.done ? "Every camera is known: you can stop. " + st.advice : st.advice;
        step.textContent = (st.ended ? "ended at step " : "step ") + st.step + " of " + st.steps;
        document.body.dataset.version = String(version);
        document.body.dataset.done = String(st.done);
      }
    } catch (e) {
      step.textContent = "the rig is not answering (the walk may have ended)";
    }
    setTimeout(poll, 500);
  }

  document.body.addEventListener("click", () => {
    if (document.documentElement.requestFullscreen) {
      document.documentElement.requestFullscreen().catch(() => {});
    }
    // keep the screen on while it is carried, where the browser allows it
    if (navigator.wakeLock) navigator.wakeLock.request("screen").catch(() => {});
  });
  poll();
})();
