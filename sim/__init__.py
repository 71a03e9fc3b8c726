"""phenorig.sim — synthetic plants with exact ground truth, sensor models, rigs, device-format fixtures.

Entry points (imported lazily, so ``import phenorig.sim`` stays cheap):

- :func:`load_spec` / :func:`parse_spec` — the TOML spec (docs/sim.md) as frozen dataclasses;
- :func:`build_plant` — a :class:`~phenorig.sim.plants.PlantModel` (mesh + organ labels, plant frame);
- :func:`compute_truth` — the ground-truth traits of a plant model (ARCHITECTURE.md names);
- :func:`write_session_store` — simulate a spec into phenorig session stores + truth files;
- :mod:`phenorig.sim.devformats` — librealsense ``.db3``, Kinect archives, serial transcripts, CAN logs;
- ``python -m phenorig.sim.fixtures fixtures`` — regenerate the committed fixtures.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "load_spec": "phenorig.sim.spec",
    "parse_spec": "phenorig.sim.spec",
    "SimSpec": "phenorig.sim.spec",
    "RigSpec": "phenorig.sim.spec",
    "PlantSpec": "phenorig.sim.spec",
    "build_plant": "phenorig.sim.plants",
    "plant_rng": "phenorig.sim.plants",
    "PlantModel": "phenorig.sim.plants",
    "compute_truth": "phenorig.sim.truth",
    "write_session_store": "phenorig.sim.writers",
    "simulate_turntable": "phenorig.sim.writers",
    "simulate_row": "phenorig.sim.writers",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    msg = f"module 'phenorig.sim' has no attribute {name!r}"
    raise AttributeError(msg)
