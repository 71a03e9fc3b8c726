"""A bug hit while measuring one plant of a row session fails that plant only."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

import phenorig.analysis.session as session
from phenorig.analysis.session import AnalyzeParams, analyze_session
from phenorig.sim.spec import parse_spec
from phenorig.sim.writers import write_session_store


def test_an_unexpected_error_on_one_row_plant_fails_it_and_measures_the_others(tmp_path: Path, monkeypatch) -> None:
    spec = parse_spec({"rig": {"kind": "row", "resolution": [640, 480], "speed_m_s": 0.6, "fps": 6, "seed": 3},
                       "plants": [{"id": "R1", "leaves": 3}, {"id": "R2", "leaves": 4}]})
    store = write_session_store(spec, tmp_path / "row")[0]
    real = session.measure_plant

    def faulty(points, params, plant_id="", session_id="", **kw):  # a bug in one plant's trait code
        if plant_id == "R1":
            raise IndexError("index -1 is out of bounds for axis 0 with size 0")
        return real(points, params, plant_id=plant_id, session_id=session_id, **kw)

    monkeypatch.setattr(session, "measure_plant", faulty)
    res = analyze_session(store, tmp_path / "out", AnalyzeParams(species="maize"))
    by = {p.plant_id: p for p in res.plants}
    assert set(by) == {"R1", "R2"}
    assert by["R1"].status.startswith("failed: internal error while measuring this plant (IndexError")
    assert "IndexError" in by["R1"].provenance["error"]["traceback"]
    assert np.isfinite(by["R2"].height_m) and not by["R2"].status.startswith("failed")
    assert res.status.startswith("partial: ")  # R2 is partial too: its stem is hidden from the nadir camera
    traits = pd.read_csv(tmp_path / "out" / "traits.csv").set_index("plant_id")
    assert traits.loc["R1", "status"].startswith("failed: internal error") and np.isfinite(traits.loc["R2", "height_m"])
    prov = json.loads((tmp_path / "out" / "traits.provenance.json").read_text())
    assert "error" in json.dumps(prov)
