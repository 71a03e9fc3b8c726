"""The recorder's camera queues share one byte budget (``recorder.camera_queue_mb``): a camera whose
writer falls behind may buffer what the others do not use; every drop is counted; the budget is
returned as frames are written."""

from __future__ import annotations

import threading
import time
from collections import Counter

import numpy as np

from phenorig.daemon.recorder import MIN_CAMERA_QUEUE, ByteBudget, StreamSink


class SlowWriter:
    """The store side of a sink (StreamWriter's append / count_drop / set_attrs), held until released."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.appended = 0
        self.dropped: Counter[str] = Counter()
        self.fields = {"depth": ("u2", (8, 8))}

    def append(self, **values):
        self.release.wait(10)
        self.appended += 1

    def count_drop(self, n=1, reason="dropped"):
        self.dropped[reason] += n

    def set_attrs(self, **attrs):
        pass


def _frame(i: int) -> dict:
    return {"t_host_ns": i, "t_device_ns": i, "frame_number": i, "depth": np.zeros((8, 8), np.uint16)}


def _put_one_into_the_writer(sink: StreamSink) -> None:
    """One frame the (held) writer has taken off the queue: the queue is empty again, deterministically."""
    assert sink.put(_frame(0))
    deadline = time.monotonic() + 5
    while sink.queued and time.monotonic() < deadline:
        time.sleep(0.005)
    assert sink.queued == 0


def test_a_lagging_camera_uses_the_shared_budget_and_drops_are_counted():
    frame_bytes = 1000
    budget = ByteBudget(10 * frame_bytes)
    slow_w, fast_w = SlowWriter(), SlowWriter()
    slow = StreamSink("cameras/kinect", slow_w, maxsize=120, device_clock=True, budget=budget, sample_bytes=frame_bytes)
    fast = StreamSink("cameras/d435i", fast_w, maxsize=120, device_clock=True, budget=budget, sample_bytes=frame_bytes)
    try:
        _put_one_into_the_writer(slow)
        _put_one_into_the_writer(fast)
        accepted = sum(slow.put(_frame(i)) for i in range(1, 31))
        # the lagging camera's queue takes the whole shared budget, not half of it
        assert accepted == 10 and budget.used == budget.limit
        assert slow.dropped["queue full"] == 20
        # the budget is used up, yet the other camera still queues its minimum
        assert sum(fast.put(_frame(i)) for i in range(1, MIN_CAMERA_QUEUE + 1)) == MIN_CAMERA_QUEUE
        assert not fast.put(_frame(99)) and fast.dropped["queue full"] == 1
    finally:
        slow_w.release.set()
        fast_w.release.set()
        slow.close(timeout=10)
        fast.close(timeout=10)
    assert slow_w.appended == 11 and fast_w.appended == MIN_CAMERA_QUEUE + 1
    assert budget.used == 0 and budget.peak == 14 * frame_bytes
    # the counts reach the store
    assert slow_w.dropped["queue full"] == 20 and fast_w.dropped["queue full"] == 1


def test_a_replay_waits_for_budget_instead_of_dropping():
    budget = ByteBudget(4 * 100)
    w = SlowWriter()
    sink = StreamSink("cameras/rec", w, maxsize=120, device_clock=True, budget=budget, sample_bytes=100)
    try:
        _put_one_into_the_writer(sink)
        for i in range(1, 5):
            assert sink.put(_frame(i))  # the whole budget
        threading.Timer(0.2, w.release.set).start()
        assert all(sink.put(_frame(i), wait_s=5.0) for i in range(5, 20))  # waits for the writer
    finally:
        w.release.set()
        sink.close(timeout=10)
    assert w.appended == 20 and not sink.dropped and budget.used == 0
