"""Campaign orchestration (analysis/batch.py) on real stores and real dask clusters.

The per-session analysis here is a real but trivial callable (:func:`tiny_analyze`): it opens the
store with SessionReader and writes a one-row traits.csv from what it reads. That is legitimate for
these tests because batch's job is orchestration (discovery, parallel runs, resume, failure
isolation, merging); the end-to-end test with the real analyze_session is test_batch_e2e.py.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phenorig.analysis.batch import run_campaign
from phenorig.analysis.campaign_tables import find_campaigns, load_campaign
from phenorig.analysis.discovery import discover_sessions
from phenorig.analysis.errors import NoSessionsError
from phenorig.analysis.export import read_labelled_ply, write_labelled_ply
from phenorig.store import SessionReader, SessionWriter


VENV_BIN = Path(sys.executable).parent


def write_store(path: Path, plant_id: str, *, campaign: str = "spring", start_utc: str | None = None,
                height_m: float = 0.5, fail: bool = False, frames: int = 3, reconnects: int = 0,
                drops: int = 0, ply: bool = False, crash: bool = False) -> Path:
    """A small but real session store: turntable + camera streams, events, drops."""
    meta = {"plant_id": plant_id, "genotype": "B73", "campaign": campaign, "operator": "t", "notes": "crash" if crash else "fail" if fail else ""}
    with SessionWriter(path, kind="turntable", metadata=meta, config={"truth": {"height_m": height_m}, "ply": ply},
                       fsync=False, autoflush=False) as w:
        if start_utc:
            w.set_attrs(start_utc=start_utc)
        tt = w.add_stream("turntable", fields={"angle_deg": ("f8", ()), "commanded_deg": ("f8", ())})
        cam = w.add_camera("d435i", color_shape=(16, 16, 3), depth_shape=(16, 16), color_codec="lossless")
        for i in range(frames):
            t = 1_000_000_000 + i * 100_000_000
            tt.append(t_host_ns=t, angle_deg=i * 10.0, commanded_deg=i * 10.0)
            color = np.full((16, 16, 3), (30, 160 + i, 40), np.uint8)
            cam.append(t_host_ns=t, t_device_ns=t, frame_number=i, color=color, depth=np.full((16, 16), 500 + i, np.uint16))
        if drops:
            cam.count_drop(drops, reason="queue full")
        for _ in range(reconnects):
            w.event("reconnect", "camera d435i reconnected", device="d435i")
    return path


def tiny_analyze(store_path: str, out_dir: str, params: object = None) -> dict:
    """Read the store, write traits.csv/leaves.csv/provenance/PLY/PNG as analyze_session does."""
    r = SessionReader(store_path)
    if r.metadata.get("notes") == "crash":  # a segfault in a native library takes the worker down
        os._exit(3)
    if r.metadata.get("notes") == "fail":
        msg = f"{store_path}: plant could not be segmented (test failure)"
        raise ValueError(msg)
    time.sleep(0.3)  # long enough that two workers both get work
    out = Path(out_dir)
    cam = r.stream("cameras/d435i")
    depth = cam["depth"][:].astype(float) * 1e-3
    height = float(r.config["truth"]["height_m"])
    row = {"plant_id": r.metadata["plant_id"], "session_id": r.session_id, "height_m": height,
           "convex_hull_volume_m3": height ** 3 / 10, "total_leaf_area_m2": height ** 2 / 5,
           "leaf_count": len(cam), "projected_area_m2": float(depth.mean())}
    pd.DataFrame([row]).to_csv(out / "traits.csv", index=False)
    pd.DataFrame([{"plant_id": row["plant_id"], "leaf_index": i, "length_m": height / 2 + i * 0.01} for i in range(2)]
                 ).to_csv(out / "leaves.csv", index=False)
    (out / "traits.provenance.json").write_text(json.dumps({"height_m": {"method": "truth passthrough", "params": {}}}))
    if r.config.get("ply"):  # Open3D is a slow import on a loaded machine: only where a test needs it
        g = np.stack(np.meshgrid(np.arange(10), np.arange(5)), -1).reshape(-1, 2) * 0.002  # a 2 x 1 cm blade
        pts = np.vstack([np.random.default_rng(0).random((20, 3)), np.c_[g, np.full(len(g), height)]])
        labels = np.r_[np.zeros(10), np.ones(10), np.full(len(g), 2)]  # scene, stem, leaf 1
        write_labelled_ply(out / "organs.ply", pts, labels)
    import cv2

    cv2.imwrite(str(out / "preview.png"), np.kron(cam["color"][0], np.ones((8, 8, 1), np.uint8))[:, :, ::-1])
    return {"status": "ok"}


@pytest.fixture
def campaign_dir(tmp_path: Path) -> Path:
    root = tmp_path / "spring"
    write_store(root / "A1_d0.zarr", "A1", start_utc="2026-05-01T09:00:00+00:00", height_m=0.30, reconnects=2, drops=3, ply=True)
    write_store(root / "A2_d0.zarr", "A2", start_utc="2026-05-01T09:10:00+00:00", height_m=0.35)
    write_store(root / "nested" / "A1_d3.zarr", "A1", start_utc="2026-05-04T09:00:00+00:00", height_m=0.42, ply=True)
    write_store(root / "B9_d0.zarr", "B9", start_utc="2026-05-01T09:20:00+00:00", fail=True)
    (root / "notes").mkdir()
    (root / "notes" / "readme.txt").write_text("not a store")
    (root / "other.zarr").mkdir()
    (root / "other.zarr" / "zarr.json").write_text(json.dumps({"zarr_format": 3, "node_type": "group", "attributes": {}}))
    return root


def test_discover_finds_only_phenorig_stores(campaign_dir: Path, tmp_path: Path) -> None:
    found = discover_sessions([str(campaign_dir), str(campaign_dir / "A2_d0.zarr")])  # duplicate ignored
    assert sorted(s.name for s in found) == ["A1_d0", "A1_d3", "A2_d0", "B9_d0"]
    assert {s.campaign for s in found} == {"spring"}
    assert {s.plant_id for s in found} == {"A1", "A2", "B9"}
    assert all(s.mtime and s.mtime > 0 for s in found)
    # the simulator's layout: <plant_id>/session.zarr under a campaign directory without metadata campaign
    sim = tmp_path / "sim_run"
    for pid in ("P1", "P2"):
        write_store(sim / pid / "session.zarr", pid, campaign="")
    names = {(s.campaign, s.name) for s in discover_sessions([str(sim)])}
    assert names == {("sim_run", "P1_session"), ("sim_run", "P2_session")}
    (tmp_path / "empty").mkdir()
    with pytest.raises(NoSessionsError, match="no phenorig session store"):
        discover_sessions([str(tmp_path / "empty")])
    with pytest.raises(NoSessionsError, match="does not exist"):
        discover_sessions([str(tmp_path / "nope")])


def test_local_cluster_campaign_failure_isolated_and_merged(campaign_dir: Path, tmp_path: Path) -> None:
    import dask
    import distributed  # noqa: F401  (its defaults must be in dask.config before we override one)

    write_store(campaign_dir / "Z1_d0.zarr", "Z1", crash=True)
    out = tmp_path / "out"
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):  # don't retry the crash 3 times
        res = run_campaign([str(campaign_dir)], out, workers=2, analyze=tiny_analyze, progress=True)
    by = {s.name: s for s in res.sessions}
    assert by["Z1_d0"].status == "failed" and "KilledWorker" in by["Z1_d0"].error
    assert by["B9_d0"].status == "failed" and "could not be segmented" in by["B9_d0"].error
    assert "ValueError" in by["B9_d0"].traceback
    assert [by[n].status for n in ("A1_d0", "A1_d3", "A2_d0")] == ["ok"] * 3
    assert len({by[n].worker for n in ("A1_d0", "A1_d3", "A2_d0")}) >= 1 and by["A1_d0"].worker.startswith("tcp://")
    assert by["A1_d0"].peak_rss_bytes > 10 << 20
    # the recording health travelled with the outcome
    h = by["A1_d0"].health
    assert h["reconnects"] == 2 and h["drops"] == 3 and h["streams"]["cameras/d435i"]["samples"] == 3
    camp = out / "spring"
    assert find_campaigns(out) == [camp]
    traits = pd.read_csv(camp / "traits.csv")
    assert list(traits.columns[:3]) == ["plant_id", "session_id", "height_m"]
    assert len(traits) == 3 and set(traits["plant_id"]) == {"A1", "A2"}
    assert traits["timestamp_utc"].tolist() == ["2026-05-01T09:00:00Z", "2026-05-01T09:10:00Z", "2026-05-04T09:00:00Z"]
    assert traits["height_m"].tolist() == [0.30, 0.35, 0.42]
    pq = pd.read_parquet(camp / "traits.parquet")
    assert pq["leaf_count"].dtype.kind == "i" and len(pq) == 3
    leaves = pd.read_csv(camp / "leaves.csv")
    assert len(leaves) == 6 and leaves["session_id"].notna().all() and "timestamp_utc" in leaves
    summary = load_campaign(camp)
    assert summary["counts"]["failed"] == 2 and summary["counts"]["ok"] == 3
    assert (camp / "sessions" / "B9_d0.failed" / "session.json").exists()
    assert not (camp / "sessions" / "B9_d0").exists()
    plies = sorted(p.relative_to(camp / "plants" / "A1").as_posix() for p in (camp / "plants" / "A1").rglob("*.ply"))
    assert plies == [f"2026-05-0{d}T090000Z_A1_d{d - 1}/{f}" for d in (1, 4) for f in ("fused.ply", "leaves/leaf_01.ply", "organs.ply")]
    pts, labels = read_labelled_ply(camp / "plants" / "A1" / "2026-05-01T090000Z_A1_d0" / "organs.ply")
    assert pts.shape == (70, 3) and set(labels) == {0, 1, 2}


def test_resume_skips_up_to_date_sessions(campaign_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    kw = dict(workers=2, analyze=tiny_analyze, progress=False, processes=False)
    first = run_campaign([str(campaign_dir)], out, **kw)
    assert first.count("ok") == 3 and first.count("failed") == 1
    again = run_campaign([str(campaign_dir)], out, **kw)
    assert {s.name: s.status for s in again.sessions} == {"A1_d0": "skipped", "A2_d0": "skipped", "A1_d3": "skipped", "B9_d0": "failed"}
    assert len(pd.read_csv(out / "spring" / "traits.csv")) == 3  # skipped sessions still merged
    # re-recorded (newer) store is analysed again
    time.sleep(0.05)
    chunk = next((campaign_dir / "A2_d0.zarr").rglob("zarr.json"))
    os.utime(chunk, None)
    third = run_campaign([str(campaign_dir / "A2_d0.zarr"), str(campaign_dir / "A1_d0.zarr")], out, **kw)
    assert {s.name: s.status for s in third.sessions} == {"A2_d0": "ok", "A1_d0": "skipped"}
    forced = run_campaign([str(campaign_dir / "A1_d0.zarr")], out, resume=False, **kw)
    assert forced.sessions[0].status == "ok"
    # outputs made with other analysis parameters are not up to date
    other = run_campaign([str(campaign_dir / "A1_d0.zarr")], out, params={"species": "sugar_beet"}, **kw)
    assert other.sessions[0].status == "ok"
    assert run_campaign([str(campaign_dir / "A1_d0.zarr")], out, params={"species": "sugar_beet"}, **kw).sessions[0].status == "skipped"
    assert run_campaign([str(campaign_dir / "A1_d0.zarr")], out, **kw).sessions[0].status == "ok"


def test_fsspec_url_store_is_staged(tmp_path: Path) -> None:
    import fsspec

    local = write_store(tmp_path / "src" / "C1.zarr", "C1", campaign="remote", height_m=0.61)
    fs = fsspec.filesystem("memory")
    fs.put(str(local), "/bucket/season/C1.zarr", recursive=True)
    try:
        # threads share the in-memory file system with this process; a real cluster would use s3://
        res = run_campaign(["memory://bucket/season"], tmp_path / "out", workers=1, analyze=tiny_analyze,
                           progress=False, processes=False)
        assert [s.status for s in res.sessions] == ["ok"], res.sessions[0].error
        assert res.sessions[0].store.startswith("memory://") and res.sessions[0].store.endswith("/bucket/season/C1.zarr")
        assert pd.read_csv(tmp_path / "out" / "remote" / "traits.csv")["height_m"].tolist() == [0.61]
    finally:
        fs.rm("/bucket", recursive=True)


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


@pytest.mark.timeout(60)
def test_real_dask_scheduler_and_two_workers(campaign_dir: Path, tmp_path: Path) -> None:
    dask = VENV_BIN / "dask"
    if not dask.exists():
        pytest.skip(f"{dask} not found; install dask[distributed]")
    sched_file = tmp_path / "scheduler.json"
    # scheduler and workers unpickle tiny_analyze by reference: they need this directory on their path
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])}
    common = dict(stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True, cwd=tmp_path, env=env)
    procs: list[subprocess.Popen] = []
    try:
        procs.append(subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                       "--no-dashboard", "--no-show", "--scheduler-file", str(sched_file)], **common))
        deadline = time.monotonic() + 30
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert procs[0].poll() is None, procs[0].stderr.read().decode()
            assert time.monotonic() < deadline, "dask scheduler did not start"
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            procs.append(subprocess.Popen([str(dask), "worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                                           "--no-dashboard", "--no-nanny", "--host", "127.0.0.1", "--name", f"w{i}",
                                           "--memory-limit", "2GiB"], **common))
        from distributed import Client

        with Client(address, timeout="20s") as c:
            c.wait_for_workers(2, timeout=40)
        res = run_campaign([str(campaign_dir)], tmp_path / "out", scheduler=address, analyze=tiny_analyze, progress=False)
        assert res.count("ok") == 3 and res.count("failed") == 1
        assert len({s.worker for s in res.sessions}) == 2  # both workers did work
        assert all(s.worker.startswith("tcp://127.0.0.1:") for s in res.sessions)
    finally:
        for p in reversed(procs):
            _kill(p)
    assert all(p.poll() is not None for p in procs)
