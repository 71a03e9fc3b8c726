"""Helpers shared by the driver tests (imported by conftest.py and the test modules)."""

from __future__ import annotations

import collections
import os
import time
from pathlib import Path

import pytest

EXAMPLES: collections.Counter[str] = collections.Counter()
REALDATA = Path(__file__).resolve().parents[2].parent / "shared" / "realdata"
VN100_LOG = REALDATA / "vn100_ymr_log.bin"


def count_example(name: str) -> None:
    """Count one hypothesis example (printed in the terminal summary)."""
    EXAMPLES[name] += 1


def hw_urls(driver: str, fake_url: str) -> list:
    """The fake URL, plus a bench device from ``PHENORIG_HW_<DRIVER>`` (marked ``hardware``)."""
    urls: list = [fake_url]
    real = os.environ.get(f"PHENORIG_HW_{driver.upper().replace('-', '_').replace('+', '_')}")
    if real:
        urls.append(pytest.param(real, marks=pytest.mark.hardware))
    return urls


def read_for(dev, seconds: float) -> list:
    """Every record a streaming device delivers in ``seconds``."""
    out: list = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        out += dev.read(timeout=min(0.2, max(t_end - time.monotonic(), 0.0)))
    return out


def wait_until(pred, timeout: float = 3.0, step: float = 0.01) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(step)
    return pred()
