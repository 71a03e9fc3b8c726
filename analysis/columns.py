"""The output column names: a contract with users' scripts (ARCHITECTURE.md, "Outputs").

One place, imported by every writer and reader of ``traits.csv`` / ``leaves.csv``.
"""

from __future__ import annotations

#: traits.csv, one row per plant
TRAIT_COLUMNS = (
    "plant_id",
    "session_id",
    "height_m",
    "stem_diameter_m",
    "stem_height_m",
    "canopy_breadth_m",
    "max_canopy_area_m2",
    "convex_hull_volume_m3",
    "projected_area_m2",
    "leaf_count",
    "total_leaf_area_m2",
    "mean_leaf_inclination_deg",
)
#: leaves.csv, one row per leaf, bottom-up
LEAF_COLUMNS = ("plant_id", "leaf_index", "length_m", "max_width_m", "area_m2", "inclination_deg", "azimuth_deg")
#: the measured plant traits (TRAIT_COLUMNS without the ids)
PLANT_TRAIT_NAMES = TRAIT_COLUMNS[2:]
