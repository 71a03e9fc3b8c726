"""Continuous-rotation turntable sessions: an angle per camera frame, and the views to fuse (ISSUE 7 d. 3).

A continuous session (store kind ``continuous``: the simulator's ``turntable-continuous`` rig, the
daemon's continuous session with ``continuous.speed_deg_s != 0``) records every camera frame while
the plate turns; there are no stops. Each frame's plate angle comes from:

- the camera stream's ``angle_deg`` extra field, when every value is finite (a per-frame reading,
  as the simulator writes it), else
- the ``turntable`` stream (the daemon polls the position at ``continuous.turntable_poll_hz``,
  10 Hz by default; daemon/session.py ``_run_continuous``), unwrapped at 360 deg and read at each
  frame's time from a robust local straight-line fit of the samples within ``track_window_s``
  (below). Frames outside the stream's time span or inside a gap longer than ``max_gap_s`` get no
  angle: they are counted and left out, never extrapolated.

Turntable sample times: a position sample's ``t_host_ns`` is the arrival of the controller's reply
(drivers/zaber.py stamps the parsed line), not the instant the controller read its encoder. The
delay is a serial round trip plus the daemon's scheduling on a busy host, so it is mostly constant
and sometimes tens of ms long. Measured on a demo session (20 Hz polls, 40 deg/s, 2 shared cores):
sample residuals about a straight line have 0.06 deg typical scatter and every ~13th sample lies
0.4 deg behind it (an ~11 ms late stamp). Interpolating linearly between two neighbouring samples
passes such a late stamp straight into the frames around it (0.4 deg is 1 mm at 15 cm from the
axis, and it differs view to view). The plate turns at a commanded constant speed while frames are
taken (the session waits until it is at speed), so per frame the samples within ``track_window_s``
are fitted by a straight line (Theil-Sen to start: a late stamp at a window's edge has the leverage
to tilt a least-squares start), samples more than ``track_reject_sigma`` robust standard deviations
(1.4826 MAD, floored at ``track_sigma_floor_deg``) off it are dropped and the line is refitted by
least squares: the occasional late stamp is rejected and the scatter averages down over ~20
samples. (On the demo session the frames' angle errors went from up to 0.44 deg to under 0.1 deg,
on one recorded under heavier load, stamps up to 206 ms late, from 2.2 deg to 0.23 deg.) A
constant delay is left in: it turns the whole cloud and costs nothing. Where the window holds fewer than
``track_min_samples`` samples (slow polling, a short session) the neighbours are interpolated as
before. Only samples within the frames' time span are fitted: the session spins the plate up
before the first frame and stops it after the last, and a line through those ramps would bend the
first and last views (measured: 0.18 deg on the last frame of the demo session).

Frame times: a camera frame's ``t_host_ns`` is its arrival on the host (USB transfer and queueing:
tens of ms, jittery). When the stream carries the recorder's device->host clock fit (``clock_fit``
attribute, daemon/timebase.py ``ClockFit.to_dict``), the frame time is its device timestamp mapped
by that fit: the lower envelope of the latency, without the jitter. At 30 deg/s, 15 ms of jitter is
0.45 deg, 1.2 mm at 15 cm from the axis, most of the 2 mm budget; a constant latency only turns the
whole cloud and costs nothing. Colored ICP refines what is left (seed 003, Park et al. 2017).

Selection: ``views`` targets evenly spaced by angle (360 / views, default 36 like step-and-shoot) on
the first turn from the first frame with an angle; per target the frame nearest in angle, within
half a step, among the frames that have an angle and, when ``max_speed_deg_s`` is set, were taken
while the plate turned slower than that (motion blur grows with the speed: at 30 deg/s and a
D435i's ~8 ms exposure a leaf tip 15 cm from the axis moves 0.6 mm during the exposure).
Later turns are not used: the plant sways and the first turn already holds every angle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phenorig.analysis.errors import TurntableStreamError
from phenorig.store.clockfit import fitted_host_times

ANGLE_SOURCES = ("auto", "camera", "turntable")


@dataclass(frozen=True)
class ContinuousParams:
    """How a continuous session's frames are timed, given angles and selected.

    views: views per full turn (360 / views apart); 36 like the step-and-shoot default.
    angle_source: "auto" (the camera's per-frame ``angle_deg`` when complete, else the turntable
        stream), "camera" or "turntable".
    max_gap_s: turntable samples further apart than this do not give an angle for frames between them.
    max_speed_deg_s: frames taken while the plate turned faster are not used (None: no limit).
    min_rotation_deg: a continuous session whose plate turned less than this during the frames is
        not a turntable recording (the daemon polls a turntable on a moving platform too).
    use_clock_fit: time camera frames by their device clock and the stored fit (module doc).
    track_window_s: half width of the window of turntable samples fitted by a line per frame (module
        doc, "Turntable sample times"); 0: plain linear interpolation between the neighbours.
    track_min_samples: fewer samples in the window: interpolate the neighbours instead.
    track_reject_sigma, track_sigma_floor_deg: samples further off the line than this many robust
        standard deviations (floored: 0.01 deg, ~50x a Zaber microstep) are not used.
    """

    views: int = 36
    angle_source: str = "auto"
    max_gap_s: float = 1.0
    max_speed_deg_s: float | None = None
    min_rotation_deg: float = 20.0
    use_clock_fit: bool = True
    track_window_s: float = 0.5
    track_min_samples: int = 5
    track_reject_sigma: float = 3.0
    track_sigma_floor_deg: float = 0.01

    def __post_init__(self) -> None:
        if self.track_window_s < 0 or self.track_min_samples < 2:
            msg = (f"track_window_s must be >= 0 (got {self.track_window_s}) and track_min_samples >= 2 "
                   f"(got {self.track_min_samples})")
            raise ValueError(msg)
        if self.angle_source not in ANGLE_SOURCES:
            msg = f"angle_source {self.angle_source!r} is not one of {', '.join(ANGLE_SOURCES)}"
            raise ValueError(msg)
        if self.views < 2:
            msg = f"continuous views must be >= 2 per turn, got {self.views}"
            raise ValueError(msg)


@dataclass
class FrameAngles:
    """Per camera frame: its time (ns, host clock), plate angle (deg, unwrapped; NaN when unknown)
    and plate speed (deg/s; NaN when unknown), and where they came from."""

    t_ns: np.ndarray
    angle_deg: np.ndarray
    speed_deg_s: np.ndarray
    source: str  # "camera" | "turntable"
    time_source: str  # "t_host_ns" | "clock_fit"
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def covered(self) -> np.ndarray:
        return np.isfinite(self.angle_deg)

    def span_deg(self) -> float:
        a = self.angle_deg[self.covered]
        return float(a.max() - a.min()) if len(a) else 0.0


def _stream_times(stream: Any, use_fit: bool) -> tuple[np.ndarray, str]:
    t = np.asarray(stream.t_host_ns, np.int64)
    fit = stream.attrs.get("clock_fit")
    if use_fit and isinstance(fit, dict) and "t_device_ns" in stream.fields:
        host = fitted_host_times(t, np.asarray(stream["t_device_ns"][:], np.int64), fit)
        if host is not None:
            return host, "clock_fit"
    return t, "t_host_ns"


def angle_track(reader: Any, use_fit: bool = True) -> tuple[np.ndarray, np.ndarray, str] | None:
    """The ``turntable`` stream as (time ns sorted, angle deg unwrapped, time source); None without
    a turntable stream or a finite ``angle_deg`` sample."""
    if "turntable" not in reader.streams:
        return None
    tt = reader.stream("turntable")
    if len(tt) == 0 or "angle_deg" not in tt.fields:
        return None
    t, src = _stream_times(tt, use_fit)
    a = np.asarray(tt["angle_deg"][:], np.float64)
    ok = np.isfinite(a)
    if not ok.any():
        return None
    t, a = t[ok], a[ok]
    order = np.argsort(t, kind="stable")
    t, a = t[order], a[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # one sample per time stamp (drained duplicates)
    t, a = t[keep], a[keep]
    return t, np.unwrap(a, period=360.0), src


def interpolate_angles(frame_t: np.ndarray, track_t: np.ndarray, track_a: np.ndarray, max_gap_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(angle, speed) at ``frame_t`` by linear interpolation of the track; NaN outside its span and
    in gaps longer than ``max_gap_ns``. A single sample gives its angle at its own time only."""
    ft = np.asarray(frame_t, np.int64)
    ang = np.full(len(ft), np.nan)
    spd = np.full(len(ft), np.nan)
    if len(track_t) == 1:
        same = ft == track_t[0]
        ang[same], spd[same] = track_a[0], 0.0
        return ang, spd
    j = np.clip(np.searchsorted(track_t, ft, side="right") - 1, 0, len(track_t) - 2)
    t0, t1 = track_t[j], track_t[j + 1]
    inside = (ft >= track_t[0]) & (ft <= track_t[-1]) & (t1 - t0 <= max_gap_ns)
    w = (ft - t0).astype(np.float64) / (t1 - t0).astype(np.float64)
    a = track_a[j] + w * (track_a[j + 1] - track_a[j])
    v = (track_a[j + 1] - track_a[j]) / ((t1 - t0) * 1e-9)
    ang[inside], spd[inside] = a[inside], v[inside]
    return ang, spd


