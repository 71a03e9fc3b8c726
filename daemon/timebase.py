"""Time base of a session: host monotonic clock, one monotonic<->UTC correlation, device clock fits.

Every sample is stamped with the host monotonic clock (``time.monotonic_ns``) on arrival
(CONVENTIONS.md 6); the wall clock is read exactly once per session, in :func:`correlate`, so an
NTP step of the wall clock during a session can never reorder samples or stretch intervals.

Device clocks are stored raw. Per stream, :class:`ClockFit` fits ``t_host = t_dev + offset + drift *
(t_dev - t_ref)`` on the *unwrapped* device time, split into segments at clock jumps:

- librealsense's hardware timestamps come from a 32-bit microsecond counter that wraps every
  2^32 us = 71.6 min, and its "global time" can jump when the device resets or the host clock
  correlation is re-estimated (librealsense issues #5004, #9223). A backward step by close to a
  known 32-bit period is unwrapped; any other discontinuity that *persists* for ``confirm`` samples
  starts a new segment; a transient outlier (a host stall delaying a few frames) is not a jump.
- arrival latency is never negative, so the offset is fitted on the lower envelope of
  ``t_host - t_dev`` (two passes keeping the lower half of residuals), not a plain mean.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

#: 32-bit counters in ns, us and ms: the wrap periods a device clock may have
WRAP_PERIODS_NS = (2**32, 2**32 * 1_000, 2**32 * 1_000_000)


@dataclass(frozen=True)
class ClockCorrelation:
    """One simultaneous reading of the host monotonic clock and UTC (ns), and its uncertainty."""

    monotonic_ns: int
    utc_ns: int
    uncertainty_ns: int

    def to_utc_ns(self, t_monotonic_ns: int | np.ndarray) -> int | np.ndarray:
        return t_monotonic_ns - self.monotonic_ns + self.utc_ns

    def to_dict(self) -> dict[str, int]:
        return asdict(self)


def correlate(samples: int = 9) -> ClockCorrelation:
    """Bracket ``time.time_ns`` between two monotonic readings; keep the tightest bracket."""
    best: tuple[int, int, int] | None = None
    for _ in range(max(samples, 1)):
        a = time.monotonic_ns()
        utc = time.time_ns()
        b = time.monotonic_ns()
        if best is None or b - a < best[2]:
            best = ((a + b) // 2, utc, b - a)
    assert best is not None
    return ClockCorrelation(monotonic_ns=best[0], utc_ns=best[1], uncertainty_ns=max(best[2] // 2, 1))


@dataclass
class _Segment:
    first_sample: int
    wraps_before: int
    dev: list[int] = field(default_factory=list)
    off: list[int] = field(default_factory=list)
    n: int = 0
    stride: int = 1  # keep every stride-th sample once the buffer is full (span stays covered)
    _model: tuple[int, float, float] | None = None  # (t_ref, offset, slope)
    _model_n: int = 0

    def add(self, dev: int, off: int, max_points: int) -> None:
        if self.n % self.stride == 0:
            self.dev.append(dev)
            self.off.append(off)
            if len(self.dev) > max_points:
                self.dev, self.off = self.dev[::2], self.off[::2]
                self.stride *= 2
        self.n += 1

    def fit(self) -> tuple[int, float, float]:
        """(t_ref_ns, offset_ns at t_ref, slope) on the lower envelope of the offsets."""
        if self._model is not None and self.n - self._model_n < max(8, self._model_n // 8):
            return self._model
        d = np.asarray(self.dev, dtype=np.int64)
        o = np.asarray(self.off, dtype=np.float64)
        t_ref = int(d[0])
        x = (d - t_ref).astype(np.float64)
        keep = np.ones(len(x), dtype=bool)
        slope, icpt = 0.0, float(np.median(o))
        for _ in range(3):
            if keep.sum() >= 3 and np.ptp(x[keep]) > 0:
                slope, icpt = np.polyfit(x[keep], o[keep], 1)
            else:
                slope, icpt = 0.0, float(np.min(o[keep]) if keep.any() else icpt)
            resid = o - (icpt + slope * x)
            keep = resid <= np.median(resid)  # latency >= 0: trust the lower half
        resid = o - (icpt + slope * x)
        icpt += float(np.min(resid)) if len(resid) else 0.0  # offset = minimum-latency envelope
        self._model = (t_ref, float(icpt), float(slope))
        self._model_n = self.n
        return self._model

    def predict_offset(self, dev: int) -> float:
        if len(self.dev) < 4:
            return float(np.min(self.off))
        t_ref, icpt, slope = self.fit()
        return icpt + slope * (dev - t_ref)


class ClockFit:
    """Online device->host clock fit of one stream, robust to 32-bit wraps and clock jumps.

    Call :meth:`add` for every stored sample in order (``t_device_ns < 0`` means "no device time";
    the sample still counts for the indices). :meth:`to_dict` gives what the store keeps in the
    stream's ``clock_fit`` attribute; ``unwrap`` in the reader direction is ``raw + period *
    (number of wraps at or before the sample index)``.
    """

    def __init__(self, *, jump_ns: int = 100_000_000, confirm: int = 5, max_points: int = 4096) -> None:
        self.jump_ns = jump_ns
        self.confirm = confirm
        self.max_points = max_points
        self.segments: list[_Segment] = []
        self.wraps: list[int] = []  # sample indices where the raw clock wrapped
        self.wrap_period_ns = 0
        self.jumps = 0
        self.outliers = 0
        self._index = -1
        self._prev: tuple[int, int] | None = None  # (raw device, host)
        self._pending: list[tuple[int, int, int]] = []  # (index, unwrapped dev, offset)

    @property
    def samples(self) -> int:
        return self._index + 1

    def _unwrap(self, raw: int, host: int) -> int:
        if self._prev is not None and raw < self._prev[0]:
            back = self._prev[0] - raw
            expected = host - self._prev[1]  # how far the device clock should have moved forward
            for period in ((self.wrap_period_ns,) if self.wrap_period_ns else WRAP_PERIODS_NS):
                if abs(back + expected - period) < max(self.jump_ns, period // 1000):
                    self.wrap_period_ns = period
                    self.wraps.append(self._index)
                    break
        self._prev = (raw, host)
        return raw + len(self.wraps) * self.wrap_period_ns

    def add(self, t_device_ns: int, t_host_ns: int) -> int:
        """Feed one sample; returns its unwrapped device time (-1 when it has none)."""
        self._index += 1
        if t_device_ns < 0:
            return -1
        dev = self._unwrap(int(t_device_ns), int(t_host_ns))
        off = int(t_host_ns) - dev
        seg = self.segments[-1] if self.segments else None
        if seg is None:
            self.segments.append(_Segment(self._index, len(self.wraps)))
            self.segments[-1].add(dev, off, self.max_points)
            return dev
        if abs(off - seg.predict_offset(dev)) <= self.jump_ns:
            self.outliers += len(self._pending)  # a transient excursion, not a jump
            self._pending.clear()
            seg.add(dev, off, self.max_points)
            return dev
        self._pending.append((self._index, dev, off))
        offs = [p[2] for p in self._pending]
        if len(self._pending) >= self.confirm and max(offs) - min(offs) <= self.jump_ns:
            self.jumps += 1
            first = self._pending[0][0]
            wraps_before = sum(1 for w in self.wraps if w < first)
            new = _Segment(first, wraps_before)
            for _, d, o in self._pending:
                new.add(d, o, self.max_points)
            self.segments.append(new)
            self._pending.clear()
        elif len(self._pending) > self.confirm:
            self._pending.pop(0)
            self.outliers += 1
        return dev

    def device_to_host(self, t_device_unwrapped_ns: int, sample_index: int | None = None) -> int:
        """Host time of an unwrapped device time, using the segment of ``sample_index`` (default: last)."""
        if not self.segments:
            msg = "clock fit has no samples yet"
            raise ValueError(msg)
        seg = self.segments[-1]
        if sample_index is not None:
            for s in self.segments:
                if s.first_sample <= sample_index:
                    seg = s
        return int(round(t_device_unwrapped_ns + seg.predict_offset(t_device_unwrapped_ns)))

    def to_dict(self) -> dict[str, Any]:
        segs = []
        for seg in self.segments:
            t_ref, icpt, slope = seg.fit() if len(seg.dev) >= 2 else (seg.dev[0], float(seg.off[0]), 0.0)
            x = np.asarray(seg.dev, dtype=np.float64) - t_ref
            resid = np.asarray(seg.off, dtype=np.float64) - (icpt + slope * x)
            segs.append(
                {
                    "first_sample": seg.first_sample,
                    "wraps_before": seg.wraps_before,
                    "device_ref_ns": int(t_ref),
                    "offset_ns": int(round(icpt)),
                    "drift_ppm": slope * 1e6,
                    "samples": seg.n,
                    "device_start_ns": int(seg.dev[0]),
                    "device_end_ns": int(seg.dev[-1]),
                    "latency_median_ns": int(np.median(resid)) if len(resid) else 0,
                    "latency_max_ns": int(np.max(resid)) if len(resid) else 0,
                }
            )
        return {
            "model": "t_host_ns = u + offset_ns + drift_ppm*1e-6*(u - device_ref_ns), "
            "u = t_device_ns + wrap_period_ns * (wraps at sample index <= i)",
            "wrap_period_ns": int(self.wrap_period_ns),
            "wraps": list(self.wraps),
            "jumps": self.jumps,
            "outliers": self.outliers,
            "samples": self.samples,
            "segments": segs,
        }
