"""The campaign engine: Dask (``dask.distributed``) runs whole runs as tasks, one machine to a cluster.

By default an embedded ``LocalCluster`` with one single-threaded worker process per core is
started and stopped around the campaign (scheduler, workers and dashboard bound to
127.0.0.1). ``--scheduler tcp://HOST:8786`` (or ``DASK_SCHEDULER_ADDRESS``) uses an existing
cluster instead. A task is one run (:func:`agisim_replay.campaign.task.execute`); its input
is the run's spec (a few hundred bytes: the log is read by the worker from the path or URL the
plan names). A run that fails returns a failed row; a worker that dies has its runs retried by
the scheduler (``distributed.scheduler.allowed-failures`` times, ``--retries`` for the
embedded cluster) and then recorded as failed.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import IO, Any

from .. import __version__
from ..errors import AgisimError, UsageError
from .plan import RunSpec

#: env var: default number of local worker processes (0 = one worker thread in this process)
WORKERS_ENV = "AGISIM_REPLAY_WORKERS"
#: Dask settings of the embedded cluster. Dask's nanny starts workers with
#: MALLOC_TRIM_THRESHOLD_=65536, which also switches off glibc's adaptive mmap threshold: every
#: array of a run is then mapped and page-faulted afresh, and a run costs 2x the CPU time of the
#: same run in a plain process (measured: 0.27 s vs 0.14 s for 24 000 samples). Workers of an
#: existing cluster should be started without it (docs/campaigns.md).
#: The worker's statistical profiler (a thread sampling the task's stack every 10 ms) is off too:
#: tasks are whole runs, whose profile is ours to take.
WORKER_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                 "distributed.worker.profile.enabled": False,
                 "distributed.admin.system-monitor.gil.enabled": False}


@dataclass(frozen=True)
class EngineOptions:
    """Where runs execute: ``scheduler`` address (None: embedded cluster of ``workers``
    processes, 0 = a worker thread in this process), ``dashboard`` address of the embedded
    cluster (None: none), ``retries``: worker deaths a run may see before it fails."""

    scheduler: str | None = None
    workers: int | None = None
    dashboard: str | None = "127.0.0.1:8787"
    retries: int = 2


def add_engine_arguments(p: argparse.ArgumentParser) -> None:
    """The engine options shared by ``campaign`` and ``validate``."""
    g = p.add_argument_group("engine (Dask)")
    g.add_argument("--scheduler", metavar="ADDR",
                   help="run on an existing Dask cluster, e.g. tcp://HOST:8786 (default: $DASK_SCHEDULER_ADDRESS, "
                        "else an embedded local cluster)")
    g.add_argument("--workers", type=int, metavar="N",
                   help=f"worker processes of the embedded cluster (default: ${WORKERS_ENV}, else one per core; "
                        "0 = in this process)")
    g.add_argument("--dashboard", default="127.0.0.1:8787", metavar="ADDR",
                   help="dashboard address of the embedded cluster (default 127.0.0.1:8787; 'none' for none)")
    g.add_argument("--retries", type=int, default=2, metavar="N",
                   help="times a run is retried after its worker died (embedded cluster; default 2)")


def engine_options(args: argparse.Namespace) -> EngineOptions:
    """EngineOptions from parsed :func:`add_engine_arguments` options (and the environment)."""
    scheduler = args.scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    workers = args.workers
    if workers is None and os.environ.get(WORKERS_ENV):
        try:
            workers = int(os.environ[WORKERS_ENV])
        except ValueError:
            raise UsageError(f"{WORKERS_ENV} must be an integer, got {os.environ[WORKERS_ENV]!r}") from None
    if workers is not None and workers < 0:
        raise UsageError(f"--workers must be >= 0, got {workers}")
    if args.retries < 0:
        raise UsageError(f"--retries must be >= 0, got {args.retries}")
    dash = None if str(args.dashboard).lower() in ("none", "off", "") else args.dashboard
    return EngineOptions(scheduler, workers, dash, args.retries)


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Worker processes started inside inherit an ignored SIGINT: a Ctrl-C at the terminal
    (sent to the whole process group) stops the command, which stops its cluster."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


@contextmanager
def dask_client(opts: EngineOptions, log: Callable[[str], None] | None = None) -> Iterator[Any]:
    """A ``distributed.Client`` on the cluster ``opts`` names; an embedded cluster is closed
    on exit. ``log`` receives one line naming the cluster and its dashboard."""
    say = log or (lambda _msg: None)
    with _quiet_dask_logs(logging.WARNING if opts.scheduler else logging.ERROR):
        yield from _client(opts, say)


@contextmanager
def _quiet_dask_logs(level: int) -> Iterator[None]:
    """Dask's INFO notes (and, for the embedded cluster, its warnings about its own workers)
    stay out of the command's output; failed runs are reported in their rows."""
    import distributed  # noqa: F401 - its logging config first (it sets its loggers' levels)

    names = [n for n in list(logging.root.manager.loggerDict) if n.split(".")[0] in ("distributed", "bokeh", "tornado")]
    names += ["distributed", "bokeh", "tornado"]
    old = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(level)
    try:
        yield
    finally:
        for n, lv in old.items():
            logging.getLogger(n).setLevel(lv)