def fit_track(frame_t: np.ndarray, track_t: np.ndarray, track_a: np.ndarray, ang: np.ndarray, spd: np.ndarray,
              params: ContinuousParams) -> tuple[np.ndarray, np.ndarray, int]:
    """Replace the interpolated (angle, speed) of the frames that have one by a robust local line fit
    of the track samples within ``params.track_window_s`` (module doc, "Turntable sample times").
    Frames without an angle (outside the track, in a gap) stay without one. Returns (angle, speed,
    number of samples rejected as off the line, counted once per sample)."""
    ang, spd = ang.copy(), spd.copy()
    w = int(params.track_window_s * 1e9)
    if w <= 0 or len(track_t) < params.track_min_samples:
        return ang, spd, 0
    ft = np.asarray(frame_t, np.int64)
    has = np.isfinite(ang)
    if not has.any():
        return ang, spd, 0
    # only samples taken while frames were: the session spins the plate up before the first frame
    # and stops it after the last, and a line through the ramps would bend the end views
    t_first, t_last = int(ft[has].min()), int(ft[has].max())
    lo = np.searchsorted(track_t, np.maximum(ft - w, t_first), side="left")
    hi = np.searchsorted(track_t, np.minimum(ft + w, t_last), side="right")
    rejected = np.zeros(len(track_t), bool)
    for i in np.flatnonzero(has):
        a0, a1 = int(lo[i]), int(hi[i])
        if a1 - a0 < params.track_min_samples:
            continue
        x = (track_t[a0:a1] - ft[i]).astype(np.float64) * 1e-9  # s, relative to the frame
        y = track_a[a0:a1]
        if np.ptp(x) <= 0:
            continue
        # start from the Theil-Sen line (median of the pairwise slopes): a late stamp at the window's
        # edge has the leverage to tilt a least-squares start enough to hide itself
        ii, jj = np.triu_indices(len(x), 1)
        dx = x[jj] - x[ii]
        good = dx > 0
        slope = float(np.median((y[jj] - y[ii])[good] / dx[good]))
        icpt = float(np.median(y - slope * x))
        keep = np.ones(len(x), bool)
        for _ in range(4):
            r = y - (icpt + slope * x)
            sigma = max(1.4826 * float(np.median(np.abs(r[keep] - np.median(r[keep])))), params.track_sigma_floor_deg)
            new = np.abs(r) <= params.track_reject_sigma * sigma
            if np.array_equal(new, keep) or new.sum() < params.track_min_samples or np.ptp(x[new]) <= 0:
                keep = new
                break
            keep = new
            slope, icpt = np.polyfit(x[keep], y[keep], 1)
        if keep.sum() < params.track_min_samples or np.ptp(x[keep]) <= 0:
            continue  # the window is mostly outliers: keep the interpolation
        slope, icpt = np.polyfit(x[keep], y[keep], 1)
        ang[i], spd[i] = icpt, slope
        rejected[a0:a1] |= ~keep
    return ang, spd, int(rejected.sum())


