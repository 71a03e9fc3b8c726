"""Campaign runs: every session store of a season, analysed in parallel on dask.distributed (issue 9, 1).

Why this shape:

- **One task per session store.** A session is the unit the analysis reads and the unit that fails
  (a damaged store, a plant the segmentation cannot split); one failing session is reported in
  ``campaign.json`` and the others go on. Exceptions are caught *inside* the task so the traceback
  travels back as data, and a worker that dies (out of memory) shows up as a failed future.
- **Resumable.** A session's outputs land in ``sessions/<name>.running/`` and are renamed to
  ``sessions/<name>/`` only when the analysis finished, with a ``session.json`` marker written last.
  A session whose marker is newer than every file of its store is skipped on the next run, so a
  campaign interrupted after 300 of 400 plants restarts where it stopped, and a store re-recorded
  since is analysed again.
- **LocalCluster by default, a scheduler address for a cluster.** One single-threaded worker
  process per core (the reconstruction is NumPy/Open3D and holds the GIL in places), with an
  explicit memory limit per worker so one huge session is restarted by its nanny instead of
  swapping the laptop to death. ``scheduler="tcp://host:8786"`` uses an existing cluster; the
  stores' paths (or fsspec URLs) must then be readable from the workers.
- **Merged tables.** Each campaign gets ``traits.csv``/``leaves.csv`` + Parquet with a
  ``session_id`` and a ``timestamp_utc`` (session start) per row
  (:mod:`phenorig.analysis.campaign_tables`); stores are found by :mod:`phenorig.analysis.discovery`.

Output layout under ``out_dir``::

    <campaign>/campaign.json                  sessions, status, failures, provenance
    <campaign>/traits.csv|parquet, leaves.csv|parquet
    <campaign>/plants/<plant_id>/<timestamp>_<session>/*.ply   per-plant exports
    <campaign>/sessions/<store name>/         one session's outputs + session.json (health)

The campaign of a store is its ``metadata["campaign"]``, else the name of the directory holding it.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from phenorig.analysis.campaign_tables import SessionOutcome, json_default, write_campaign
from phenorig.analysis.discovery import SessionInput, discover_sessions, is_url, open_fs
from phenorig.analysis.errors import CampaignError

log = logging.getLogger(__name__)

#: marker written last into a finished session's output directory
MARKER = "session.json"
#: dask event topic the tasks report their start on (drives the per-session progress bars)
TOPIC = "phenorig-batch"
_RUNNING = ".running"
#: above this many sessions, finished sessions' bars are hidden (failures stay visible)
MAX_VISIBLE_SESSIONS = 40

Analyze = Callable[..., Any]


@dataclass(frozen=True)
class CampaignResult:
    """All sessions' outcomes and the per-campaign output directories."""

    out_dir: Path
    sessions: tuple[SessionOutcome, ...]
    campaigns: dict[str, Path]
    wall_s: float
    #: seconds from the first task submitted to the last result (cluster start-up excluded)
    compute_s: float = 0.0

    @property
    def failed(self) -> tuple[SessionOutcome, ...]:
        return tuple(s for s in self.sessions if s.status == "failed")

    @property
    def ok(self) -> bool:
        return not self.failed

    def count(self, status: str) -> int:
        return sum(1 for s in self.sessions if s.status == status)


# ------------------------------------------------------------------------------------ worker side


def _utc_iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).isoformat().replace("+00:00", "Z")


def session_start_utc(reader: Any) -> str | None:
    """The session's start time, ISO 8601 UTC, from the store's root attributes (or its clock pair)."""
    attrs = dict(reader.attrs)
    inner = attrs.get("phenorig")
    if isinstance(inner, dict):
        attrs = {**attrs, **inner}
    for key in ("start_utc", "started_utc", "start_time_utc", "start_utc_ns", "start_time_utc_ns", "start_time", "started"):
        v = attrs.get(key)
        if isinstance(v, int | float) and not isinstance(v, bool) and v > 1e17:
            return _utc_iso(int(v))
        if isinstance(v, str) and v:
            try:
                return datetime.fromisoformat(v.replace("Z", "+00:00")).astimezone(UTC).isoformat().replace("+00:00", "Z")
            except ValueError:
                continue
    clock = getattr(reader, "clock", None)
    if isinstance(clock, dict):
        for key in ("utc_ns", "t_utc_ns", "wall_ns"):
            if isinstance(clock.get(key), int | float):
                return _utc_iso(int(clock[key]))
    return None


def _peak_rss() -> int | None:
    try:
        import resource
    except ImportError:  # not on POSIX
        return None
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024  # Linux reports KiB


