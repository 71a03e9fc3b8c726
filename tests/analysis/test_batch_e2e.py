"""End to end: a simulated turntable session through the real analyze_session on dask, then
validation against the simulator's truth and the campaign report (issue 9 items 1-5 together).

One plant, D435i at 640x480 (the sensor's smallest mode) with 36 views: the smallest session the
turntable reconstruction accepts. A damaged copy of the store fails on its own.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("phenorig.analysis.session", reason="analysis II (analyze_session) not installed")

from phenorig.analysis.batch import run_campaign  # noqa: E402
from phenorig.analysis.export import read_labelled_ply  # noqa: E402
from phenorig.analysis.report import build_campaign_report  # noqa: E402
from phenorig.analysis.validate import validate  # noqa: E402
from phenorig.sim.spec import parse_spec  # noqa: E402
from phenorig.sim.writers import write_session_store  # noqa: E402


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_simulated_campaign_end_to_end(tmp_path: Path) -> None:
    spec = parse_spec({"rig": {"kind": "turntable", "views": 36, "resolution": [640, 480], "seed": 5},
                       "plants": [{"id": "M1", "leaves": 5}], "session": {"campaign": "e2e"}})
    camp = tmp_path / "sim"
    [store] = write_session_store(spec, camp)
    damaged = camp / "M2" / "session.zarr"
    shutil.copytree(store, damaged)
    chunk = sorted((damaged / "cameras" / "d435i" / "depth" / "c").rglob("*"))[-1]
    chunk.unlink() if chunk.is_file() else shutil.rmtree(chunk)

    out = tmp_path / "out"
    res = run_campaign([str(camp)], out, workers=2, progress=False, processes=False)  # default analyze_session
    by = {s.name: s for s in res.sessions}  # the damaged copy says plant M1 too
    assert by["M1_session"].status == "ok", by["M1_session"].error
    bad = by["M2_session"]
    assert bad.status == "failed" and "StoreDamagedError" in bad.error and "chunk file" in bad.error
    traits = pd.read_csv(out / "e2e" / "traits.csv", dtype={"plant_id": str})
    row = traits.set_index("plant_id").loc["M1"]
    assert row["session_id"] == by["M1_session"].session_id and row["timestamp_utc"].endswith("Z")
    assert np.isfinite(row["height_m"]) and 0 < row["height_m"] < 1.0
    assert pd.read_parquet(out / "e2e" / "traits.parquet")["plant_id"].tolist() == ["M1"]
    plies = list((out / "e2e" / "plants" / "M1").rglob("organs.ply"))
    assert len(plies) == 1 and (plies[0].parent / "fused.ply").exists()
    pts, labels = read_labelled_ply(plies[0])
    assert len(pts) > 100 and labels is not None
    n_leaves = len(set(labels[labels >= 2].tolist()))
    assert len(list((plies[0].parent / "leaves").glob("leaf_*.ply"))) <= n_leaves

    truth = json.loads((camp / "M1" / "truth.json").read_text())
    pd.DataFrame([{"plant_id": "M1", "height_m": truth["height_m"]}]).to_csv(tmp_path / "manual.csv", index=False)
    v = validate(out / "e2e" / "traits.csv", tmp_path / "manual.csv", out / "e2e" / "validation")
    h = v.stats.set_index("trait").loc["height_m"]
    assert h["n"] == 1 and h["mae"] == pytest.approx(abs(row["height_m"] - truth["height_m"]))
    page = build_campaign_report(out / "e2e")
    text = page.read_text()
    assert "StoreDamagedError" in text and "preview.png" in text and "cameras/d435i" in text and "organs.ply" in text