def _client(opts: EngineOptions, say: Callable[[str], None]) -> Iterator[Any]:
    import dask
    from distributed import Client, LocalCluster

    if opts.scheduler:
        try:
            client = Client(opts.scheduler, timeout="15s")
        except (OSError, TimeoutError) as err:
            raise AgisimError(f"cannot reach the Dask scheduler at {opts.scheduler}: {err}") from err
        try:
            _check_workers(client)
            n = len(client.scheduler_info(n_workers=-1).get("workers", {}))
            say(f"cluster {opts.scheduler}: {n} workers{_dashboard(client)}")
            yield client
        finally:
            client.close()
        return
    workers = default_workers() if opts.workers is None else opts.workers
    processes = workers > 0
    dashboard = opts.dashboard if opts.dashboard and processes and _has_bokeh() else None  # none in-process
    kw: dict[str, Any] = {"n_workers": max(workers, 1), "threads_per_worker": 1, "processes": processes,
                          "dashboard_address": dashboard, "silence_logs": logging.ERROR}
    if processes:
        kw.update(host="127.0.0.1", scheduler_port=0, worker_dashboard_address=None)
    if dashboard is None:  # the scheduler's HTTP server (health, metrics) runs anyway: not on 8787
        kw["scheduler_kwargs"] = {"dashboard_address": "127.0.0.1:0"}
    with dask.config.set({**WORKER_CONFIG, "distributed.scheduler.allowed-failures": opts.retries}):
        with _sigint_ignored():
            cluster = LocalCluster(**kw)
        try:
            client = Client(cluster)
        except BaseException:
            cluster.close()
            raise
    try:
        kind = f"{workers} worker process{'es' if workers != 1 else ''}" if processes else "a worker thread in this process"
        say(f"local cluster: {kind}{_dashboard(client)}")
        yield client
    finally:
        client.close()
        cluster.close(timeout=10)


def _has_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def _scheduler_has_dashboard() -> bool:
    """On the scheduler: whether it serves the bokeh dashboard (its HTTP server always runs)."""
    return "distributed.dashboard.scheduler" in sys.modules


def _dashboard(client: Any) -> str:
    """', dashboard http://…/status' when the scheduler runs one."""
    try:
        if client.run_on_scheduler(_scheduler_has_dashboard):
            return f", dashboard {client.dashboard_link}"
    except Exception:  # pragma: no cover - informative only
        pass
    return ""


def _worker_version() -> str:
    return __version__


