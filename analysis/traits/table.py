"""``traits.csv``, ``leaves.csv`` and the ``traits.provenance.json`` sidecar.

Column names are a contract with users' scripts (ARCHITECTURE.md "Outputs"): the contract columns
come first in the documented order, the extras (docs/traits.md) after them, ``status`` last.
Missing values are written as empty cells; units are the SI units in the column names.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from phenorig.analysis.columns import LEAF_COLUMNS, TRAIT_COLUMNS
from phenorig.analysis.traits.plant import PlantTraits

TRAIT_EXTRAS = (
    "height_zrange_m",
    "height_sphere_m",
    "total_leaf_area_lxw_m2",
    "total_leaf_area_075lxw_m2",
    "leaf_area_index",
    "position_m",
    "n_points",
    "status",
)
LEAF_EXTRAS = ("area_lxw_m2", "area_075lxw_m2", "insertion_height_m", "session_id", "status")


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}"
    return v


def trait_rows(plants: Iterable[PlantTraits]) -> list[dict[str, Any]]:
    return [{c: _cell(getattr(p, c)) for c in (*TRAIT_COLUMNS, *TRAIT_EXTRAS)} for p in plants]


def leaf_rows(plants: Iterable[PlantTraits]) -> list[dict[str, Any]]:
    rows = []
    for p in plants:
        for i, lt in enumerate(p.leaves, start=1):
            rows.append(
                {
                    "plant_id": p.plant_id,
                    "leaf_index": i,
                    "length_m": _cell(lt.length_m),
                    "max_width_m": _cell(lt.max_width_m),
                    "area_m2": _cell(lt.area_m2),
                    "inclination_deg": _cell(lt.inclination_deg),
                    "azimuth_deg": _cell(lt.azimuth_deg),
                    "area_lxw_m2": _cell(lt.area_lxw_m2),
                    "area_075lxw_m2": _cell(lt.area_075lxw_m2),
                    "insertion_height_m": _cell(lt.insertion_height_m),
                    "session_id": p.session_id,
                    "status": lt.status,
                }
            )
    return rows


def _write_csv(path: Path, columns: tuple[str, ...], rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns))
        w.writeheader()
        w.writerows(rows)


def write_tables(out_dir: str | Path, plants: list[PlantTraits], extra_provenance: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write ``traits.csv``, ``leaves.csv`` and ``traits.provenance.json`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"traits": out / "traits.csv", "leaves": out / "leaves.csv", "provenance": out / "traits.provenance.json"}
    _write_csv(paths["traits"], (*TRAIT_COLUMNS, *TRAIT_EXTRAS), trait_rows(plants))
    _write_csv(paths["leaves"], (*LEAF_COLUMNS, *LEAF_EXTRAS), leaf_rows(plants))
    doc = {
        "format": "phenorig traits provenance 1",
        "units": "SI (m, m2, m3, deg) as in the column names",
        **(extra_provenance or {}),
        "plants": [
            {"plant_id": p.plant_id, "session_id": p.session_id, "status": p.status, "traits": p.provenance}
            for p in plants
        ],
    }
    paths["provenance"].write_text(json.dumps(doc, indent=1, default=_json_default))
    return paths


def _json_default(v: Any) -> Any:
    try:
        import numpy as np

        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, np.generic):
            return v.item()
    except ImportError:  # pragma: no cover
        pass
    return str(v)
