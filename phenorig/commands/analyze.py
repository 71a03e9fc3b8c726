"""``phenorig analyze STORE... --out DIR``: reconstruct, segment and measure every session store.

Each store's outputs go to ``DIR/<name>/`` (``traits.csv``, ``leaves.csv``, ``traits.provenance.json``,
``organs.ply``, ``preview.png``; see docs/traits.md) and all plants are gathered in ``DIR/traits.csv``
and ``DIR/leaves.csv``. The exit code is 0 when every plant of every store is ``ok``, 3 when some
plants or stores failed (their rows say why in ``status``), 1 for a usage error.
"""

from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

NAME = "analyze"
HELP = "reconstruct + segment + measure traits of session stores (traits.csv, leaves.csv, organs.ply, preview.png)"
EXIT_SOME_FAILED = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("stores", nargs="+", metavar="STORE", help="session store directories (*.zarr)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    parser.add_argument("--species", choices=("maize", "sugar_beet"), help="override the species (default: from the store, else maize)")
    parser.add_argument("--no-preview", action="store_true", help="skip the PNG previews")


def _name(store: Path, used: set[str]) -> str:
    base = store.name[:-5] if store.name.endswith(".zarr") else store.name
    if base in ("session", ""):
        base = store.parent.name or "session"
    base = re.sub(r"[^A-Za-z0-9_.-]", "_", base)
    name, k = base, 2
    while name in used:
        name, k = f"{base}_{k}", k + 1
    used.add(name)
    return name


def _concat(out: Path, parts: list[Path], filename: str) -> None:
    rows: list[dict[str, str]] = []
    fields: list[str] = []
    for d in parts:
        f = d / filename
        if not f.is_file():
            continue
        with f.open(newline="") as fh:
            r = csv.DictReader(fh)
            for c in r.fieldnames or []:
                if c not in fields:
                    fields.append(c)
            rows.extend(r)
    with (out / filename).open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def run(args: argparse.Namespace) -> int:
    from phenorig.analysis.session import AnalyzeParams, analyze_session

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = AnalyzeParams(species=args.species, preview=not args.no_preview)
    used: set[str] = set()
    dirs, bad = [], 0
    for s in args.stores:
        store = Path(s)
        d = out / _name(store, used)
        res = analyze_session(store, d, params)
        dirs.append(d)
        n_ok = sum(p.status == "ok" for p in res.plants)
        print(f"{store}: {res.status} — {n_ok}/{len(res.plants)} plants ok -> {d}")
        for p in res.plants:
            if p.status != "ok":
                print(f"  {p.plant_id}: {p.status}")
        bad += res.status != "ok"
    _concat(out, dirs, "traits.csv")
    _concat(out, dirs, "leaves.csv")
    print(f"{out / 'traits.csv'}, {out / 'leaves.csv'}")
    return EXIT_SOME_FAILED if bad else 0
