"""Names and numbers of the session store format (docs/store-format.md).

Bump :data:`SCHEMA_VERSION` on any change a reader of the previous version would misread; readers
refuse a newer version rather than guess.
"""

from __future__ import annotations

SCHEMA_VERSION = 1
#: root attribute key that marks a directory as a phenorig session store
ROOT_KEY = "phenorig"
#: group attribute key that marks a group as a stream, and holds its description
STREAM_KEY = "phenorig_stream"

SESSION_KINDS = ("turntable", "continuous")
STATUSES = ("open", "complete", "interrupted")

#: every stream carries this field: host monotonic clock at arrival (CONVENTIONS.md 6)
TIME_FIELD = "t_host_ns"
#: fields every camera stream carries besides its images
CAMERA_FIELDS: dict[str, tuple[str, tuple[int, ...]]] = {
    "t_device_ns": ("i8", ()),
    "frame_number": ("i8", ()),
}
#: fields of the events stream
EVENT_FIELDS: dict[str, tuple[str, tuple[int, ...]]] = {
    "t_utc_ns": ("i8", ()),
    "kind": ("str", ()),
    "message": ("str", ()),
    "data": ("str", ()),  # JSON object
}

#: target uncompressed bytes per chunk of a scalar field: 64 Ki int64 samples, so a 200 Hz IMU
#: writes one file per field every 5.5 min, and the one-chunk buffer per field stays small
SCALAR_CHUNK_BYTES = 512 << 10
#: frames per chunk of an image field (several frames per file, lz4 and JPEG both stay fast)
FRAMES_PER_CHUNK = 4
