"""Free-space guard."""

from __future__ import annotations

import pytest

from phenorig.daemon.disk import DiskMonitor, free_bytes, require_free
from phenorig.daemon.errors import DiskSpaceError


def test_free_bytes_of_a_path_not_yet_created(tmp_path):
    assert free_bytes(tmp_path / "a" / "b") > 0


def test_require_free_refuses_below_minimum(tmp_path):
    with pytest.raises(DiskSpaceError, match="min_free_gb"):
        require_free(tmp_path, 10**9, usage=lambda p: 5 * 10**8)
    assert require_free(tmp_path, 10**9, usage=lambda p: 2 * 10**9) == 2 * 10**9


def test_monitor_is_rate_limited():
    calls = []
    free = [10**10]

    def usage(p):
        calls.append(p)
        return free[0]

    m = DiskMonitor("/x", 10**9, interval_s=2.0, usage=usage)
    assert not m.low(now=0.0)
    free[0] = 10
    assert not m.low(now=1.0)  # cached
    assert m.low(now=2.0)
    assert len(calls) == 2
