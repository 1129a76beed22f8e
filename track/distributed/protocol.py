"""Message schemas of the distributed filter: plain JSON, arrays as raw little-endian bytes.

Every message is one JSON object with a ``"type"``; numeric arrays travel as
``{"dtype": "<f8", "shape": [...], "b64": "..."}`` (the bytes of a C-ordered array), never as
pickles, so a node written in another language could join. :func:`decode` checks the schema and
raises :class:`~drivers.errors.FormatError` on anything malformed: a node drops such a message
(and counts it) instead of crashing.

Types
-----
``bp``     evidence message on one edge of the network junction tree (see ``node.py``):
           ``src``, ``dst`` (node names), ``src_inst``, ``dst_inst`` (clique ids), ``step``,
           ``epoch``, ``version`` (of this content), ``ack`` (last version received from
           ``dst`` on this edge), ``delta`` (evidence, a Gaussian over the separator, or null
           for an acknowledgement only), ``prior`` (the sender's aligned separator prior when it
           is the parent on this edge, else null).
``tick``   the epoch clock: ``step``, ``epoch``, ``epochs`` (epoch ``epochs`` ends the step),
           ``stop`` (bool).
``done``   a node finished an epoch: ``node``, ``step``, ``epoch``, ``report`` (at the end of
           a step: estimates and traffic counters, else null).
"""

from __future__ import annotations

import base64
import json
from typing import Any

import numpy as np

from drivers.errors import FormatError
from track.distributed.gaussian import Canonical

__all__ = ["decode", "decode_canonical", "encode", "encode_array", "encode_canonical"]

_TYPES = {
    "bp": ("src", "dst", "src_inst", "dst_inst", "step", "epoch", "version", "ack", "delta",
           "prior"),
    "tick": ("step", "epoch", "epochs", "stop"),
    "done": ("node", "step", "epoch", "report"),
}
_MAX_DIM = 4096


def encode_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"dtype": "<f8", "shape": list(a.shape), "b64": base64.b64encode(a.tobytes()).decode()}


def decode_array(doc: Any, field: str) -> np.ndarray:
    if not isinstance(doc, dict) or doc.get("dtype") != "<f8":
        raise FormatError(f"expected a float64 array object, got {str(doc)[:60]!r}", field=field)
    shape = doc.get("shape")
    if (not isinstance(shape, list) or len(shape) > 2
            or not all(isinstance(s, int) and 0 <= s <= _MAX_DIM for s in shape)):
        raise FormatError(f"expected a shape of at most 2 sizes, got {shape!r}", field=field)
    try:
        raw = base64.b64decode(doc.get("b64", ""), validate=True)
    except (ValueError, TypeError):
        raise FormatError("expected base64 array bytes", field=field) from None
    n = int(np.prod(shape)) if shape else 1
    if len(raw) != 8 * n:
        raise FormatError(f"expected {8 * n} bytes for shape {shape}, got {len(raw)}", field=field)
    a = np.frombuffer(raw, dtype="<f8").reshape(shape).astype(float)
    if not np.all(np.isfinite(a)):
        raise FormatError("expected finite numbers", field=field)
    return a


def encode_canonical(g: Canonical | None) -> dict[str, Any] | None:
    if g is None:
        return None
    return {"names": list(g.names), "dims": list(g.dims), "eta": encode_array(g.eta),
            "lam": encode_array(g.lam)}


def decode_canonical(doc: Any, field: str) -> Canonical | None:
    if doc is None:
        return None
    if not isinstance(doc, dict):
        raise FormatError("expected a Gaussian object or null", field=field)
    names, dims = doc.get("names"), doc.get("dims")
    if (not isinstance(names, list) or not isinstance(dims, list) or len(names) != len(dims)
            or not all(isinstance(n, str) for n in names)
            or not all(isinstance(d, int) and 0 < d <= _MAX_DIM for d in dims)
            or len(set(names)) != len(names)):
        raise FormatError("expected matching lists of unique block names and sizes", field=field)
    d = sum(dims)
    eta = decode_array(doc.get("eta"), f"{field}.eta")
    lam = decode_array(doc.get("lam"), f"{field}.lam")
    if eta.shape != (d,) or lam.shape != (d, d):
        raise FormatError(f"expected eta ({d},) and lam ({d}, {d}), got {eta.shape} and "
                          f"{lam.shape}", field=field)
    return Canonical(tuple(names), tuple(dims), eta, lam)


def encode(msg: dict[str, Any]) -> bytes:
    """One message dict (``type`` plus its fields; Gaussians as :class:`Canonical`) -> bytes."""
    out = dict(msg)
    for k in ("delta", "prior"):
        if isinstance(out.get(k), Canonical):
            out[k] = encode_canonical(out[k])
    return json.dumps(out, separators=(",", ":")).encode()


def decode(data: bytes) -> dict[str, Any]:
    """Bytes -> a checked message dict (Gaussians decoded); FormatError when malformed."""
    try:
        doc = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        raise FormatError("expected a JSON message") from None
    if not isinstance(doc, dict) or doc.get("type") not in _TYPES:
        raise FormatError(f"expected a message type in {sorted(_TYPES)}, got "
                          f"{str(doc)[:40]!r}")
    for k in _TYPES[doc["type"]]:
        if k not in doc:
            raise FormatError(f"{doc['type']} message without {k!r}", field=k)
    t = doc["type"]
    ints = {"bp": ("src_inst", "dst_inst", "step", "epoch", "version", "ack"),
            "tick": ("step", "epoch", "epochs"), "done": ("step", "epoch")}[t]
    for k in ints:
        if not isinstance(doc[k], int) or isinstance(doc[k], bool):
            raise FormatError(f"expected an integer, got {doc[k]!r}", field=k)
    for k in {"bp": ("src", "dst"), "tick": (), "done": ("node",)}[t]:
        if not isinstance(doc[k], str):
            raise FormatError(f"expected a node name, got {doc[k]!r}", field=k)
    if t == "bp":
        doc["delta"] = decode_canonical(doc["delta"], "delta")
        doc["prior"] = decode_canonical(doc["prior"], "prior")
    if t == "tick" and not isinstance(doc["stop"], bool):
        raise FormatError(f"expected true or false, got {doc['stop']!r}", field="stop")
    if t == "done" and doc["report"] is not None and not isinstance(doc["report"], dict):
        raise FormatError("expected a report object or null", field="report")
    return doc
