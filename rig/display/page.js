// The pattern page: shows what state.json says, at 1:1 device pixels, and reports back.
"use strict";
(function () {
  const img = document.getElementById("shown");
  let version = -1;      // state version requested by the server
  let shownVersion = -1; // state version on screen
  let current = null;

  function fit() {
    // One image pixel per device pixel: CSS size = natural size / devicePixelRatio.
    const dpr = window.devicePixelRatio || 1;
    if (img.naturalWidth) {
      img.style.width = (img.naturalWidth / dpr) + "px";
      img.style.height = (img.naturalHeight / dpr) + "px";
    }
  }

  function report(extra) {
    const msg = Object.assign({
      version: shownVersion,
      screen_w: Math.round(screen.width * (window.devicePixelRatio || 1)),
      screen_h: Math.round(screen.height * (window.devicePixelRatio || 1)),
      dpr: window.devicePixelRatio || 1,
      fullscreen: !!document.fullscreenElement,
      t_ms: performance.now(),
    }, extra || {});
    if (current) {
      msg.shown = current.mode;
      if (current.mode === "pattern") msg.scale = current.scale;
      else msg.frame = current.frame;
    }
    return fetch("status", {method: "POST", body: JSON.stringify(msg),
                            headers: {"Content-Type": "application/json"}}).catch(() => {});
  }

  img.addEventListener("load", () => {
    fit();
    // Two animation frames: the image is composited on screen, not only decoded.
    requestAnimationFrame(() => requestAnimationFrame(() => {
      shownVersion = version;
      document.body.dataset.shown = current.mode + ":" + (current.mode === "pattern" ?
        current.scale : current.frame);
      document.body.dataset.version = String(shownVersion);
      report();
    }));
  });
  img.addEventListener("error", () => report({error: "image failed to load"}));

  async function poll() {
    try {
      const r = await fetch("state.json", {cache: "no-store"});
      const st = await r.json();
      if (st.version !== version) {
        version = st.version;
        current = st;
        img.src = (st.mode === "pattern" ? "pattern/" + st.scale : "sequence/" + st.frame) +
          ".png";
      }
    } catch (e) { /* server gone for a moment: keep the last image */ }
    setTimeout(poll, 100);
  }

  document.body.addEventListener("click", () => {
    if (document.documentElement.requestFullscreen) {
      document.documentElement.requestFullscreen().catch(() => {});
    }
  });
  document.addEventListener("fullscreenchange", () => {
    document.body.classList.toggle("fullscreen", !!document.fullscreenElement);
    fit();
    report();
  });
  window.addEventListener("resize", fit);
  poll();
})();
