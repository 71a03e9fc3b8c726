"""The ``phenorig`` command line.

Every verb is a module in :mod:`phenorig.commands` that defines ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; verbs are discovered, so adding one never
edits this file. Typed errors from any layer end as one ``error:`` line naming the thing and the
fix, never as a traceback (set ``PHENORIG_DEBUG=1`` to see the traceback).
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from collections.abc import Sequence

from phenorig import __version__
from phenorig import commands as _commands

_ERROR_BASES = (
    ("phenorig.store.errors", "StoreError"),
    ("phenorig.drivers.errors", "DriverError"),
    ("phenorig.daemon.errors", "DaemonError"),
    ("phenorig.analysis.errors", "AnalysisError"),
    ("phenorig.sim.errors", "SimError"),
)


def _error_types() -> tuple[type[BaseException], ...]:
    found: list[type[BaseException]] = []
    for module, name in _ERROR_BASES:
        try:
            found.append(getattr(importlib.import_module(module), name))
        except (ImportError, AttributeError):
            continue
    return tuple(found)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="phenorig",
        description="Record plants with 3D cameras on phenotyping rigs and turn recordings into traits.",
    )
    parser.add_argument("--version", action="version", version=f"phenorig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"phenorig.commands.{info.name}")
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    errors = _error_types()
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except errors as exc:  # typed errors say what and how to fix
        if os.environ.get("PHENORIG_DEBUG"):
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