def _worker_name() -> str | None:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return None


def _announce(token: str) -> None:
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):
        return
    w.log_event(TOPIC, {"token": token, "state": "running", "worker": w.address})


def _one_core_per_worker() -> None:
    """Hold a single-threaded worker process to one core, as LocalCluster's one-worker-per-core intends.

    The nanny sets OMP/MKL/OpenBLAS threads to 1 before spawning a worker, but Open3D's own thread
    pool (``open3d.utility.set_max_threads``), OpenCV's and Blosc's ignore those variables: one
    "single-threaded" worker then used ~1.3 cores in bench/campaign.py and two workers could not
    scale. Applied only in nanny-spawned single-thread workers (OMP_NUM_THREADS=1 set by the nanny),
    never in the client's own process.
    """
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):
        return
    if w.state.nthreads != 1 or os.environ.get("OMP_NUM_THREADS") != "1":
        return
    import cv2
    import numcodecs.blosc
    import open3d

    open3d.utility.set_max_threads(1)
    cv2.setNumThreads(1)
    numcodecs.blosc.set_nthreads(1)


def _local_path(store: str) -> str:
    return store[len("file://"):] if store.startswith("file://") else store




def params_digest(params: Any) -> str:
    """A digest of the analysis parameters (their dataclass repr), kept in each session's marker:
    outputs made with other parameters (``--species``, ``--crop-radius``, ``--no-stray-leaves``) are
    not up to date for a resume."""
    import hashlib

    return hashlib.sha256(repr(params).encode()).hexdigest()[:16]


def run_session(session: SessionInput, final_dir: str, analyze: Analyze, params: Any = None) -> SessionOutcome:
    """Analyse one store into ``final_dir`` (runs on a worker). Never raises for a bad session.

    The analysis writes into ``<final_dir>.running``; on success the marker (with the recording
    health) is written and the directory renamed over the previous outputs. On failure the partial
    outputs stay in ``<final_dir>.failed`` with the marker carrying the error, for inspection.
    """
    from phenorig.analysis.report.health import session_health
    from phenorig.store import SessionReader

    _announce(f"{session.campaign}/{session.name}")
    _one_core_per_worker()
    t0, c0 = time.perf_counter(), time.process_time()
    final = Path(final_dir)
    work = final.with_name(final.name + _RUNNING)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    store = _local_path(session.store)
    error = tb = analysis_status = stamp = None
    health: dict[str, Any] = {}
    staged: Path | None = None
    try:
        try:
            if is_url(store):
                staged = Path(tempfile.mkdtemp(prefix="phenorig-stage-"))
                store = stage_store(session.store, staged)
            reader = SessionReader(store)
            stamp = session_start_utc(reader)
            health = session_health(reader)
        except Exception as exc:  # noqa: BLE001 - a damaged store is one failed session, not a failed campaign
            error, tb = f"{type(exc).__name__}: {exc}", traceback.format_exc()
        if error is None:
            try:
                result = analyze(store, work) if params is None else analyze(store, work, params)
                status = result.get("status", "ok") if isinstance(result, dict) else getattr(result, "status", "ok")
                analysis_status = str(status or "") or "ok"
                # analyze_session: "ok" | "partial: ..." (some plants failed; kept) | "failed: ..."
                if analysis_status.lower().startswith(("failed", "error")):
                    error = f"analysis {analysis_status}"
            except Exception as exc:  # noqa: BLE001 - collected and reported; the other sessions go on
                error, tb = f"{type(exc).__name__}: {exc}", traceback.format_exc()
    finally:
        if staged is not None:
            shutil.rmtree(staged, ignore_errors=True)
    if error is None and not (work / "traits.csv").exists():
        error = f"analysis of {store} wrote no traits.csv into {work}; its outputs are incomplete"
    outcome = SessionOutcome(
        store=session.store, name=session.name, campaign=session.campaign, session_id=session.session_id,
        plant_id=session.plant_id, status="failed" if error else "ok", out_dir=str(final), timestamp_utc=stamp,
        error=error, traceback=tb, analysis_status=analysis_status, duration_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
        worker=_worker_name(), peak_rss_bytes=_peak_rss(), health=health, params_digest=params_digest(params),
    )
    (work / MARKER).write_text(json.dumps(asdict(outcome), indent=2, default=json_default))
    target = final if outcome.status == "ok" else final.with_name(final.name + ".failed")
    shutil.rmtree(target, ignore_errors=True)
    os.replace(work, target)
    if outcome.status == "ok":
        shutil.rmtree(final.with_name(final.name + ".failed"), ignore_errors=True)
    return outcome


