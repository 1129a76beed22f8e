"""The state folder of a pipeline run: one sub-folder per finished stage, plus an index.

A stage works in ``STATE/<stage>.partial/`` and, when it has finished, the folder is renamed
to ``STATE/<stage>/`` and the index ``STATE/pipeline.json`` is rewritten atomically. So after a
crash or Ctrl-C a stage is either complete (folder + index entry agree) or absent; its partial
folder is discarded on the next run. Each entry records a fingerprint of the stage's inputs
(its configuration and its upstream results), so a stage re-runs when its inputs changed.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any

from drivers.errors import FormatError
from drivers.files import read_json, to_jsonable, write_json

__all__ = ["StateDir", "fingerprint"]

INDEX = "pipeline.json"


def fingerprint(obj: Any) -> str:
    """A stable hash of JSON-able data (numpy allowed)."""
    text = json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class StateDir:
    """The state folder ``root`` of one rig."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.index_path = self.root / INDEX
        self._index = self._load()

    def _load(self) -> dict[str, Any]:
        if not self.index_path.exists():
            return {"format": "rig-state", "version": 1, "stages": {}}
        doc = read_json(self.index_path, kind="pipeline state index")
        if not isinstance(doc, dict) or not isinstance(doc.get("stages"), dict):
            raise FormatError("expected {'stages': {...}} (delete the state folder to start "
                              "over)", file=str(self.index_path))
        return doc

    # -- queries ------------------------------------------------------------------------------
    def entry(self, stage: str) -> dict[str, Any] | None:
        e = self._index["stages"].get(stage)
        if e is None or not (self.root / stage).is_dir():
            return None
        return e

    def is_current(self, stage: str, inputs: str) -> bool:
        """Finished, and with the same input fingerprint as now."""
        e = self.entry(stage)
        return e is not None and e.get("inputs") == inputs

    def result(self, stage: str) -> dict[str, Any]:
        """The stored result (``STATE/<stage>/result.json``) of a finished stage."""
        return read_json(self.root / stage / "result.json", kind=f"{stage} result")

    def folder(self, stage: str) -> Path:
        return self.root / stage

    # -- updates ------------------------------------------------------------------------------
    def begin(self, stage: str) -> Path:
        """A fresh work folder for ``stage`` (a leftover partial one is discarded)."""
        work = self.root / f"{stage}.partial"
        if work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True)
        return work

    def commit(self, stage: str, inputs: str, result: dict[str, Any], seconds: float) -> None:
        """Publish the finished work folder of ``stage`` with its result."""
        work = self.root / f"{stage}.partial"
        write_json(work / "result.json", result)
        final = self.root / stage
        old = self.root / f"{stage}.old"
        if old.exists():
            shutil.rmtree(old)
        if final.exists():
            final.rename(old)
        work.rename(final)
        self._index["stages"][stage] = {"inputs": inputs, "result_hash": fingerprint(result),
                                        "seconds": round(seconds, 3),
                                        "finished_unix": round(time.time(), 3)}
        write_json(self.index_path, self._index)
        if old.exists():
            shutil.rmtree(old)

    def invalidate(self, stage: str) -> None:
        """Forget a stage (its downstream stages re-run since their inputs change)."""
        if self._index["stages"].pop(stage, None) is not None:
            write_json(self.index_path, self._index)