def frame_angles(reader: Any, cam_stream: Any, params: ContinuousParams = ContinuousParams()) -> FrameAngles | None:
    """Every camera frame's time, angle and speed (module doc); None when the session has no
    angle source at all (no complete ``angle_deg`` extra and no turntable stream)."""
    ft, tsrc = _stream_times(cam_stream, params.use_clock_fit)
    cam_a = None
    if params.angle_source in ("auto", "camera") and "angle_deg" in cam_stream.fields:
        a = np.asarray(cam_stream["angle_deg"][:], np.float64)
        if len(a) and np.all(np.isfinite(a)):
            cam_a = a
    if params.angle_source == "camera" and cam_a is None:
        msg = "angle_source='camera' but the camera stream has no complete angle_deg field; use angle_source='turntable' or 'auto'"
        raise TurntableStreamError(msg)
    if cam_a is not None:
        ang = np.unwrap(cam_a, period=360.0)
        dt = np.diff(ft).astype(np.float64) * 1e-9
        v = np.diff(ang) / np.where(dt > 0, dt, np.nan)
        spd = np.concatenate([v[:1], 0.5 * (v[1:] + v[:-1]), v[-1:]]) if len(v) else np.zeros(len(ang))
        return FrameAngles(ft, ang, spd, "camera", tsrc, {"frames": len(ft)})
    track = angle_track(reader, params.use_clock_fit)
    if track is None:
        return None
    tt_t, tt_a, tt_src = track
    ang, spd = interpolate_angles(ft, tt_t, tt_a, int(params.max_gap_s * 1e9))
    ang, spd, n_rejected = fit_track(ft, tt_t, tt_a, ang, spd, params)
    info = {
        "frames": len(ft),
        "turntable_samples": len(tt_t),
        "turntable_span_s": [round(float(tt_t[0]) * 1e-9, 3), round(float(tt_t[-1]) * 1e-9, 3)],
        "frames_span_s": [round(float(ft.min()) * 1e-9, 3), round(float(ft.max()) * 1e-9, 3)] if len(ft) else None,
        "turntable_time_source": tt_src,
        "turntable_rotation_deg": round(float(tt_a.max() - tt_a.min()), 3),
        "frames_without_angle": int((~np.isfinite(ang)).sum()),
        "track_window_s": params.track_window_s,
        "turntable_samples_off_the_line": n_rejected,
    }
    return FrameAngles(ft, ang, spd, "turntable", tsrc, info)