def stage_store(url: str, into: Path) -> str:
    """Copy a store named by an fsspec URL (s3://, gs://, memory://, ...) into a local directory.

    :class:`phenorig.store.SessionReader` reads local directories (it verifies every committed chunk
    file, which needs a file system); a worker stages a remote store once, analyses the copy and
    deletes it. Returns the local store path.
    """
    fs, path = open_fs(url)
    local = into / os.path.basename(path.rstrip("/"))
    fs.get(path.rstrip("/") + "/", str(local) + "/", recursive=True)
    return str(local)


def _resumable(session: SessionInput, final: Path, digest: str) -> SessionOutcome | None:
    """The previous outcome when the session's outputs are newer than its store and were made with
    the parameters of digest ``digest`` (:func:`params_digest`), else None."""
    marker = final / MARKER
    if session.mtime is None or not marker.is_file() or not (final / "traits.csv").is_file():
        return None
    if marker.stat().st_mtime <= session.mtime:
        return None
    try:
        data = json.loads(marker.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if data.get("status") != "ok" or data.get("params_digest") != digest:
        return None
    known = {f for f in SessionOutcome.__dataclass_fields__}
    prev = SessionOutcome(**{k: v for k, v in data.items() if k in known})
    return SessionOutcome(**{**asdict(prev), "status": "skipped", "store": session.store, "duration_s": 0.0})


# ------------------------------------------------------------------------------------ progress


class _Bars:
    """A rich progress bar per campaign and per session; quiet when ``enabled`` is False."""

    def __init__(self, enabled: bool, sessions: Sequence[SessionInput]) -> None:
        self.enabled = enabled
        self._lock = threading.Lock()
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
        from rich.table import Column

        self.progress = Progress(
            TextColumn("{task.description}", table_column=Column(no_wrap=True, min_width=24)),
            BarColumn(bar_width=24), MofNCompleteColumn(),
            TextColumn("{task.fields[state]}"), TimeElapsedColumn(),
            console=Console(stderr=True), transient=False,
        )
        self.campaign_task: dict[str, Any] = {}
        self.session_task: dict[str, Any] = {}
        for camp in sorted({s.campaign for s in sessions}):
            members = [s for s in sessions if s.campaign == camp]
            self.campaign_task[camp] = self.progress.add_task(f"[bold]campaign {camp}", total=len(members), state="")
            for s in members:
                self.session_task[f"{camp}/{s.name}"] = self.progress.add_task(f"  {s.name}", total=1, state="queued")

    def __enter__(self) -> _Bars:
        if self.enabled:
            self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self.progress.stop()

    def running(self, token: str, worker: str | None = None) -> None:
        """A task reported its start (``token`` is ``campaign/name``, see :func:`run_session`)."""
        if self.enabled and token in self.session_task:
            with self._lock:
                self.progress.update(self.session_task[token], state=f"running on {worker}" if worker else "running")

    def done(self, outcome: SessionOutcome) -> None:
        if not self.enabled:
            return
        with self._lock:
            state = {"ok": "[green]done", "skipped": "[cyan]up to date", "failed": f"[red]failed: {outcome.error}"}
            # with many sessions only the queued/running ones and the failures stay on screen
            keep = len(self.session_task) <= MAX_VISIBLE_SESSIONS or outcome.status == "failed"
            self.progress.update(self.session_task[f"{outcome.campaign}/{outcome.name}"], completed=1, visible=keep,
                                 state=state.get(outcome.status, outcome.status)[:60])
            self.progress.advance(self.campaign_task[outcome.campaign])


# ------------------------------------------------------------------------------------ the run


def _default_analyze() -> Analyze:
    try:
        from phenorig.analysis.session import analyze_session
    except ImportError as exc:
        msg = f"phenorig.analysis.session.analyze_session is not available ({exc}); pass analyze=<callable>"
        raise CampaignError(msg) from exc
    return analyze_session


def _memory_limit(n_workers: int) -> int:
    import psutil

    # leave a fifth for the client and the OS; the nanny restarts a worker that goes above this
    return int(psutil.virtual_memory().total * 0.8 / max(1, n_workers))


def _client(scheduler: str | None, workers: int | None, memory_limit: int | str | None, processes: bool):
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except OSError as exc:
            msg = f"cannot reach the dask scheduler at {scheduler} ({exc}); start one with `dask scheduler` or drop --scheduler"
            raise CampaignError(msg) from exc
    import dask

    n = workers or os.cpu_count() or 1
    # saturation 1.0: a worker holds only the session it runs, so a session that kills its worker
    # (a segfault in a native library, the memory limit) takes no queued innocent session with it
    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=processes,
            memory_limit=memory_limit if memory_limit is not None else _memory_limit(n),
            dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,  # loopback, any free port
        )
    return Client(cluster), cluster


