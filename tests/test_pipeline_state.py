"""The pipeline's state folder: finished stages are skipped on resume, changed inputs re-run,
an interrupted stage leaves nothing that looks finished."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap

import pytest

from rig.pipeline.runner import Stage, run_stages
from rig.pipeline.state import StateDir


def _stages(calls, fail_at=None):
    def make(name):
        def run(ctx):
            calls.append(name)
            if name == fail_at:
                (ctx.work / "half.txt").write_text("half")
                raise RuntimeError("boom")
            (ctx.work / "artifact.txt").write_text(name)
            up = sum(r["value"] for r in ctx.results.values())
            return {"value": ctx.options.get(name, 1) + up}
        return run
    return [Stage("a", make("a"), inputs=lambda o: o.get("a", 1)),
            Stage("b", make("b"), needs=("a",), inputs=lambda o: o.get("b", 1)),
            Stage("c", make("c"), needs=("b",))]


def test_resume_skips_finished(tmp_path):
    calls = []
    r1 = run_stages(_stages(calls), StateDir(tmp_path), {}, resume=False)
    assert calls == ["a", "b", "c"] and r1["c"]["value"] == 1 + 2
    calls.clear()
    r2 = run_stages(_stages(calls), StateDir(tmp_path), {}, resume=True)
    assert calls == [] and r2 == r1
    assert (tmp_path / "b" / "artifact.txt").read_text() == "b"


def test_changed_input_reruns_it_and_downstream(tmp_path):
    calls = []
    run_stages(_stages(calls), StateDir(tmp_path), {}, resume=False)
    calls.clear()
    r = run_stages(_stages(calls), StateDir(tmp_path), {"b": 5}, resume=True)
    assert calls == ["b", "c"]
    assert r["b"]["value"] == 6 and r["c"]["value"] == 1 + 6


def test_no_resume_reruns_everything(tmp_path):
    calls = []
    run_stages(_stages(calls), StateDir(tmp_path), {}, resume=False)
    calls.clear()
    run_stages(_stages(calls), StateDir(tmp_path), {}, resume=False)
    assert calls == ["a", "b", "c"]


def test_failed_stage_leaves_no_result_and_resume_continues(tmp_path):
    calls = []
    with pytest.raises(RuntimeError):
        run_stages(_stages(calls, fail_at="b"), StateDir(tmp_path), {}, resume=False)
    assert calls == ["a", "b"]
    assert not (tmp_path / "b").exists()
    assert "b" not in json.loads((tmp_path / "pipeline.json").read_text())["stages"]
    calls.clear()
    run_stages(_stages(calls), StateDir(tmp_path), {}, resume=True)
    assert calls == ["b", "c"]
    assert not (tmp_path / "b.partial").exists()


def test_killed_mid_stage_then_resumed(tmp_path):
    script = textwrap.dedent(f"""
        import time
        from rig.pipeline.runner import Stage, run_stages
        from rig.pipeline.state import StateDir
        def fast(ctx):
            return {{"value": 1}}
        def slow(ctx):
            (ctx.work / "half.txt").write_text("x")
            print("in-b", flush=True)
            time.sleep(60)
            return {{"value": 2}}
        run_stages([Stage("a", fast), Stage("b", slow, needs=("a",))], StateDir({str(tmp_path)!r}),
                   {{}}, resume=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "in-b"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    state = StateDir(tmp_path)
    assert state.entry("a") is not None and state.entry("b") is None
    calls = []
    stages = [Stage("a", lambda ctx: calls.append("a") or {"value": 1}),
              Stage("b", lambda ctx: calls.append("b") or {"value": 2}, needs=("a",))]
    run_stages(stages, state, {}, resume=True)
    assert calls == ["b"]


def test_corrupt_index_is_format_error(tmp_path):
    (tmp_path / "pipeline.json").write_text("[1, 2]")
    from drivers.errors import FormatError
    with pytest.raises(FormatError, match=r"pipeline\.json"):
        StateDir(tmp_path)


def test_stage_order_checked(tmp_path):
    with pytest.raises(ValueError, match="needs"):
        run_stages([Stage("b", lambda c: {}, needs=("a",))], StateDir(tmp_path), {},
                   resume=False)
