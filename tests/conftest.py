"""Fixtures shared by every test module."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
DATA = SHARED / "data"


def run_rig(*args: str, timeout: float = 120, check: bool = False, env: dict | None = None,
            cwd: str | os.PathLike | None = None) -> subprocess.CompletedProcess:
    """Run the ``rig`` command line in a subprocess (as a user would) and capture its output."""
    e = dict(os.environ)
    e.update(env or {})
    proc = subprocess.run([sys.executable, "-m", "rig.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=e, cwd=cwd)
    if check and proc.returncode != 0:
        raise AssertionError(f"rig {' '.join(map(str, args))} exited {proc.returncode}:\n"
                             f"{proc.stderr}")
    return proc


def assert_one_line_error(proc: subprocess.CompletedProcess, code: int, *needles: str) -> None:
    """A user-facing failure: exit ``code``, one ``error: ...`` line, no traceback."""
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.fixture
def rig():
    return run_rig


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not DATA.is_dir():
        pytest.fail(f"the shared data folder {DATA} is missing (it is laid beside the repo)")
    return DATA
