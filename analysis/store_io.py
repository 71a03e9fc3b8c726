"""Session store -> per-view RGB-D frames + calibration (ISSUE 7 deliverable 1, the store reader).

Reads any session kind (turntable step-and-shoot, continuous turntable rotation, continuous
moving-platform recording) from either camera (D435i, Kinect v2) through
:class:`phenorig.store.SessionReader`. Frames are loaded lazily, one view at a time, so a 36-view
1280x720 session never sits in memory as a whole.

View selection:
- step-and-shoot turntable (camera extra field ``stop_index``): one frame per stop, the last one
  recorded at the stop (the table has settled longest);
- otherwise with a turntable angle (camera extra ``angle_deg`` or the ``turntable`` stream,
  interpolated in host time): a frame every ``turntable_step_deg``;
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


def _turntable_angles(reader: SessionReader, cam_stream: Any, frame_t: np.ndarray) -> np.ndarray | None:
    if "angle_deg" in cam_stream.fields:
        a = cam_stream["angle_deg"][:].astype(np.float64)
        if np.all(np.isfinite(a)):
            return a
    if "turntable" in reader.streams:
        tt = reader.stream("turntable")
        if len(tt) >= 1 and "angle_deg" in tt.fields:
            t = tt.t_host_ns.astype(np.float64)
            a = tt["angle_deg"][:].astype(np.float64)
            ok = np.isfinite(a)
            if ok.sum() >= 1:
                return np.interp(frame_t.astype(np.float64), t[ok], np.unwrap(a[ok], period=360.0))
    return None


def open_session(
    store_path: str | Path, camera: str | None = None, turntable_step_deg: float = 10.0, min_views: int = 1
) -> Session:
    """Open ``store_path`` for reconstruction.

    Raises:
        phenorig.store.StoreError: not a store, damaged (from SessionReader).
        NoCameraStreamError: no camera stream, the named camera is absent, or it has no depth.
        TooFewViewsError: fewer than ``min_views`` frames / stops.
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
    frame_t = s.t_host_ns
    angles = _turntable_angles(reader, s, frame_t)
    kind = reader.kind
    if "stop_index" in s.fields:
        stops = s["stop_index"][:].astype(np.int64)
        last = {int(v): i for i, v in enumerate(stops) if v >= 0}  # the last frame at each stop
        selected = np.array([last[k] for k in sorted(last)], dtype=np.int64)
    elif angles is not None:
        # continuous rotation: the first frame past every turntable_step_deg of rotation
        rel = np.abs(angles - angles[0])
        targets = np.arange(0, min(rel.max(), 360 - 1e-6) + 1e-9, turntable_step_deg)
        selected = np.unique(np.searchsorted(rel, targets - 1e-6))  # the first frame at or past each step
        selected = selected[selected < n]
    else:
        selected = np.arange(n, dtype=np.int64)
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
        angles_deg=None if angles is None else angles[selected],
        has_color="color" in s.fields,
        info={"camera_info": dict(s.attrs.get("info") or {}), "frames": n},
    )
