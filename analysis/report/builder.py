"""Build one self-contained HTML report per campaign (issue 9, deliverable 4).

A scientist opens the report months after recording, possibly offline or from an e-mail
attachment, so everything is in the one file: plots and per-plant previews as base64 PNG, inline
CSS, no JavaScript, no external URL. The report shows what the campaign produced (traits, growth
curves, validation against manual measurements when ``<campaign>/validation/`` exists, biomass
regression) *and* how trustworthy each session is (its recording health: drops per stream,
reconnects and gaps from the events stream; failures with their error), plus the provenance of
every trait (method and parameters, software version).
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from phenorig.analysis.campaign_tables import find_campaigns, load_campaign
from phenorig.analysis.errors import AnalysisError
from phenorig.analysis.export import TRAIT_COLUMNS
from phenorig.analysis.report.template import PAGE

#: previews wider than this are downscaled before inlining (keeps a 400-plant report openable)
PREVIEW_MAX_PX = 480
REPORT_NAME = "report.html"


class ReportError(AnalysisError):
    """A report cannot be built (no campaign output in the directory)."""


def esc(v: Any) -> str:
    return html.escape("" if v is None else str(v), quote=True)


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float | np.floating):
        if abs(float(v)) < 1e-12:  # floating-point noise of a constant trait's slope
            return "0"
        a = abs(float(v))
        return f"{v:.4g}" if 1e-3 <= a < 1e6 else f"{v:.3e}"
    return str(v)


def table(df: pd.DataFrame, *, text_cols: Iterable[str] = (), row_class: Sequence[str] | None = None,
          max_rows: int = 2000) -> str:
    """An HTML table of ``df`` (values escaped; floats to 4 significant digits)."""
    if df is None or df.empty:
        return '<p class="muted">(none)</p>'
    text = set(text_cols) | {c for c in df.columns if not pd.api.types.is_numeric_dtype(df[c])}
    head = "".join(f'<th class="{"t" if c in text else ""}">{esc(c)}</th>' for c in df.columns)
    rows = []
    for i, (_, r) in enumerate(df.head(max_rows).iterrows()):
        cls = f' class="{esc(row_class[i])}"' if row_class else ""
        cells = "".join(f'<td class="{"t" if c in text else ""}">{esc(_fmt(r[c]))}</td>' for c in df.columns)
        rows.append(f"<tr{cls}>{cells}</tr>")
    more = f'<p class="muted">{len(df) - max_rows} more rows in the CSV</p>' if len(df) > max_rows else ""
    return f'<div class="scroll"><table><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table></div>{more}'


def png_data_uri(path: str | os.PathLike[str], max_px: int | None = None) -> str | None:
    """A ``data:image/png;base64,...`` URI of an image file, downscaled to ``max_px`` wide if given."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError:
        return None
    if max_px is not None or not raw.startswith(b"\x89PNG"):
        import cv2

        img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            return None
        if max_px is not None and img.shape[1] > max_px:
            h = round(img.shape[0] * max_px / img.shape[1])
            img = cv2.resize(img, (max_px, h), interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            return None
        raw = buf.tobytes()
    return "data:image/png;base64," + base64.b64encode(raw).decode("ascii")


def figure(path: str | os.PathLike[str], caption: str, *, small: bool = False, max_px: int | None = None) -> str:
    uri = png_data_uri(path, max_px)
    if uri is None:
        return f'<p class="muted">(image {esc(Path(path).name)} unreadable)</p>'
    cls = ' class="small"' if small else ""
    return f'<figure{cls}><img src="{uri}" alt="{esc(caption)}"><figcaption>{esc(caption)}</figcaption></figure>'


def _read_csv(path: Path) -> pd.DataFrame | None:
    if not path.is_file():
        return None
    try:
        return pd.read_csv(path, dtype={"plant_id": str, "session_id": str})
    except pd.errors.EmptyDataError:
        return None


# ------------------------------------------------------------------------------------ sections


def _cards(summary: dict[str, Any], traits: pd.DataFrame | None) -> str:
    c = summary.get("counts", {})
    plants = traits["plant_id"].nunique() if traits is not None and "plant_id" in traits else 0
    health = [s.get("health") or {} for s in summary.get("sessions", [])]
    items = [
        ("sessions", c.get("sessions", 0), ""),
        ("analysed", c.get("ok", 0) + c.get("skipped", 0), ""),
        ("failed", c.get("failed", 0), "status-failed" if c.get("failed") else ""),
        ("plants", plants, ""),
        ("drops", sum(h.get("drops", 0) for h in health), "warn" if any(h.get("drops") for h in health) else ""),
        ("reconnects", sum(h.get("reconnects", 0) for h in health), "warn" if any(h.get("reconnects") for h in health) else ""),
        ("gaps", sum(h.get("gaps", 0) for h in health), "warn" if any(h.get("gaps") for h in health) else ""),
    ]
    return '<div class="cards">' + "".join(
        f'<div class="card"><b class="{cls}">{esc(v)}</b><span>{esc(k)}</span></div>' for k, v, cls in items) + "</div>"


def _short(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"


def _sessions_section(summary: dict[str, Any]) -> str:
    rows, classes, failures = [], [], []
    for s in summary.get("sessions", []):
        h = s.get("health") or {}
        rows.append({
            "session": s.get("name"), "plant_id": s.get("plant_id"), "timestamp_utc": s.get("timestamp_utc"),
            "status": s.get("status"), "analysis": _short(s.get("analysis_status") or ""), "store status": h.get("status", ""),
            "duration_s": s.get("duration_s"),
            "worker": s.get("worker") or "", "drops": h.get("drops", 0), "reconnects": h.get("reconnects", 0),
            "gaps": h.get("gaps", 0),
        })
        classes.append(s.get("status", ""))
        if s.get("status") == "failed":
            tb = f"<details><summary>traceback</summary><pre>{esc(s.get('traceback'))}</pre></details>" if s.get("traceback") else ""
            failures.append(f'<li><b>{esc(s.get("name"))}</b> ({esc(s.get("store"))}): '
                            f'<span class="error">{esc(s.get("error"))}</span>{tb}</li>')
    out = table(pd.DataFrame(rows), text_cols=("session", "plant_id", "timestamp_utc", "status", "analysis", "store status", "worker"),
                row_class=classes)
    if failures:
        out += f"<h3>Failed sessions</h3><ul>{''.join(failures)}</ul>"
    return out


def _health_section(summary: dict[str, Any]) -> str:
    parts = []
    for s in summary.get("sessions", []):
        h = s.get("health") or {}
        if not h:
            continue
        rows = [{"stream": name, **{k: v for k, v in st.items() if k != "drop_reasons"},
                 "drop reasons": ", ".join(f"{r}: {n}" for r, n in (st.get("drop_reasons") or {}).items())}
                for name, st in (h.get("streams") or {}).items()]
        events = h.get("notable_events") or []
        ev_html = table(pd.DataFrame(events), text_cols=("kind", "message")) if events else '<p class="muted">no reconnects, gaps or errors recorded</p>'
        flag = " warn" if h.get("drops") or h.get("reconnects") or h.get("gaps") else ""
        parts.append(
            f'<details{" open" if flag else ""}><summary class="{flag.strip()}">{esc(s.get("name"))}: '
            f'{esc(h.get("drops", 0))} drops, {esc(h.get("reconnects", 0))} reconnects, {esc(h.get("gaps", 0))} gaps '
            f'(store status {esc(h.get("status"))})</summary>'
            f'{table(pd.DataFrame(rows), text_cols=("stream", "drop reasons"))}{ev_html}</details>')
    return "".join(parts) or '<p class="muted">no health information</p>'


def _traits_section(traits: pd.DataFrame | None, leaves: pd.DataFrame | None) -> str:
    if traits is None:
        return '<p class="muted">no traits (every session failed?)</p>'
    cols = [c for c in TRAIT_COLUMNS if c in traits.columns] + [c for c in ("timestamp_utc",) if c in traits.columns]
    out = table(traits[cols], text_cols=("plant_id", "session_id", "timestamp_utc"))
    if leaves is not None:
        out += f"<details><summary>leaves ({len(leaves)} rows)</summary>{table(leaves, text_cols=('plant_id', 'session_id'))}</details>"
    return out + '<p class="muted">SI units (m, m², m³, deg). Full tables: traits.csv / traits.parquet, leaves.csv / leaves.parquet.</p>'


def _growth_section(campaign_dir: Path, traits: pd.DataFrame | None) -> str:
    from phenorig.analysis.growth import GrowthError, write_growth

    if traits is None or "timestamp_utc" not in traits.columns:
        return '<p class="muted">no time series</p>'
    if traits.groupby(traits["plant_id"].astype(str))["timestamp_utc"].nunique().max() < 2:
        return '<p class="muted">every plant was recorded once: no time series yet (growth needs the same plant_id in several sessions)</p>'
    try:
        files = write_growth(traits, campaign_dir / "growth")
    except GrowthError as exc:
        return f'<p class="muted">{esc(exc)}</p>'
    rates = pd.read_csv(files["growth"], dtype={"plant_id": str})
    multi = rates[rates["n_sessions"] > 1] if not rates.empty else rates
    figs = "".join(figure(p, f"{k.removeprefix('trait_')} over time, one line per plant")
                   for k, p in files.items() if k.startswith("trait_"))
    note = ('<p class="muted">AGR: least-squares slope of the trait against time (per day); RGR: slope of ln(trait) '
            "(per day). Plants recorded once have no rate.</p>")
    return f"{table(multi, text_cols=('plant_id', 'trait', 'first_utc', 'last_utc'))}{note}<div class='grid'>{figs}</div>"


def _validation_section(campaign_dir: Path) -> str:
    vdir = campaign_dir / "validation"
    stats = _read_csv(vdir / "stats.csv")
    if stats is None:
        return ('<p class="muted">no validation yet: run <code>phenorig validate '
                f'{esc(campaign_dir / "traits.csv")} MANUAL.csv --out {esc(vdir)}</code> (docs/validation.md)</p>')
    out = table(stats, text_cols=("trait", "level", "unit"))
    figs = "".join(figure(p, p.stem.replace("regression_", "estimate vs manual: "), small=False)
                   for p in sorted((vdir / "plots").glob("regression_*.png")))
    out += f"<div class='grid'>{figs}</div>"
    wide = _read_csv(vdir / "errors_table.csv")
    if wide is not None:
        out += f"<details><summary>per-sample errors (seed 001 Tables 2-3)</summary>{table(wide)}</details>"
    bio = _read_csv(vdir / "biomass.csv")
    if bio is not None:
        bfigs = "".join(figure(p, p.stem.replace("biomass_", "fresh biomass vs "))
                        for p in sorted((vdir / "plots").glob("biomass_*.png")))
        out += f"<h3>Biomass (seed 002 Fig. 13)</h3>{table(bio, text_cols=('predictor',))}<div class='grid'>{bfigs}</div>"
    return out


def _exports_section(campaign_dir: Path) -> str:
    plants = campaign_dir / "plants"
    rows = []
    for d in sorted(p for p in plants.glob("*/*") if p.is_dir()):
        leaves = list((d / "leaves").glob("*.ply"))
        rows.append({"plant_id": d.parent.name, "session": d.name, "fused cloud": "fused.ply" if (d / "fused.ply").exists() else "",
                     "organ-labelled cloud": "organs.ply" if (d / "organs.ply").exists() else "", "leaf meshes": len(leaves)})
    note = (f'<p class="muted">Under {esc(plants)}: per plant and session, PLY files (metres; <code>label</code> 0 scene, '
            "1 stem, leaf_index + 1). Tables: traits.csv / .parquet, leaves.csv / .parquet.</p>")
    return table(pd.DataFrame(rows), text_cols=("plant_id", "session", "fused cloud", "organ-labelled cloud")) + note


def _previews_section(summary: dict[str, Any]) -> str:
    by_plant: dict[str, list[str]] = {}
    for s in summary.get("sessions", []):
        if s.get("status") == "failed":
            continue
        d = Path(s.get("out_dir", ""))
        for png in sorted(d.glob("*.png")):
            by_plant.setdefault(s.get("plant_id") or s.get("name"), []).append(
                figure(png, f"{s.get('name')} {s.get('timestamp_utc') or ''} — {png.name}", small=True, max_px=PREVIEW_MAX_PX))
    if not by_plant:
        return '<p class="muted">no preview images</p>'
    return "".join(f"<h3>{esc(p)}</h3><div class='grid'>{''.join(f)}</div>" for p, f in sorted(by_plant.items()))


def _provenance_section(summary: dict[str, Any]) -> str:
    parts = [f"<p>Report written by phenorig {esc(summary.get('software', {}).get('phenorig'))}; campaign summary "
             f"written {esc(summary.get('written_utc'))}.</p>"]
    for s in summary.get("sessions", []):
        if s.get("status") == "failed":
            continue
        d = Path(s.get("out_dir", ""))
        prov = {}
        for f in sorted(d.glob("*provenance*.json")):
            try:
                prov[f.name] = json.loads(f.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                prov[f.name] = f"unreadable: {exc}"
        meta = {k: s.get(k) for k in ("store", "session_id", "plant_id", "timestamp_utc", "analysis_status", "worker")}
        parts.append(f"<details><summary>{esc(s.get('name'))}</summary><pre>{esc(json.dumps(meta, indent=2))}</pre>"
                     f"<pre>{esc(json.dumps(prov, indent=2, default=str)) if prov else 'no provenance file'}</pre></details>")
    return "".join(parts)


# ------------------------------------------------------------------------------------ the page


def build_campaign_report(campaign_dir: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> Path:
    """Write ``<campaign_dir>/report.html`` (or ``out``) from the campaign's outputs; returns the path."""
    from phenorig.store.writer import software_version

    __version__ = software_version()

    d = Path(campaign_dir)
    summary = load_campaign(d)
    traits = _read_csv(d / "traits.csv")
    leaves = _read_csv(d / "leaves.csv")
    sections = [
        ("sessions", "Sessions", _sessions_section(summary)),
        ("traits", "Traits", _traits_section(traits, leaves)),
        ("growth", "Growth", _growth_section(d, traits)),
        ("validation", "Validation against manual measurements", _validation_section(d)),
        ("previews", "Per-plant previews", _previews_section(summary)),
        ("exports", "Exports", _exports_section(d)),
        ("health", "Recording health", _health_section(summary)),
        ("provenance", "Provenance", _provenance_section(summary)),
    ]
    nav = "<nav>" + "".join(f'<a href="#{k}">{esc(t)}</a>' for k, t, _ in sections) + "</nav>"
    body = _cards(summary, traits) + nav + "".join(f'<section id="{k}"><h2>{esc(t)}</h2>{b}</section>' for k, t, b in sections)
    name = summary.get("campaign", d.name)
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    page = PAGE.substitute(title=esc(f"phenorig campaign {name}"), version=esc(__version__),
                           subtitle=esc(f"{len(summary.get('sessions', []))} sessions · report generated {now}"), body=body)
    path = Path(out) if out else d / REPORT_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, path)
    return path


def build_reports(directory: str | os.PathLike[str]) -> list[Path]:
    """One report per campaign found at or directly below ``directory`` (an ``analyze --out`` dir)."""
    campaigns = find_campaigns(directory)
    if not campaigns:
        msg = f"no campaign output (campaign.json) in {directory} or its sub-directories; run `phenorig analyze ... --out {directory}` first"
        raise ReportError(msg)
    return [build_campaign_report(c) for c in campaigns]
