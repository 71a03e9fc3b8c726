"""A campaign's outputs: merged trait tables, per-plant exports and ``campaign.json`` (issue 9, 1, 5).

Each campaign gets ``traits.csv``/``leaves.csv`` + Parquet with a ``session_id`` and a
``timestamp_utc`` (session start) per row -- the input of :mod:`phenorig.analysis.growth` and
:mod:`phenorig.analysis.validate` -- and a ``campaign.json`` listing every session's outcome
(status, error, duration, worker, recording health), which :mod:`phenorig.analysis.report` reads.
``campaign.json`` is written to a temporary name and renamed, so a crash never leaves half of it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from phenorig.analysis.errors import CampaignError
from phenorig.analysis.export import LEAF_COLUMNS, TRAIT_COLUMNS, collect_plant_files, export_plants, write_table

#: campaign summary written after every run
CAMPAIGN_FILE = "campaign.json"


@dataclass(frozen=True)
class SessionOutcome:
    """What happened to one session: ``status`` is ``ok``, ``skipped`` (resumed) or ``failed``."""

    store: str
    name: str
    campaign: str
    session_id: str
    plant_id: str
    status: str
    out_dir: str
    timestamp_utc: str | None = None
    error: str | None = None
    traceback: str | None = None
    analysis_status: str | None = None
    duration_s: float = 0.0
    #: CPU seconds the worker process spent on this session (duration_s >> cpu_s: the core was shared)
    cpu_s: float = 0.0
    worker: str | None = None
    peak_rss_bytes: int | None = None
    health: dict[str, Any] = field(default_factory=dict)
    #: digest of the analysis parameters the outputs were made with (a resume needs the same)
    params_digest: str | None = None


def json_default(o: Any) -> Any:
    if hasattr(o, "item"):
        return o.item()
    if hasattr(o, "__dataclass_fields__"):
        return asdict(o)
    return str(o)


def _read_csv(path: Path) -> pd.DataFrame | None:
    if not path.is_file():
        return None
    try:
        return pd.read_csv(path)
    except pd.errors.EmptyDataError:
        return None


def _stamp(df: pd.DataFrame, o: SessionOutcome, campaign: str) -> pd.DataFrame:
    df = df.copy()
    if "session_id" not in df.columns:
        df["session_id"] = o.session_id
    else:
        df["session_id"] = df["session_id"].fillna(o.session_id).astype(str).replace("", o.session_id)
    if "plant_id" not in df.columns:
        df["plant_id"] = o.plant_id
    df["plant_id"] = df["plant_id"].astype(str)
    df["timestamp_utc"] = o.timestamp_utc
    df["campaign"] = campaign
    df["session_name"] = o.name
    return df


def merge_campaign_tables(campaign_dir: Path, outcomes: Sequence[SessionOutcome]) -> dict[str, int]:
    """Concatenate the sessions' ``traits.csv``/``leaves.csv`` into the campaign's (CSV + Parquet)."""
    counts: dict[str, int] = {}
    for stem, contract in (("traits", TRAIT_COLUMNS), ("leaves", LEAF_COLUMNS + ("session_id",))):
        frames = []
        for o in outcomes:
            if o.status == "failed":
                continue
            df = _read_csv(Path(o.out_dir) / f"{stem}.csv")
            if df is not None:
                frames.append(_stamp(df, o, campaign_dir.name))
        if frames:
            merged = pd.concat(frames, ignore_index=True)
            sort = [c for c in ("timestamp_utc", "plant_id", "leaf_index") if c in merged.columns]
            merged = merged.sort_values(sort, kind="stable", na_position="last").reset_index(drop=True)
            write_table(merged, campaign_dir, stem, contract)
            counts[stem] = len(merged)
        else:
            counts[stem] = 0
            for ext in ("csv", "parquet"):
                (campaign_dir / f"{stem}.{ext}").unlink(missing_ok=True)
    return counts


def write_campaign(campaign_dir: Path, outcomes: Sequence[SessionOutcome]) -> Path:
    """Merged tables, per-plant PLY exports and ``campaign.json`` for one campaign; returns the dir."""
    from phenorig.store.writer import software_version

    __version__ = software_version()

    campaign_dir.mkdir(parents=True, exist_ok=True)
    counts = merge_campaign_tables(campaign_dir, outcomes)
    good = [o for o in outcomes if o.status != "failed"]
    for o in good:
        label = f"{(o.timestamp_utc or '').replace(':', '')}_{o.name}"
        traits = _read_csv(Path(o.out_dir) / "traits.csv")
        ids = [str(p) for p in traits["plant_id"]] if traits is not None and "plant_id" in traits else []
        if not export_plants(o.out_dir, ids or [o.plant_id or o.session_id], campaign_dir / "plants", label):
            # no organs.ply (another analyze callable): gather whatever PLY files it wrote
            collect_plant_files([(o.plant_id or o.session_id, label, Path(o.out_dir))], campaign_dir / "plants")
    summary = {
        "campaign": campaign_dir.name,
        "written_utc": datetime.now(UTC).isoformat().replace("+00:00", "Z"),
        "software": {"phenorig": __version__},
        "counts": {"sessions": len(outcomes), **{s: sum(1 for o in outcomes if o.status == s) for s in ("ok", "skipped", "failed")},
                   "traits_rows": counts.get("traits", 0), "leaves_rows": counts.get("leaves", 0)},
        "sessions": [asdict(o) for o in outcomes],
    }
    tmp = campaign_dir / (CAMPAIGN_FILE + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2, default=json_default))
    os.replace(tmp, campaign_dir / CAMPAIGN_FILE)
    return campaign_dir


def load_campaign(campaign_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``campaign.json`` of a campaign output directory (raises :class:`CampaignError` naming it)."""
    path = Path(campaign_dir) / CAMPAIGN_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as exc:
        msg = f"{path} not found; run `phenorig analyze CAMPAIGN_DIR --out {Path(campaign_dir).parent}` first"
        raise CampaignError(msg) from exc
    except json.JSONDecodeError as exc:
        msg = f"{path} is not valid JSON ({exc}); re-run `phenorig analyze` to rewrite it"
        raise CampaignError(msg) from exc


def find_campaigns(directory: str | os.PathLike[str]) -> list[Path]:
    """Campaign output directories (holding ``campaign.json``) at or directly below ``directory``."""
    d = Path(directory)
    if (d / CAMPAIGN_FILE).is_file():
        return [d]
    return sorted(p.parent for p in d.glob(f"*/{CAMPAIGN_FILE}"))
