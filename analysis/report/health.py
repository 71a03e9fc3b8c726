"""Recording health of one session: what the daemon counted while recording, read back from the store.

Nothing is dropped silently while recording (ARCHITECTURE.md "Daemon"): each stream carries its drop
count in its attributes and the ``events`` stream holds reconnects and gaps. A scientist reading a
campaign report months later needs those next to the traits, because a plant whose camera
reconnected twice mid-turn has fewer views and its traits deserve less trust. This module turns
them into one plain dict (JSON-serialisable) that :mod:`phenorig.analysis.batch` stores next to a
session's outputs (``session.json``) and the report renders.
"""

from __future__ import annotations

import json
from collections import Counter
from typing import Any

import numpy as np

#: event kinds that count as a gap in the recording (the daemon's supervisor writes these)
GAP_KINDS = ("gap", "stall", "timeout")
#: event kinds that count as a device reconnect
RECONNECT_KINDS = ("reconnect", "reconnected")


def _drop_count(attrs: dict[str, Any]) -> tuple[int, dict[str, int]]:
    """Total drops and drops by reason from a stream's attributes, whatever the nesting."""
    total = 0
    reasons: dict[str, int] = {}
    for key, value in attrs.items():
        if "drop" not in key.lower():
            continue
        if isinstance(value, bool):
            continue
        if isinstance(value, int | float):
            total = max(total, int(value))
        elif isinstance(value, dict):
            for reason, n in value.items():
                if isinstance(n, int | float) and not isinstance(n, bool):
                    if reason in ("total", "n", "count"):
                        total = max(total, int(n))
                    else:
                        reasons[str(reason)] = reasons.get(str(reason), 0) + int(n)
    total = max(total, sum(reasons.values()))
    return total, reasons


def _intervals(t_ns: np.ndarray) -> dict[str, float | None]:
    """Rate and the longest interval between samples (an unscheduled pause shows up here)."""
    if t_ns.size < 2:
        return {"rate_hz": None, "max_interval_s": None}
    dt = np.diff(np.sort(t_ns.astype(np.int64))) / 1e9
    span = float(dt.sum())
    return {
        "rate_hz": float((t_ns.size - 1) / span) if span > 0 else None,
        "max_interval_s": float(dt.max()),
    }


def _event_dicts(reader: Any) -> list[dict[str, Any]]:
    events = []
    for ev in reader.events():
        ev = dict(ev)
        data = ev.get("data")
        if isinstance(data, str) and data:
            try:
                ev["data"] = json.loads(data)
            except json.JSONDecodeError:
                pass  # keep the raw text; the report shows it as is
        events.append(ev)
    return events


def session_health(reader: Any) -> dict[str, Any]:
    """Per-stream samples, drops, rate and longest interval; event counts (reconnects, gaps).

    ``reader`` is a :class:`phenorig.store.SessionReader`. Returns a JSON-serialisable dict:
    ``{"status", "streams": {name: {samples, drops, drop_reasons, rate_hz, max_interval_s}},
    "events": {kind: n}, "reconnects", "gaps", "drops", "notable_events": [...]}``.
    """
    streams: dict[str, dict[str, Any]] = {}
    for name in reader.streams:
        if name == "events":
            continue
        s = reader.stream(name)
        n = len(s)
        reasons = dict(getattr(s, "dropped", {}) or {})
        drops = int(sum(reasons.values())) if reasons else _drop_count(dict(s.attrs))[0]
        entry: dict[str, Any] = {"samples": int(n), "drops": drops, "drop_reasons": reasons}
        entry.update(_intervals(np.asarray(s["t_host_ns"][:]) if n else np.zeros(0, np.int64)))
        streams[name] = entry
    events = _event_dicts(reader) if "events" in reader.streams else []
    kinds = Counter(str(ev.get("kind", "")) for ev in events)
    notable = [
        {k: ev.get(k) for k in ("t_utc_ns", "kind", "message") if k in ev}
        for ev in events
        if str(ev.get("kind", "")) not in ("start", "stop", "info")
    ]
    return {
        "status": str(reader.status),
        "streams": streams,
        "events": dict(kinds),
        "reconnects": int(sum(kinds[k] for k in RECONNECT_KINDS)),
        "gaps": int(sum(kinds[k] for k in GAP_KINDS)),
        "drops": int(sum(v["drops"] for v in streams.values())),
        "notable_events": notable[:50],
    }