def select_views(fa: FrameAngles, params: ContinuousParams = ContinuousParams(),
                 usable: np.ndarray | None = None) -> np.ndarray:
    """Indices of the frames to fuse: one per ``360 / views`` on the first turn (module doc).

    ``usable`` (bool per frame) leaves out framesets whose colour or depth the device did not
    deliver (the store's ``missing`` mask)."""
    ok = fa.covered.copy()
    if usable is not None:
        ok &= usable
    if params.max_speed_deg_s is not None:
        ok &= np.abs(np.nan_to_num(fa.speed_deg_s, nan=np.inf)) <= params.max_speed_deg_s
    fa.info["frames_too_fast"] = int((fa.covered & ~ok).sum())
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return idx
    a = fa.angle_deg[idx]
    direction = 1.0 if a[-1] >= a[0] else -1.0
    rel = (a - a[0]) * direction
    step = 360.0 / params.views
    span = min(float(rel.max()), 360.0 - 0.5 * step)
    targets = np.arange(0.0, span + 0.5 * step, step)
    out, err = [], []
    for tgt in targets:
        d = np.abs(rel - tgt)
        k = int(np.argmin(d))  # ties: the earliest frame (first turn)
        if d[k] <= 0.5 * step + 1e-9 and int(idx[k]) not in out:
            out.append(int(idx[k]))
            err.append(float(d[k]))
    fa.info["views_target"] = len(targets)
    fa.info["max_angle_from_target_deg"] = round(max(err), 4) if err else None
    sel = np.asarray(out, np.int64)
    return sel


def expects_turntable(config: dict[str, Any]) -> bool | None:
    """What the session's config says about the rig: True for a rotating turntable (the simulator's
    ``turntable-continuous`` rig; a daemon continuous session with ``speed_deg_s != 0`` and a
    turntable device), False for a moving platform, None when it does not say."""
    sim_kind = ((config.get("sim") or {}).get("rig") or {}).get("kind")
    if sim_kind in ("turntable-continuous", "turntable", "row"):
        return sim_kind != "row"
    plan = config.get("session_plan") or {}
    if plan.get("kind") == "continuous":
        devices = config.get("devices") or {}
        has_tt = any("zaber" in str(u).split("://", 1)[0] for u in devices.values())
        speed = float(plan.get("speed_deg_s") or 0.0)
        return bool(has_tt and speed != 0.0)
    # the simulator's own [session] kind; a daemon config's session.kind is only its default kind
    sess_kind = (config.get("session") or {}).get("kind")
    if sess_kind in ("turntable-continuous", "row"):
        return sess_kind != "row"
    return None


def require_coverage(fa: FrameAngles | None, store: str, expected: bool | None, params: ContinuousParams) -> bool:
    """Whether ``fa`` makes the session a turntable session; raises when the config says it is one
    (or the plate visibly turned) but the angles are missing or do not cover the frames."""
    if fa is None:
        if expected:
            msg = (
                f"{store}: continuous turntable session without a turntable stream (and no per-frame angle_deg "
                "on the camera): no way to place the views; record it with the turntable connected "
                "(daemon [devices] turntable = zaber://..., polled at continuous.turntable_poll_hz)"
            )
            raise TurntableStreamError(msg)
        return False
    rotated = fa.info.get("turntable_rotation_deg", fa.span_deg())
    if not expected and rotated < params.min_rotation_deg:
        return False  # a platform session that polled a standing turntable
    n, covered = len(fa.t_ns), int(fa.covered.sum())
    if covered == 0:
        msg = (
            f"{store}: the turntable stream ({fa.info.get('turntable_samples')} samples, host time "
            f"{fa.info.get('turntable_span_s')} s) does not cover any of the {n} camera frames (host time "
            f"{fa.info.get('frames_span_s')} s): no frame has an angle. Record the turntable position during the whole "
            f"recording, or, if the clocks differ, re-time the streams; gaps over max_gap_s = {params.max_gap_s} s are not bridged"
        )
        raise TurntableStreamError(msg)
    if fa.span_deg() < params.min_rotation_deg:
        msg = (
            f"{store}: the plate turned only {fa.span_deg():.1f} deg during the {covered} camera frames that have an "
            f"angle ({n - covered} of {n} frames lie outside the turntable stream or in its gaps); a continuous "
            f"turntable session needs a turn: check continuous.speed_deg_s and that the turntable was polled"
        )
        raise TurntableStreamError(msg)
    return True
