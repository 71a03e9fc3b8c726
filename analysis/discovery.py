"""Finding session stores for a campaign run: local directories or fsspec URLs (issue 9, 1).

A store is a directory whose ``zarr.json`` carries the ``phenorig`` root attribute
(docs/store-format.md), usually named ``*.zarr``; campaign directories are searched a few levels
deep (campaign/plant/date/store.zarr). What the client learns here -- name, campaign, plant,
newest mtime, size -- is all it needs to decide what to skip (resume) and what to start first.
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from phenorig.analysis.errors import NoSessionsError
from phenorig.analysis.export import _safe

log = logging.getLogger(__name__)

#: how deep below an input directory to look for stores (campaign/plant/date/store.zarr)
MAX_DEPTH = 4


@dataclass(frozen=True)
class SessionInput:
    """One discovered session store (what the client knows before any worker opens it)."""

    store: str  #: local path or fsspec URL, as the workers will open it
    name: str  #: output directory name (store name without ``.zarr``, unique within the campaign)
    campaign: str
    session_id: str
    plant_id: str
    mtime: float | None  #: newest file of the store (epoch s); None when the file system has no mtimes
    size_bytes: int = 0  #: bytes of the store: a proxy for its analysis time


def is_url(text: str) -> bool:
    return bool(re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*://", text))


def open_fs(target: str):  # -> (fsspec.AbstractFileSystem, str)
    import fsspec

    if is_url(target):
        return fsspec.core.url_to_fs(target)
    return fsspec.filesystem("file"), os.path.abspath(target)


def _root_attrs(fs, path: str) -> dict[str, Any] | None:
    """The phenorig root attributes of ``path/zarr.json``, or None when it is not a session store."""
    try:
        with fs.open(f"{path.rstrip('/')}/zarr.json", "rb") as f:
            meta = json.load(f)
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    attrs = meta.get("attributes") if isinstance(meta, dict) else None
    if not isinstance(attrs, dict) or "phenorig" not in attrs:
        return None
    inner = attrs["phenorig"]
    return {**attrs, **inner} if isinstance(inner, dict) else attrs


def _mtime(info: dict[str, Any]) -> float | None:
    for key in ("mtime", "LastModified", "last_modified", "updated", "created"):
        v = info.get(key)
        if v is None:
            continue
        if isinstance(v, datetime):
            return v.timestamp()
        if isinstance(v, int | float):
            return float(v)
        if isinstance(v, str):
            try:
                return datetime.fromisoformat(v.replace("Z", "+00:00")).timestamp()
            except ValueError:
                continue
    return None


def store_stat(store: str) -> tuple[float | None, int]:
    """(newest modification time of any file in the store, total bytes).

    The root directory's mtime does not change when a chunk deep inside is rewritten, hence the
    walk. The size orders the work: big sessions start first so that no worker is left with one
    long session at the end (longest-processing-time-first scheduling).
    """
    fs, path = open_fs(store)
    if getattr(fs, "protocol", None) in ("file", ("file", "local")) or not is_url(store):
        newest, size = 0.0, 0
        for root, _dirs, files in os.walk(path):
            for name in files:
                try:
                    st = os.stat(os.path.join(root, name))
                except FileNotFoundError:
                    continue
                newest, size = max(newest, st.st_mtime), size + st.st_size
        return newest or None, size
    infos = list(fs.find(path, detail=True).values())
    times = [_mtime(info) for info in infos]
    known = [t for t in times if t is not None]
    size = int(sum(info.get("size") or 0 for info in infos))
    return (max(known) if known and len(known) == len(times) else None), size


def store_mtime(store: str) -> float | None:
    """Newest modification time of any file in the store (see :func:`store_stat`)."""
    return store_stat(store)[0]


def _walk_stores(fs, path: str, depth: int) -> Iterable[str]:
    if _root_attrs(fs, path) is not None:
        yield path
        return
    if depth <= 0:
        return
    try:
        entries = fs.ls(path, detail=True)
    except (FileNotFoundError, NotADirectoryError):
        return
    for entry in sorted(entries, key=lambda e: e["name"]):
        if entry.get("type") == "directory" and not os.path.basename(entry["name"].rstrip("/")).startswith("."):
            yield from _walk_stores(fs, entry["name"], depth - 1)


def _text(v: Any) -> str:
    return "" if v is None else str(v)


def discover_sessions(inputs: Sequence[str]) -> list[SessionInput]:
    """Every session store named by or found below ``inputs`` (paths or fsspec URLs), deduplicated.

    A store is a directory ending ``.zarr`` whose ``zarr.json`` carries the ``phenorig`` root
    attribute (docs/store-format.md); other directories are searched up to :data:`MAX_DEPTH` deep.
    Raises :class:`NoSessionsError` naming the inputs when nothing is found, and for an input that
    does not exist.
    """
    found: list[tuple[str, str, dict[str, Any], str, str]] = []  # (store for workers, fs path, attrs, campaign, rel)
    seen: set[str] = set()
    for target in inputs:
        fs, path = open_fs(target)
        if not fs.exists(path):
            msg = f"campaign input {target!r} does not exist; pass a campaign directory, a .zarr store or an fsspec URL"
            raise NoSessionsError(msg)
        protocol = fs.protocol[0] if isinstance(fs.protocol, tuple) else fs.protocol
        for p in _walk_stores(fs, path, MAX_DEPTH):
            if not p.rstrip("/").endswith(".zarr"):
                log.warning("%s is a phenorig store but its name does not end in .zarr; analysing it anyway", p)
            key = f"{protocol}://{p}"
            if key in seen:
                continue
            seen.add(key)
            attrs = _root_attrs(fs, p) or {}
            local = protocol in ("file", "local")
            store = p if local else fs.unstrip_protocol(p)
            root = path.rstrip("/")
            inside = p.rstrip("/") != root
            # the campaign directory given is the default campaign; a store given directly: its parent
            default = os.path.basename(root) if inside else os.path.basename(os.path.dirname(root))
            rel = os.path.relpath(p.rstrip("/"), root) if inside else os.path.basename(root)
            found.append((store, p, attrs, default, rel))
    if not found:
        msg = (f"no phenorig session store (a *.zarr directory with a phenorig zarr.json) in {list(inputs)}; "
               "check the path, or run `phenorig store info` on one store")
        raise NoSessionsError(msg)
    sessions: list[SessionInput] = []
    rows = []
    for store, p, attrs, default, rel in found:
        meta = attrs.get("metadata") if isinstance(attrs.get("metadata"), dict) else {}
        campaign = _safe(_text(meta.get("campaign")) or default or "campaign")
        stem = _safe(os.path.basename(p.rstrip("/")).removesuffix(".zarr"))
        rows.append((store, p, attrs, meta, campaign, stem, _safe(rel.removesuffix(".zarr").replace(os.sep, "_"))))
    stems: dict[tuple[str, str], int] = {}
    for r in rows:
        stems[(r[4], r[5])] = stems.get((r[4], r[5]), 0) + 1
    taken: set[tuple[str, str]] = set()
    for store, p, attrs, meta, campaign, stem, rel in rows:
        # the store's own name when unique in the campaign (A1_d0.zarr), else its path below the
        # campaign directory (the simulator writes <plant_id>/session.zarr)
        name = stem if stems[(campaign, stem)] == 1 and stem != "session" else rel
        base, n = name, 1
        while (campaign, name) in taken:
            n += 1
            name = f"{base}-{n}"
        taken.add((campaign, name))
        base = stem
        mtime, size = store_stat(store)
        sessions.append(SessionInput(
            store=store, name=name, campaign=campaign,
            session_id=_text(attrs.get("session_id")) or base,
            plant_id=_text(meta.get("plant_id")),
            mtime=mtime, size_bytes=size,
        ))
    return sessions
