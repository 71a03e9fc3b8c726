"""Error tree of :mod:`phenorig.sim` (CONVENTIONS.md 7). Messages name the thing and the fix."""

from __future__ import annotations


class SimError(Exception):
    """Base of every error :mod:`phenorig.sim` raises."""


class SpecError(SimError, ValueError):
    """A simulation spec (TOML) is invalid: unknown key, wrong type, impossible value.

    The message names the key (and the plant id when the key belongs to a ``[[plants]]`` table).
    """


class SimDependencyError(SimError, ImportError):
    """A part of phenorig the simulator writes through (store writer, device-format writer) is missing."""
