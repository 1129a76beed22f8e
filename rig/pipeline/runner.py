"""Run a list of stages against a state folder, skipping those that are already current."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.pipeline.state import StateDir, fingerprint

log = logging.getLogger("rig.pipeline")

__all__ = ["Context", "Stage", "run_stages"]


@dataclass
class Context:
    """What a stage sees: the state folder, its own work folder, upstream results, options."""

    state: StateDir
    work: Path
    results: dict[str, dict[str, Any]]
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Stage:
    """A pipeline stage.

    ``inputs(options)`` returns the JSON-able configuration the stage depends on; together with
    the fingerprints of its ``needs`` it decides whether a stored result is still current.
    ``run(ctx)`` does the work in ``ctx.work`` and returns the JSON-able result.
    """

    name: str
    run: Callable[[Context], dict[str, Any]]
    needs: tuple[str, ...] = ()
    inputs: Callable[[dict[str, Any]], Any] = lambda options: None


def run_stages(
    stages: Sequence[Stage], state: StateDir, options: dict[str, Any], *, resume: bool,
    on_stage: Callable[[str, str], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """Run ``stages`` in order; with ``resume``, skip the ones whose inputs are unchanged.

    Returns every stage's result. ``on_stage(name, status)`` is told "skipped", "running" and
    "done" as the run goes.
    """
    results: dict[str, dict[str, Any]] = {}
    keys: dict[str, str] = {}
    for st in stages:
        missing = [n for n in st.needs if n not in keys]
        if missing:
            raise ValueError(f"stage {st.name} needs {missing}, which do not run before it")
        key = fingerprint({"stage": st.name, "inputs": st.inputs(options),
                           "upstream": {n: keys[n] for n in st.needs}})
        if resume and state.is_current(st.name, key):
            results[st.name] = state.result(st.name)
            keys[st.name] = fingerprint({"key": key, "result": results[st.name]})
            log.info("stage %s: up to date, skipped", st.name)
            if on_stage:
                on_stage(st.name, "skipped")
            continue
        if on_stage:
            on_stage(st.name, "running")
        log.info("stage %s: running", st.name)
        t0 = time.monotonic()
        ctx = Context(state, state.begin(st.name), {n: results[n] for n in st.needs}, options)
        result = st.run(ctx)
        state.commit(st.name, key, result, time.monotonic() - t0)
        results[st.name] = result
        keys[st.name] = fingerprint({"key": key, "result": result})
        if on_stage:
            on_stage(st.name, "done")
    return results
