"""Session store -> per-view RGB-D frames + calibration (ISSUE 7 deliverable 1, the store reader).

Reads any session kind (turntable step-and-shoot, continuous turntable rotation, continuous
moving-platform recording) from either camera (D435i, Kinect v2) through
:class:`phenorig.store.SessionReader`. Frames are loaded lazily, one view at a time, so a 36-view
1280x720 session never sits in memory as a whole.

View selection:
- step-and-shoot turntable (camera extra field ``stop_index``): one frame per stop, the last one
  recorded at the stop (the table has settled longest);
- continuous rotation (camera extra ``angle_deg``, or the ``turntable`` stream interpolated at each
  frame's time, clock fit applied): ``360 / turntable_step_deg`` views evenly by angle on the first
  turn (:mod:`phenorig.analysis.reconstruct.continuous`, which also decides turntable vs platform);
- moving platform: every frame (the platform stage selects by travelled distance, seed 003).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phenorig.analysis.deproject import CameraModel
from phenorig.analysis.errors import NoCameraStreamError, TooFewViewsError
from phenorig.store import SessionReader


@dataclass
class View:
    """One RGB-D frame: ``color`` HxWx3 uint8 RGB (or None), ``depth`` HxW uint16 raw units."""

    index: int  # sample index in the camera stream
    t_host_ns: int
    depth: np.ndarray
    color: np.ndarray | None
    angle_deg: float | None = None


@dataclass
class Session:
    """A session opened for reconstruction: camera model, frame index, angles, pose streams."""

    path: Path
    reader: SessionReader
    kind: str
    camera: str
    model: CameraModel
    frame_t_ns: np.ndarray
    selected: np.ndarray  # indices into the camera stream of the views to use
    angles_deg: np.ndarray | None  # per selected view, or None when there is no turntable
    has_color: bool
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def session_id(self) -> str:
        return self.reader.session_id

    @property
    def config(self) -> dict[str, Any]:
        return self.reader.config

    @property
    def metadata(self) -> dict[str, Any]:
        return self.reader.metadata

    def __len__(self) -> int:
        return len(self.selected)

    def view(self, k: int) -> View:
        """The k-th selected view, read from disk now."""
        i = int(self.selected[k])
        s = self.reader.stream(f"cameras/{self.camera}")
        color = s["color"][i] if self.has_color else None
        return View(
            index=i,
            t_host_ns=int(self.frame_t_ns[i]),
            depth=s["depth"][i],
            color=color,
            angle_deg=None if self.angles_deg is None else float(self.angles_deg[k]),
        )

    def stream_names(self) -> list[str]:
        return self.reader.streams


def _complete_framesets(s: Any) -> np.ndarray:
    """Bool per frame: the device delivered colour and depth (the ``missing`` mask of
    docs/store-format.md; the slot of a missing image holds zeros, which must not pass for data).
    Stores without the field (the simulator's, older daemons') count as complete."""
    if "missing" not in s.fields:
        return np.ones(len(s), dtype=bool)
    return (s["missing"][:].astype(np.uint8) & 0b011) == 0


def open_session(
    store_path: str | Path, camera: str | None = None, turntable_step_deg: float = 10.0, min_views: int = 1,
    continuous: Any = None,
) -> Session:
    """Open ``store_path`` for reconstruction.

    ``continuous``: a :class:`~phenorig.analysis.reconstruct.continuous.ContinuousParams` for
    continuous sessions (default: ``360 / turntable_step_deg`` views per turn).

    Raises:
        phenorig.store.StoreError: not a store, damaged (from SessionReader).
        NoCameraStreamError: no camera stream, the named camera is absent, or it has no depth.
        TooFewViewsError: fewer than ``min_views`` frames / stops.
        TurntableStreamError: a continuous turntable session without angles, or angles not
            covering its frames.
        CalibrationError: the camera's calibration attrs are missing or malformed.
    """
    reader = SessionReader(store_path)
    cams = reader.cameras()
    if not cams:
        msg = (
            f"{store_path}: session has no camera stream (streams: {', '.join(reader.streams) or 'none'}); "
            "reconstruction needs a cameras/<name> stream with depth: record with a camera configured"
        )
        raise NoCameraStreamError(msg)
    if camera is None:
        camera = cams[0]
    elif camera not in cams:
        msg = f"{store_path}: no camera {camera!r}; cameras in this session: {', '.join(cams)} (pass one of them)"
        raise NoCameraStreamError(msg)
    s = reader.stream(f"cameras/{camera}")
    if "depth" not in s.fields:
        msg = f"{store_path}: camera {camera!r} recorded no depth; reconstruction needs depth frames"
        raise NoCameraStreamError(msg)
    model = CameraModel.from_dict(s.attrs.get("calibration") or {}, camera)
    n = len(s)
    if n < min_views:
        msg = f"{store_path}: camera {camera!r} has {n} committed frames, need >= {min_views}; record a longer session"
        raise TooFewViewsError(msg)
    # lazy: store_io must not import the reconstruct package (which imports store_io) at import time
    from phenorig.analysis.reconstruct import continuous as cont

    frame_t = s.t_host_ns
    kind = reader.kind
    stops = s["stop_index"][:].astype(np.int64) if "stop_index" in s.fields else None
    usable = _complete_framesets(s)
    info: dict[str, Any] = {"camera_info": dict(s.attrs.get("info") or {}), "frames": n,
                            "incomplete_framesets": int((~usable).sum())}
    angles = None
    if stops is not None and (stops >= 0).any():
        # step-and-shoot: the last frame at each stop (the table has settled longest)
        last = {int(v): i for i, v in enumerate(stops) if v >= 0 and usable[i]}
        selected = np.array([last[k] for k in sorted(last)], dtype=np.int64)
        a = s["angle_deg"][:].astype(np.float64) if "angle_deg" in s.fields else None
        if a is None or not np.all(np.isfinite(a[selected])):
            track = cont.angle_track(reader)  # the stop's reading: the table stands, clamping is safe
            a = None if track is None else np.interp(frame_t.astype(np.float64), track[0].astype(np.float64), track[1])
        angles = None if a is None else a[selected]
    else:
        # continuous rotation (or a moving platform): reconstruct/continuous.py
        cp = continuous or cont.ContinuousParams(views=max(2, int(round(360.0 / turntable_step_deg))))
        fa = cont.frame_angles(reader, s, cp)
        if cont.require_coverage(fa, str(store_path), cont.expects_turntable(reader.config), cp):
            assert fa is not None
            selected = cont.select_views(fa, cp, usable)
            angles = fa.angle_deg[selected]
            frame_t = fa.t_ns
            info["continuous"] = {"angle_source": fa.source, "time_source": fa.time_source, "views_per_turn": cp.views,
                                  "rotation_deg": round(fa.span_deg(), 3), **fa.info}
        else:
            selected = np.flatnonzero(usable).astype(np.int64)
    if len(selected) < min_views:
        msg = f"{store_path}: only {len(selected)} usable views (need >= {min_views}); record more stops or frames"
        raise TooFewViewsError(msg)
    return Session(
        path=Path(store_path),
        reader=reader,
        kind=kind,
        camera=camera,
        model=model,
        frame_t_ns=frame_t,
        selected=selected,
        angles_deg=angles,
        has_color="color" in s.fields,
        info=info,
    )