def run_campaign(
    inputs: Sequence[str],
    out_dir: str | os.PathLike[str],
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    analyze: Analyze | None = None,
    params: Any = None,
    resume: bool = True,
    progress: bool = True,
    memory_limit: int | str | None = None,
    processes: bool = True,
) -> CampaignResult:
    """Analyse every session store found in ``inputs`` into ``out_dir``, in parallel.

    ``analyze(store_path, out_dir[, params])`` does one session (default
    :func:`phenorig.analysis.session.analyze_session`) and must write ``traits.csv`` (and may write
    ``leaves.csv``, ``*.ply``, ``*.png``, ``*.provenance.json``) into the directory it is given.
    ``scheduler`` is the address of an existing dask scheduler; without it a LocalCluster of
    ``workers`` (default: one per core) single-threaded processes runs, each with ``memory_limit``
    bytes (default: 80 % of RAM shared out). Failures are collected in the result and in
    ``campaign.json``, never raised; :class:`CampaignError` is raised only when nothing can run.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    sessions = discover_sessions(inputs)
    analyze = analyze or _default_analyze()
    finals = {(s.campaign, s.name): out / s.campaign / "sessions" / s.name for s in sessions}
    digest = params_digest(params)
    outcomes: list[SessionOutcome] = []
    todo: list[SessionInput] = []
    for s in sessions:
        prev = _resumable(s, finals[(s.campaign, s.name)], digest) if resume else None
        if prev is None:
            todo.append(s)
        else:
            outcomes.append(prev)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        msg = f"cannot create the output directory {out} ({exc}); pass a writable --out"
        raise CampaignError(msg) from exc
    with _Bars(progress, sessions) as bars:
        for o in outcomes:
            bars.done(o)
        compute = [0.0]
        if todo:
            outcomes.extend(_run_on_dask(todo, finals, analyze, params, bars, scheduler, workers, memory_limit, processes, compute))
    order = {(s.campaign, s.name): i for i, s in enumerate(sessions)}
    outcomes.sort(key=lambda o: order[(o.campaign, o.name)])
    campaigns = {c: write_campaign(out / c, [o for o in outcomes if o.campaign == c]) for c in sorted({s.campaign for s in sessions})}
    return CampaignResult(out_dir=out, sessions=tuple(outcomes), campaigns=campaigns, wall_s=time.perf_counter() - t0,
                          compute_s=compute[0])


def _run_on_dask(todo, finals, analyze, params, bars, scheduler, workers, memory_limit, processes,
                 compute: list[float]) -> list[SessionOutcome]:
    from distributed import as_completed

    client, cluster = _client(scheduler, workers, memory_limit, processes)
    results: list[SessionOutcome] = []
    try:
        client.subscribe_topic(TOPIC, lambda event: bars.running(event[1].get("token"), event[1].get("worker")))
        futures = {}
        t_submit = time.perf_counter()
        for s in todo:
            fut = client.submit(run_session, s, str(finals[(s.campaign, s.name)]), analyze, params,
                                key=f"phenorig-session-{s.campaign}-{s.name}-{time.time_ns()}", pure=False,
                                priority=s.size_bytes >> 10)  # biggest first (store_stat)
            futures[fut] = s
        for fut in as_completed(futures):
            s = futures[fut]
            if fut.status == "finished":
                outcome = fut.result()
            else:  # the worker died (memory limit, segfault) or the task was cancelled
                exc = fut.exception() if fut.status == "error" else None
                hint = ("; the worker process died while analysing it (memory limit reached, or a crash in a "
                        "native library): check the worker log, raise the memory limit or analyse it alone"
                        if type(exc).__name__ == "KilledWorker" else "")
                outcome = SessionOutcome(
                    store=s.store, name=s.name, campaign=s.campaign, session_id=s.session_id, plant_id=s.plant_id,
                    status="failed", out_dir=str(finals[(s.campaign, s.name)]),
                    error=(f"{type(exc).__name__}: {exc}" if exc else f"task {fut.status}") + hint,
                )
            results.append(outcome)
            bars.done(outcome)
            if outcome.status == "failed":
                log.warning("session %s (%s) failed: %s", s.name, s.store, outcome.error)
        compute[0] = time.perf_counter() - t_submit
        client.unsubscribe_topic(TOPIC)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return results
