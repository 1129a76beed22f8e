"""The layering of design.md section 2, checked two ways: import-linter's contracts (declared in
pyproject.toml) and an AST walk of every module, which also catches imports inside functions."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# For each package, the project packages it must never import (design section 2).
BANNED = {
    "drivers": {"mocks", "calibrate", "track", "rig"},
    "calibrate": {"mocks", "rig", "track"},
    "track": {"mocks", "rig", "calibrate"},
    "rig": {"mocks"},
    "mocks": {"rig", "calibrate", "track"},
}
# track may use only these bottom-layer modules of drivers.
TRACK_MAY_USE = {"drivers.errors", "drivers.validate", "drivers.files"}


def violations(root: Path) -> list[str]:
    bad = []
    for pkg, banned in BANNED.items():
        for f in sorted((root / pkg).rglob("*.py")):
            tree = ast.parse(f.read_text(), filename=str(f))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for n in names:
                    top = n.split(".")[0]
                    rel = f.relative_to(root)
                    track_bad = pkg == "track" and top == "drivers" and n not in TRACK_MAY_USE
                    if top in banned or track_bad:
                        bad.append(f"{rel}:{node.lineno} imports {n}")
                    elif top == "rerun" and rel.as_posix() not in ("rig/viz.py",) \
                            and not rel.as_posix().startswith("rig/viz_"):
                        bad.append(f"{rel}:{node.lineno} imports rerun outside rig/viz")
    return bad


def test_ast_layering_holds():
    assert violations(ROOT) == []


def test_ast_checker_catches_a_violation(tmp_path):
    for pkg in BANNED:
        (tmp_path / pkg).mkdir()
    (tmp_path / "drivers" / "x.py").write_text("def f():\n    from rig.config import load\n")
    (tmp_path / "track" / "y.py").write_text("import drivers.camera\nimport rerun\n")
    assert violations(tmp_path) == [
        "drivers/x.py:2 imports rig.config",
        "track/y.py:1 imports drivers.camera",
        "track/y.py:2 imports rerun outside rig/viz",
    ]


def test_import_linter_contracts_kept():
    exe = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(exe)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "broken" in proc.stdout and " 0 broken" in proc.stdout
