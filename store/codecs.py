"""Codecs for image fields.

Depth is compressed losslessly (blosc lz4 + bitshuffle: depth maps are smooth, so their high bits
repeat and bit-shuffling makes them compress ~3-5x at memory speed). Colour is JPEG by default,
because lossless colour from two cameras does not fit two cores (issue 2); ``lossless`` selects
blosc zstd + byte shuffle instead.

:class:`JpegCodec` is a Zarr v3 array->bytes codec (name ``phenorig.jpeg``): each chunk holds
several frames, each frame its own JPEG, so a frame decodes independently and the chunk stays one
file. Chunk layout: ``uint32 n``, ``n x uint32`` byte lengths, then the JPEG blobs (little endian).
The codec is registered when :mod:`phenorig.store` is imported.
"""

from __future__ import annotations

import asyncio
import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from zarr.abc.codec import ArrayBytesCodec
from zarr.codecs import BloscCodec, Crc32cCodec, ZstdCodec
from zarr.core.buffer import Buffer, NDBuffer
from zarr.registry import register_codec

if TYPE_CHECKING:
    from zarr.core.array_spec import ArraySpec

JPEG_CODEC_NAME = "phenorig.jpeg"
COLOR_CODECS = ("jpeg", "lossless")


@dataclass(frozen=True)
class JpegCodec(ArrayBytesCodec):
    """JPEG per frame for uint8 arrays of shape (frames, H, W, 3) holding RGB."""

    is_fixed_size = False
    quality: int = 90

    def __init__(self, *, quality: int = 90) -> None:
        if not 1 <= int(quality) <= 100:
            msg = f"JPEG quality must be 1..100, got {quality}"
            raise ValueError(msg)
        object.__setattr__(self, "quality", int(quality))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> JpegCodec:
        return cls(**(data.get("configuration") or {}))

    def to_dict(self) -> dict[str, Any]:
        return {"name": JPEG_CODEC_NAME, "configuration": {"quality": self.quality}}

    def _encode_frames(self, frames: np.ndarray) -> bytes:
        params = [int(cv2.IMWRITE_JPEG_QUALITY), self.quality]
        blobs = []
        for frame in frames:
            # cvtColor, not frame[..., ::-1]: the strided copy costs 30x more (5 ms a 720p frame)
            ok, enc = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), params)
            if not ok:
                msg = "JPEG encoding failed"
                raise ValueError(msg)
            blobs.append(enc.tobytes())
        header = struct.pack(f"<I{len(blobs)}I", len(blobs), *(len(b) for b in blobs))
        return header + b"".join(blobs)

    @staticmethod
    def _decode_frames(data: bytes, shape: tuple[int, ...]) -> np.ndarray:
        (n,) = struct.unpack_from("<I", data, 0)
        if n != shape[0]:
            msg = f"JPEG chunk holds {n} frames, expected {shape[0]}"
            raise ValueError(msg)
        lengths = struct.unpack_from(f"<{n}I", data, 4)
        out = np.empty(shape, dtype=np.uint8)
        offset = 4 + 4 * n
        for i, length in enumerate(lengths):
            blob = np.frombuffer(data, dtype=np.uint8, count=length, offset=offset)
            if len(blob) != length:
                msg = "JPEG chunk is truncated"
                raise ValueError(msg)
            img = cv2.imdecode(blob, cv2.IMREAD_COLOR)
            if img is None or img.shape != shape[1:]:
                msg = f"JPEG frame {i} of the chunk does not decode"
                raise ValueError(msg)
            cv2.cvtColor(img, cv2.COLOR_BGR2RGB, dst=out[i])
            offset += length
        return out

    async def _encode_single(self, chunk_array: NDBuffer, chunk_spec: ArraySpec) -> Buffer | None:
        frames = chunk_array.as_numpy_array()
        data = await asyncio.to_thread(self._encode_frames, frames)
        return chunk_spec.prototype.buffer.from_bytes(data)

    async def _decode_single(self, chunk_bytes: Buffer, chunk_spec: ArraySpec) -> NDBuffer:
        raw = chunk_bytes.to_bytes()
        frames = await asyncio.to_thread(self._decode_frames, raw, tuple(chunk_spec.shape))
        return chunk_spec.prototype.nd_buffer.from_numpy_array(frames)

    def compute_encoded_size(self, input_byte_length: int, _chunk_spec: ArraySpec) -> int:
        raise NotImplementedError  # variable size: zarr only calls this for fixed-size codecs


register_codec(JPEG_CODEC_NAME, JpegCodec)


# Every chunk ends with a CRC-32C (zarr's crc32c codec): blosc happily "decodes" a truncated
# chunk into garbage, so without a checksum damage would read back as plausible numbers.


def checksum() -> Any:
    return Crc32cCodec()


def depth_compressors() -> list[Any]:
    """Lossless depth: blosc lz4 with bit-shuffle (fast enough for 90+ fps on one core)."""
    return [BloscCodec(cname="lz4", clevel=5, shuffle="bitshuffle", typesize=2), checksum()]


def lossless_compressors(typesize: int = 1) -> list[Any]:
    """Lossless general purpose: blosc zstd with byte shuffle."""
    return [BloscCodec(cname="zstd", clevel=3, shuffle="shuffle", typesize=typesize), checksum()]


def scalar_compressors(typesize: int) -> list[Any]:
    """Scalar streams (timestamps, IMU): zstd with byte shuffle; tiny next to the images."""
    return [BloscCodec(cname="zstd", clevel=5, shuffle="shuffle", typesize=max(1, typesize)), checksum()]


def string_compressors() -> list[Any]:
    """Variable-length strings (events): zstd."""
    return [ZstdCodec(level=3), checksum()]


def jpeg_compressors() -> list[Any]:
    """JPEG chunks are already compressed: only the checksum."""
    return [checksum()]