def _check_workers(client: Any) -> None:
    """Every worker of an existing cluster must run this agisim-replay version (run keys and
    results depend on it)."""
    try:
        versions = client.run(_worker_version)
    except Exception as err:
        raise AgisimError(f"the cluster's workers cannot import agisim_replay ({type(err).__name__}: {err}); "
                          "install the same version on every worker") from err
    bad = {w: v for w, v in versions.items() if v != __version__}
    if bad:
        w, v = next(iter(bad.items()))
        raise AgisimError(f"worker {w} runs agisim-replay {v}, this is {__version__}: install the same version everywhere")


class CampaignProgress:
    """``runs done/failed/total, rate, ETA`` on one line: updated in place on a terminal,
    else a line every ``interval_s`` and at the end."""

    def __init__(self, total: int, already: int, stream: IO[str] | None, interval_s: float = 10.0) -> None:
        self.total = total
        self.done = already
        self.failed = 0
        self.new = 0
        self.stream = stream
        self.tty = bool(stream is not None and hasattr(stream, "isatty") and stream.isatty())
        self.interval_s = interval_s
        self.t0 = time.monotonic()
        self._last = -1e9

    def update(self, ok: bool) -> None:
        self.done += 1
        self.new += 1
        self.failed += 0 if ok else 1
        now = time.monotonic()
        if now - self._last >= (0.2 if self.tty else self.interval_s) or self.done == self.total:
            self._last = now
            self._show()

    def line(self) -> str:
        el = max(time.monotonic() - self.t0, 1e-9)
        rate = self.new / el
        left = self.total - self.done
        eta = f"ETA {_fmt_s(left / rate)}" if rate > 0 and left else ("done" if not left else "ETA ?")
        return (f"campaign: {self.done}/{self.total} runs done, {self.failed} failed, "
                f"{rate:.2f} runs/s, {eta}")

    def _show(self) -> None:
        if self.stream is None:
            return
        if self.tty:
            self.stream.write("\r" + self.line() + "  ")
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.stream is not None and self.tty and self.new:
            self.stream.write("\n")
            self.stream.flush()


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else (f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s")


def killed_row(err: BaseException, retries: int | None) -> dict[str, Any]:
    """The row of a run whose workers kept dying (or whose task could not run at all)."""
    if type(err).__name__ == "KilledWorker":
        times = "" if retries is None else f" {retries + 1} times"
        msg = f"the worker running this run died{times} (out of memory or killed); not retried further"
    else:
        msg = f"{type(err).__name__}: {' '.join(str(err).split())}"
    return {"status": "failed", "error": msg, "wall_s": None, "samples": 0, "worker": "", "warnings": ""}


def run_specs(client: Any, specs: list[RunSpec], *, out_dir: str | None,
              on_row: Callable[[RunSpec, dict[str, Any]], None],
              progress: CampaignProgress | None = None, return_chunk: Callable[[RunSpec], bool] | None = None,
              retries: int | None = None) -> bool:
    """Submit every run of ``specs`` and call ``on_row(spec, row)`` as each one finishes (in
    this thread, in finishing order). Returns True when all finished, False when interrupted
    by Ctrl-C (the runs still queued are cancelled; ``on_row`` was called for the finished
    ones)."""
    from distributed import as_completed

    from .task import execute

    session = uuid.uuid4().hex[:8]
    futures = {}
    for s in specs:
        fut = client.submit(execute, s, out_dir, bool(return_chunk and return_chunk(s)),
                            key=f"agisim-run-{s.key}-{session}", pure=False)
        futures[fut] = s
    pending = set(futures)
    try:
        for fut in as_completed(list(futures)):
            spec = futures[fut]
            pending.discard(fut)
            if fut.status == "finished":
                row = fut.result()
            else:
                row = killed_row(fut.exception(), retries)
            fut.release()
            on_row(spec, row)
            if progress is not None:
                progress.update(row.get("status") == "ok")
    except KeyboardInterrupt:
        client.cancel(list(pending), force=True)
        return False
    finally:
        if progress is not None:
            progress.finish()
    return True


def stderr_log(msg: str) -> None:
    """Engine notes to the user (stderr, the CLI's prefix)."""
    print(f"agisim-replay: {msg}", file=sys.stderr, flush=True)
