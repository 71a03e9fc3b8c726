"""The Kinect v2 frame archive: what libfreenect2 hands out, frame by frame, on disk.

``fake+kinect2:///path/archive`` replays an archive through
:mod:`phenorig.drivers.fakes.pylibfreenect2_fake`, a module with pylibfreenect2's API, so the real
adapter (:mod:`phenorig.drivers.kinect2`) runs against it. The simulator writes archives with
:func:`write_archive`. Format (documented in ``docs/protocols-cameras.md``)::

    archive/                      a directory
      manifest.json               format, version, device (serial, firmware), ir_params,
                                  color_params, fps, has_ir, and one entry per frameset:
                                  {"file": "000000.npz", "color": [timestamp, sequence],
                                   "depth": [timestamp, sequence], "ir": [timestamp, sequence]}
      000000.npz ...              one uncompressed npz per frameset:
                                  color  HxWx4 uint8 BGRX (1920x1080 on the device)
                                  depth  HxW float32 mm (512x424; 0, NaN, inf = invalid)
                                  ir     HxW float32 (512x424), when has_ir

Timestamps are libfreenect2's: uint32 ticks of 0.125 ms; sequences are the device's uint32 frame
counters (colour and depth count independently). Arrays are libfreenect2's own formats so the
adapter's conversions (BGRX -> RGB, float mm -> uint16 mm, invalid -> 0) are what gets tested.

The writer refuses an existing path (CONVENTIONS.md 8) and writes the manifest last, so a
half-written archive is not mistaken for a complete one.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phenorig.drivers.errors import NotARecordingError, RecordingWriteError

FORMAT = "phenorig-kinect2-archive"
VERSION = 1
#: libfreenect2 Frame::timestamp unit
TICK_NS = 125_000
COLOR_SHAPE = (1080, 1920, 4)
DEPTH_SHAPE = (424, 512)


@dataclass(frozen=True)
class IrParams:
    """libfreenect2 ``Freenect2Device::IrCameraParams``; defaults are libfreenect2's built-in values
    (``Freenect2DeviceImpl`` before the device reports its own)."""

    fx: float = 365.456
    fy: float = 365.456
    cx: float = 254.878
    cy: float = 205.395
    k1: float = 0.0905474
    k2: float = -0.26819
    k3: float = 0.0950862
    p1: float = 0.0
    p2: float = 0.0

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> IrParams:
        return cls(**{k: float(v) for k, v in d.items() if k in cls.__dataclass_fields__})


@dataclass(frozen=True)
class ColorParams:
    """libfreenect2 ``Freenect2Device::ColorCameraParams``: pinhole plus the depth->colour mapping
    polynomial (``shift_d``, ``shift_m``, ``mx_*``, ``my_*``) that ``Registration`` evaluates."""

    fx: float = 1081.37
    fy: float = 1081.37
    cx: float = 959.5
    cy: float = 539.5
    shift_d: float = 863.0
    shift_m: float = 52.0
    mx_x3y0: float = 0.0
    mx_x0y3: float = 0.0
    mx_x2y1: float = 0.0
    mx_x1y2: float = 0.0
    mx_x2y0: float = 0.0
    mx_x0y2: float = 0.0
    mx_x1y1: float = 0.0
    mx_x1y0: float = 0.0
    mx_x0y1: float = 0.0
    mx_x0y0: float = 0.0
    my_x3y0: float = 0.0
    my_x0y3: float = 0.0
    my_x2y1: float = 0.0
    my_x1y2: float = 0.0
    my_x2y0: float = 0.0
    my_x0y2: float = 0.0
    my_x1y1: float = 0.0
    my_x1y0: float = 0.0
    my_x0y1: float = 0.0
    my_x0y0: float = 0.0

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ColorParams:
        return cls(**{k: float(v) for k, v in d.items() if k in cls.__dataclass_fields__})


@dataclass(frozen=True)
class ArchiveFrame:
    """One frameset as libfreenect2 delivers it."""

    color: np.ndarray  # HxWx4 uint8 BGRX
    depth: np.ndarray  # HxW float32 mm
    ir: np.ndarray | None
    color_stamp: tuple[int, int]  # (timestamp ticks, sequence)
    depth_stamp: tuple[int, int]
    ir_stamp: tuple[int, int] | None


@dataclass(frozen=True)
class Archive:
    """An opened archive: its manifest, and frames read on demand."""

    path: Path
    serial: str
    firmware: str
    fps: int
    has_ir: bool
    ir_params: IrParams
    color_params: ColorParams
    entries: tuple[dict[str, Any], ...]

    def __len__(self) -> int:
        return len(self.entries)

    def frame(self, i: int) -> ArchiveFrame:
        e = self.entries[i]
        with np.load(self.path / e["file"]) as z:
            color, depth = z["color"], z["depth"]
            ir = z["ir"] if self.has_ir else None
        return ArchiveFrame(
            color=color,
            depth=depth,
            ir=ir,
            color_stamp=(int(e["color"][0]), int(e["color"][1])),
            depth_stamp=(int(e["depth"][0]), int(e["depth"][1])),
            ir_stamp=(int(e["ir"][0]), int(e["ir"][1])) if self.has_ir else None,
        )

    def __iter__(self) -> Iterator[ArchiveFrame]:
        for i in range(len(self)):
            yield self.frame(i)


def ns_to_ticks(t_ns: int) -> int:
    """Device ns to libfreenect2 ticks (0.125 ms), wrapped to uint32 as the device does."""
    return (int(t_ns) // TICK_NS) % 2**32


def write_archive(
    path: str | Path,
    frames: Iterable[tuple],
    ir_params: IrParams | dict[str, float] | None = None,
    color_params: ColorParams | dict[str, float] | None = None,
    *,
    serial: str = "003726334247",
    firmware: str = "4.0.3916.0",
    fps: int = 30,
    sequences: Iterable[int] | None = None,
) -> Path:
    """Write a Kinect v2 archive that ``fake+kinect2://`` replays.

    Args:
        frames: ``(t_device_ns, colour HxWx3 uint8 RGB, depth HxW float32 mm[, ir HxW float32])``;
            stored as the device delivers them (BGRX, ticks of 0.125 ms); all with or all without IR.
        sequences: the device's frame counter per frameset (default 0, 1, 2, ...); gaps make drops.

    Returns:
        ``path``.

    Raises:
        RecordingWriteError: an existing path, a bad shape or dtype, mixed IR / no IR.
    """
    path = Path(path)
    if path.exists():
        msg = f"Kinect archive {path} already exists; remove it or choose another name"
        raise RecordingWriteError(msg)
    ir_p = IrParams.from_dict(ir_params) if isinstance(ir_params, dict) else (ir_params or IrParams())
    color_p = ColorParams.from_dict(color_params) if isinstance(color_params, dict) else (color_params or ColorParams())
    seq_iter = iter(sequences) if sequences is not None else None
    path.mkdir(parents=True)
    entries: list[dict[str, Any]] = []
    has_ir: bool | None = None
    for i, item in enumerate(frames):
        if len(item) not in (3, 4):
            msg = f"frame {i}: expected (t_device_ns, colour, depth[, ir]), got {len(item)} items"
            raise RecordingWriteError(msg)
        t_ns, rgb, depth = item[0], np.asarray(item[1]), np.asarray(item[2])
        ir = np.asarray(item[3]) if len(item) == 4 else None
        if has_ir is None:
            has_ir = ir is not None
        elif has_ir != (ir is not None):
            msg = f"frame {i}: {'no ' if ir is None else ''}IR, unlike frame 0; give IR for all frames or none"
            raise RecordingWriteError(msg)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            msg = f"frame {i}: colour must be HxWx3 uint8 RGB, got {rgb.dtype}{list(rgb.shape)}"
            raise RecordingWriteError(msg)
        for name, arr in (("depth", depth), ("ir", ir)):
            if arr is not None and (arr.ndim != 2 or not np.issubdtype(arr.dtype, np.floating)):
                msg = f"frame {i}: {name} must be HxW float32 (libfreenect2 gives mm as float), got {arr.dtype}{list(arr.shape)}"
                raise RecordingWriteError(msg)
        try:
            seq = int(next(seq_iter)) if seq_iter is not None else i
        except StopIteration:
            msg = f"sequences ran out at frame {i}; give one per frame"
            raise RecordingWriteError(msg) from None
        bgrx = np.empty((*rgb.shape[:2], 4), np.uint8)
        bgrx[..., :3] = rgb[..., ::-1]
        bgrx[..., 3] = 0
        arrays = {"color": bgrx, "depth": depth.astype(np.float32)}
        if ir is not None:
            arrays["ir"] = ir.astype(np.float32)
        name = f"{i:06d}.npz"
        np.savez(path / name, **arrays)
        ticks = ns_to_ticks(t_ns)
        entry: dict[str, Any] = {"file": name, "color": [ticks, seq], "depth": [ticks, seq]}
        if ir is not None:
            entry["ir"] = [ticks, seq]
        entries.append(entry)
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "serial": serial,
        "firmware": firmware,
        "fps": fps,
        "has_ir": bool(has_ir),
        "ir_params": ir_p.to_dict(),
        "color_params": color_p.to_dict(),
        "frames": entries,
    }
    (path / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return path


def read_archive(path: str | Path) -> Archive:
    """Open an archive written by :func:`write_archive`.

    Raises:
        NotARecordingError: ``path`` is not a directory with a valid manifest (names the path).
    """
    path = Path(path)
    manifest_path = path / "manifest.json"
    if not manifest_path.is_file():
        msg = f"{path} is not a Kinect archive: no manifest.json (write one with phenorig.drivers.kinect_archive.write_archive)"
        raise NotARecordingError(msg)
    try:
        m = json.loads(manifest_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        msg = f"{manifest_path} is not a readable Kinect archive manifest: {exc}"
        raise NotARecordingError(msg) from exc
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        msg = f"{manifest_path} is not a Kinect archive manifest (format must be {FORMAT!r})"
        raise NotARecordingError(msg)
    if m.get("version") != VERSION:
        msg = f"{manifest_path}: archive version {m.get('version')!r} is not supported (this reader: {VERSION})"
        raise NotARecordingError(msg)
    try:
        return Archive(
            path=path,
            serial=str(m["serial"]),
            firmware=str(m.get("firmware", "")),
            fps=int(m.get("fps", 30)),
            has_ir=bool(m.get("has_ir", False)),
            ir_params=IrParams.from_dict(m.get("ir_params", {})),
            color_params=ColorParams.from_dict(m.get("color_params", {})),
            entries=tuple(m["frames"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        msg = f"{manifest_path} lacks a field of the Kinect archive format: {exc}"
        raise NotARecordingError(msg) from exc
