"""Applying a stream's stored ``clock_fit``: device time stamps -> host monotonic time.

The daemon fits each stream's device clock to the host clock online (daemon/timebase.py) and
stores the fit as a stream attribute; any reader of the store (analysis, exports) maps device
times through it here, so the formula lives next to the format it reads.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def fitted_host_times(t_host_ns: np.ndarray, t_device_ns: np.ndarray, clock_fit: dict[str, Any]) -> np.ndarray | None:
    """Host times of samples from their device times and a stored ``clock_fit`` (the stream
    attribute of docs/store-format.md, written by daemon/timebase.py:
    ``t_host = u + offset + drift_ppm 1e-6 (u - device_ref)``, ``u = t_device + wrap_period x
    (wraps at sample index <= i)``, the segment of sample i is the last starting at or before i).
    None when the fit is empty or disagrees with the arrival times by more than a second (a fit of
    another clock, or indices that no longer match the samples)."""
    segs = clock_fit.get("segments") or []
    n = len(t_host_ns)
    if not segs or n == 0 or len(t_device_ns) != n:
        return None
    idx = np.arange(n)
    wraps = np.sort(np.asarray(clock_fit.get("wraps") or [], dtype=np.int64))
    period = int(clock_fit.get("wrap_period_ns") or 0)
    u = np.asarray(t_device_ns, np.int64) + period * np.searchsorted(wraps, idx, side="right").astype(np.int64)
    first = np.array([int(s["first_sample"]) for s in segs], np.int64)
    order = np.argsort(first, kind="stable")
    first = first[order]
    off = np.array([int(segs[i]["offset_ns"]) for i in order], np.int64)
    ref = np.array([int(segs[i]["device_ref_ns"]) for i in order], np.int64)
    drift = np.array([float(segs[i]["drift_ppm"]) for i in order]) * 1e-6
    k = np.clip(np.searchsorted(first, idx, side="right") - 1, 0, len(first) - 1)
    host = u + off[k] + np.rint(drift[k] * (u - ref[k]).astype(np.float64)).astype(np.int64)
    valid = np.asarray(t_device_ns) >= 0
    if not valid.any() or np.median(np.abs(t_host_ns[valid] - host[valid])) > 1_000_000_000:
        return None
    # a sample the fit places half a second from its arrival (an unconfirmed clock jump, an outlier
    # the fit skipped) keeps its arrival time
    valid &= np.abs(t_host_ns - host) <= 500_000_000
    return np.where(valid, host, t_host_ns).astype(np.int64)
