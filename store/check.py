"""``phenorig store check``: is every committed sample of a store readable?

Checks, per stream and field: the metadata parses, the array holds at least the committed length,
every chunk file covering committed samples exists, and (unless ``decode=False``) every such chunk
decodes. Each problem names the array and the first sample index it affects. Temporary files left
by a killed writer are listed as notes: they are harmless, readers ignore them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import zarr

from phenorig.store import schema
from phenorig.store._fs import PARTIAL_SUFFIX
from phenorig.store.errors import NotAStoreError, StoreError
from phenorig.store.reader import expected_chunk_files, find_streams, open_root, read_json


@dataclass(frozen=True)
class Problem:
    array: str | None
    index: int | None
    message: str

    def __str__(self) -> str:
        where = self.array or "store"
        at = f" at sample {self.index}" if self.index is not None else ""
        return f"{where}{at}: {self.message}"


@dataclass
class CheckReport:
    path: Path
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    samples: dict[str, int] = field(default_factory=dict)
    status: str = ""

    @property
    def ok(self) -> bool:
        return not self.problems


def check_store(path: str | os.PathLike[str], *, decode: bool = True) -> CheckReport:
    """Check a session store; never raises for damage (it is reported), only for a non-store path.

    Raises:
        NotAStoreError: ``path`` is not a phenorig session store at all.
    """
    report = CheckReport(Path(path))
    try:
        root, attrs = open_root(path)
    except NotAStoreError:
        raise
    except StoreError as exc:
        report.problems.append(Problem(None, None, str(exc)))
        return report
    report.status = str(attrs.get("status", ""))
    if report.status == "open":
        report.notes.append("status is 'open': the writer did not close it (crash or still recording); committed samples are intact")
    try:
        streams = find_streams(root)
    except StoreError as exc:
        report.problems.append(Problem(getattr(exc, "array", None), None, str(exc)))
        return report
    group = zarr.open_group(str(root), mode="r")
    for stream, sattrs in streams.items():
        committed = int(sattrs.get("committed", 0))
        report.samples[stream] = committed
        for fname in sattrs[schema.STREAM_KEY]["fields"]:
            _check_array(report, root, group, f"{stream}/{fname}", committed, decode)
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            if name.endswith(PARTIAL_SUFFIX):
                report.notes.append(f"leftover temporary file {Path(dirpath, name).relative_to(root)} (ignored)")
    return report


def _check_array(report: CheckReport, root: Path, group: zarr.Group, name: str, committed: int, decode: bool) -> None:
    meta = root / name / "zarr.json"
    if not meta.exists():
        report.problems.append(Problem(name, 0, "array metadata zarr.json is missing"))
        return
    try:
        doc = read_json(meta, root)
    except StoreError as exc:
        report.problems.append(Problem(name, 0, str(exc)))
        return
    if int(doc["shape"][0]) < committed:
        report.problems.append(Problem(name, int(doc["shape"][0]), f"holds {doc['shape'][0]} samples, {committed} committed"))
        return
    missing = False
    for first, chunk in expected_chunk_files(root / name, doc, committed):
        if not chunk.exists():
            report.problems.append(Problem(name, first, f"chunk file {chunk.relative_to(root)} is missing"))
            missing = True
    if missing or not decode:
        return
    try:
        array = group[name]
    except Exception as exc:  # zarr raises assorted errors on bad metadata
        report.problems.append(Problem(name, 0, f"array does not open: {exc}"))
        return
    chunk_len = int(doc["chunk_grid"]["configuration"]["chunk_shape"][0])
    for first in range(0, committed, chunk_len):
        last = min(first + chunk_len, committed)
        try:
            array[first:last]
        except Exception as exc:  # codec errors on damaged bytes are of many types
            report.problems.append(Problem(name, first, f"chunk with samples {first}..{last - 1} does not decode: {exc}"))
