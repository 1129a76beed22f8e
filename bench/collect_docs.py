"""Assemble ``docs/benchmarks.md`` from the per-topic results in ``docs/benchmarks/*.md``.

    .venv/bin/python bench/collect_docs.py

Each topic file holds the numbers one benchmark measured and the command that made them; this
only concatenates them (in pipeline order) under one index, so the numbers stay where the
benchmark wrote them.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.files import write_text  # noqa: E402

ORDER = ["heads", "record", "render", "intrinsics", "extrinsics", "slat", "slat_bk", "slat_isam2",
         "distributed",
         "coverage", "coverage_bound", "coverage_angle", "demo"]


def main() -> None:
    folder = ROOT / "docs" / "benchmarks"
    topics = sorted(folder.glob("*.md"), key=lambda p: (ORDER.index(p.stem) if p.stem in ORDER
                                                        else len(ORDER), p.stem))
    parts = ["# Benchmarks\n",
             "Accuracy and speed targets are measured here, never asserted as wall-clock limits "
             "in tests. Each section was written by its benchmark's run and states the command "
             "that produced it and the load of the machine at the time (a 2-core machine "
             "shared with other work; CPU time per item is the figure that does not depend on "
             "the load). The per-topic sources are in `docs/benchmarks/`; this file is "
             "assembled by `.venv/bin/python bench/collect_docs.py`.\n",
             "\n".join(f"- [{p.stem}](#{p.stem})" for p in topics) + "\n"]
    for p in topics:
        text = p.read_text(encoding="utf-8").strip()
        # Demote the topic's headings one level under this file's title.
        text = "\n".join("#" + ln if ln.startswith("#") else ln for ln in text.splitlines())
        # Links and images relative to docs/benchmarks/ must stay valid one folder up.
        text = re.sub(r"\]\((?!https?:|#|/)([^)]+)\)", r"](benchmarks/\1)", text)
        parts.append(f'<a id="{p.stem}"></a>\n\n{text}\n')
    write_text(ROOT / "docs" / "benchmarks.md", "\n".join(parts))
    print(f"wrote docs/benchmarks.md from {len(topics)} topics")


if __name__ == "__main__":
    main()
