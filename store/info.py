"""``phenorig store info``: what a session store holds, in numbers."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from phenorig.store._fs import dir_bytes
from phenorig.store.reader import SessionReader

#: an interval longer than this many median intervals counts as a gap
GAP_FACTOR = 3.0


def stream_summary(reader: SessionReader, path: str) -> dict[str, Any]:
    """Samples, duration, rate, gaps, drops, bytes and compression ratio of one stream."""
    s = reader.stream(path)
    n = len(s)
    t = s.t_host_ns if n else np.empty(0, dtype=np.int64)
    out: dict[str, Any] = {"stream": path, "role": s.role, "samples": n}
    duration = float(t[-1] - t[0]) / 1e9 if n > 1 else 0.0
    out["duration_s"] = duration
    if n > 1:
        dt = np.diff(t)
        med = float(np.median(dt))
        out["rate_hz"] = 1e9 / med if med > 0 else None
        gaps = dt > GAP_FACTOR * med if med > 0 else np.zeros(0, dtype=bool)
        out["gaps"] = int(gaps.sum())
        out["longest_gap_s"] = float(dt.max()) / 1e9
    else:
        out.update(rate_hz=None, gaps=0, longest_gap_s=0.0)
    out["dropped"] = sum(s.dropped.values())
    out["dropped_by_reason"] = s.dropped
    raw = 0
    for name, (dtype, shape) in s.fields.items():
        itemsize = 0 if dtype == "str" else np.dtype(dtype).itemsize
        raw += n * itemsize * int(np.prod(shape, dtype=np.int64))
    disk = sum(dir_bytes(reader.path / path / f) for f in s.fields)
    out["bytes_raw"] = raw
    out["bytes_on_disk"] = disk
    out["compression_ratio"] = raw / disk if disk else None
    return out


def store_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Summary of a whole store (root attributes plus one entry per stream)."""
    reader = SessionReader(path)
    streams = [stream_summary(reader, p) for p in reader.streams]
    raw = sum(s["bytes_raw"] for s in streams)
    disk = dir_bytes(Path(reader.path))
    return {
        "path": str(reader.path),
        "session_id": reader.session_id,
        "kind": reader.kind,
        "status": reader.status,
        "reason": reader.attrs.get("reason", ""),
        "start_utc": reader.attrs.get("start_utc"),
        "stop_utc": reader.attrs.get("stop_utc"),
        "host": reader.attrs.get("host"),
        "software_version": reader.attrs.get("software_version"),
        "metadata": reader.metadata,
        "schema_version": reader.attrs["phenorig"]["schema_version"],
        "streams": streams,
        "events": len(reader.events()),
        "bytes_on_disk": disk,
        "compression_ratio": raw / disk if disk else None,
    }
