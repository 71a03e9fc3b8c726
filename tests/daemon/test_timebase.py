"""Device->host clock fit: drift, offset, 32-bit wraps, persistent jumps vs transient stalls."""

from __future__ import annotations

import time

import numpy as np

from phenorig.daemon.timebase import ClockFit, correlate

RNG = np.random.default_rng(7)


def _stream(n, *, period_ns=33_333_333, offset_ns=5_000_000_000, drift_ppm=40.0, dev0=0):
    dev = dev0 + np.arange(n, dtype=np.int64) * period_ns
    lat = RNG.exponential(2e6, n).astype(np.int64) + 1_000_000  # >= 1 ms arrival latency
    host = (dev - dev0) * (1 + drift_ppm * 1e-6) + offset_ns + dev0 + lat
    return dev, host.astype(np.int64)


def test_fits_offset_and_drift_on_the_lower_envelope():
    dev, host = _stream(3000)
    fit = ClockFit()
    for d, h in zip(dev, host):
        fit.add(int(d), int(h))
    seg = fit.to_dict()["segments"]
    assert len(seg) == 1
    assert abs(seg[0]["drift_ppm"] - 40.0) < 2.0
    # minimum latency is 1 ms: the envelope offset is offset + ~1 ms, not offset + mean latency (3 ms)
    assert abs(seg[0]["offset_ns"] - 5_001_000_000) < 500_000
    assert abs(fit.device_to_host(int(dev[-1])) - (host[-1] - (host[-1] - dev[-1] - 5_000_000_000 - dev[-1] * 40e-6))) < 2e6


def test_unwraps_a_32bit_microsecond_counter():
    period = 2**32 * 1000  # librealsense hardware clock: 32-bit us
    dev, host = _stream(400, dev0=period - 200 * 33_333_333)
    raw = dev % period
    fit = ClockFit()
    out = [fit.add(int(d), int(h)) for d, h in zip(raw, host)]
    info = fit.to_dict()
    assert info["wrap_period_ns"] == period and len(info["wraps"]) == 1 and info["jumps"] == 0
    assert np.all(np.diff(out) > 0)
    assert len(info["segments"]) == 1
    # the reader's reconstruction from the stored description
    idx = np.arange(len(raw))
    unwrapped = raw + period * np.searchsorted(np.array(info["wraps"]), idx, side="right")
    assert np.array_equal(unwrapped, np.array(out))


def test_persistent_jump_starts_a_segment_transient_stall_does_not():
    dev, host = _stream(600)
    dev = dev.copy()
    dev[300:] += 7_000_000_000  # the device clock jumps forward by 7 s and stays there
    host = host.copy()
    host[150:153] += 400_000_000  # a 0.4 s host stall delays three frames only
    fit = ClockFit()
    for d, h in zip(dev, host):
        fit.add(int(d), int(h))
    info = fit.to_dict()
    assert info["jumps"] == 1
    assert [s["first_sample"] for s in info["segments"]] == [0, 300]
    assert info["outliers"] >= 3
    assert abs(info["segments"][1]["offset_ns"] - (info["segments"][0]["offset_ns"] - 7_000_000_000)) < 5e6


def test_no_device_time_keeps_indices():
    fit = ClockFit()
    assert fit.add(-1, 100) == -1
    fit.add(10, 110)
    assert fit.samples == 2 and fit.to_dict()["segments"][0]["first_sample"] == 1


def test_wall_clock_step_does_not_reorder(monkeypatch):
    """An NTP step of the wall clock changes the UTC mapping only, never the sample order."""
    c = correlate()
    stamps = [time.monotonic_ns()]
    real = time.time_ns
    monkeypatch.setattr(time, "time_ns", lambda: real() - 3_600_000_000_000)  # wall clock steps back 1 h
    stamps.append(time.monotonic_ns())
    assert stamps == sorted(stamps)
    assert c.to_utc_ns(stamps[1]) > c.to_utc_ns(stamps[0])
    assert c.uncertainty_ns >= 1
