"""Imports only go down the layers of ARCHITECTURE.md; the store and analysis import no hardware SDK."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: folder -> the phenorig packages it may import (besides itself)
ALLOWED = {
    "store": set(),
    "drivers": set(),
    "analysis": {"store"},
    "daemon": {"drivers", "store"},
    "sim": {"drivers", "store"},
}
LAYER_OF = {f"phenorig.{name}": name for name in ALLOWED}
SDKS = ("pyrealsense2", "pylibfreenect2", "serial", "can")


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_imports_go_down(layer):
    bad = []
    for path in sorted((ROOT / layer).rglob("*.py")):
        for name in _imports(path):
            if name == "phenorig" or name.startswith("phenorig._") or (name.startswith("phenorig.") and name.split(".")[1] == "commands"):
                bad.append(f"{path.relative_to(ROOT)} imports {name} (the CLI layer)")
                continue
            target = next((LAYER_OF[p] for p in LAYER_OF if name == p or name.startswith(p + ".")), None)
            if target and target != layer and target not in ALLOWED[layer]:
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not bad, "imports that go up or sideways:\n" + "\n".join(bad)


@pytest.mark.parametrize("package", ["phenorig.store", "phenorig.analysis"])
def test_no_hardware_sdk_on_import(package):
    code = f"import sys, {package}; print(','.join(m for m in {SDKS!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"importing {package} pulled in {out}"


def test_version_and_help():
    from phenorig import __version__

    proc = subprocess.run([sys.executable, "-m", "phenorig", "--version"], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == f"phenorig {__version__}"
    proc = subprocess.run([sys.executable, "-m", "phenorig", "--help"], capture_output=True, text=True, check=True)
    assert "store" in proc.stdout
