"""Reconstruction: session store -> one fused, filtered, levelled plant cloud (ISSUE 7).

Entry point: :func:`phenorig.analysis.reconstruct.pipeline.reconstruct_session` with a frozen
:class:`~phenorig.analysis.reconstruct.pipeline.ReconstructParams`. Modules: ``axis`` (turntable axis
from a ChArUco calibration session or from the data), ``turntable`` (per-view poses, fusion),
``platform`` (moving-platform poses), ``registration`` (colored ICP, pose graph).
"""

from __future__ import annotations

from phenorig.analysis.reconstruct.pipeline import ReconstructParams, ReconstructionResult, reconstruct_session

__all__ = ["ReconstructParams", "ReconstructionResult", "reconstruct_session"]
