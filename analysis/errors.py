"""Error tree of :mod:`phenorig.analysis` (CONVENTIONS.md 7). Messages name the thing and the fix."""

from __future__ import annotations


class AnalysisError(Exception):
    """Base of every error :mod:`phenorig.analysis` raises."""


class CloudFileError(AnalysisError, ValueError):
    """A point-cloud or mesh file could not be read: unknown format, no XYZ columns, empty, bad units."""


class NoCameraStreamError(AnalysisError):
    """A session store holds no ``cameras/<name>`` stream (or not the one asked for)."""


class TooFewViewsError(AnalysisError):
    """A session has fewer usable views/frames than reconstruction needs."""


class CalibrationError(AnalysisError):
    """Camera calibration attrs are missing/malformed, or a turntable-axis calibration failed."""


class RegistrationError(AnalysisError):
    """View registration failed: too few views passed the fitness / RMSE gates."""


class PoseStreamError(AnalysisError):
    """A moving-platform pose stream (total station, IMU) is missing fields or does not cover the frames."""


class SegmentationError(AnalysisError):
    """A cloud could not be split into plants or organs (empty, too small, no soil, no leaves)."""


class TraitError(AnalysisError):
    """A trait could not be measured on the given points (too few points, degenerate geometry)."""


class NotObservableError(TraitError):
    """The plant has the trait but the cloud cannot show it (an internode inside a leaf sheath, a stem
    cross-section within its own noise: traits/stem.py); the value is NaN, the reason goes into the
    status and the provenance, as for the traits a row's top-down view cannot see (segment/row.py
    ``apply_unobservable``)."""


class CampaignError(AnalysisError):
    """A campaign cannot run at all (no stores found, unreachable scheduler, unwritable output)."""


class NoSessionsError(CampaignError, FileNotFoundError):
    """None of the inputs is or contains a phenorig session store."""


class TurntableStreamError(AnalysisError):
    """A continuous turntable session has no turntable angles, or they do not cover the camera frames."""
