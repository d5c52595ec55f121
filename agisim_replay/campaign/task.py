"""One campaign run on a worker: the single-run pipeline, its kept outputs, its metrics.

:func:`execute` is the task the engine submits. It builds the run's RunConfig, points its
outputs into ``DIR/runs/<key>.partial/`` (renamed to ``DIR/runs/<key>/`` when the run is
complete), and calls :func:`agisim_replay.pipeline.run` — the same function as
``agisim-replay SOURCE --out …`` — with one more sink that hands the chunks to the metrics.
It never raises: a run that fails returns a row with ``status = "failed"`` and the one-line
error, so one bad run does not stop the others.

A worker keeps the truth sources of its last runs (:class:`SourceCache`): a log is parsed
and fitted once per worker, and its next runs replay the same trajectory objects (a live
JSBSim flight is flown once). The replay yields exactly what the source yielded, so the run's
output is bitwise that of a fresh source; a replay asked for more than was recorded is an
error, never a short run.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import os
import shutil
import socket
import time
import urllib.request
from collections import OrderedDict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..errors import AgisimError, SourceError
from ..plugins import ImuSink, Segment, Trajectory, TruthSource
from ..records import ImuChunk, RunInfo, concat_chunks
from .plan import URL_SCHEMES, RunSpec

log = logging.getLogger("agisim_replay")

#: how many recorded sources a worker keeps (env AGISIM_REPLAY_SOURCE_CACHE; 0 = none)
DEFAULT_CACHE_ENTRIES = 2


class Collector(ImuSink):
    """Keeps the run's chunks for the metrics (in memory, as ``simulate`` does)."""

    def __init__(self, keep: bool) -> None:
        super().__init__("campaign-metrics:", {})
        self.keep = keep
        self.chunks: list[ImuChunk] = []
        self.info: RunInfo | None = None

    def open(self, info: RunInfo) -> None:
        self.info = info

    def write(self, chunk: ImuChunk) -> None:
        if self.keep:
            self.chunks.append(chunk)

    def close(self, status: str) -> str | None:
        return None


# ---------------------------------------------------------------- source cache
class _Recording:
    """What a source yielded to one run: segments (epoch, label, trajectories, complete?),
    whether the segment stream ended, its description after the run, and attributes the
    metrics read (recorded IMUs, navigation solution)."""

    def __init__(self) -> None:
        self.segments: list[tuple[int, str, list[Trajectory], list[bool]]] = []
        self.exhausted = False
        self.description: dict[str, Any] = {}
        self.attrs: dict[str, Any] = {}
        self.warnings: list[str] = []  # what the source said while it was made and read


class _RecordingSource(TruthSource):
    """Passes a fresh source through and records what it yields."""

    def __init__(self, inner: TruthSource, rec: _Recording, lines: list[str]) -> None:
        super().__init__(inner.spec, inner.options)
        self.inner = inner
        self.rec = rec
        self.lines = lines  # the run's warnings so far (the source's are kept for its replays)

    def _next(self, it: Iterator[Any]) -> Any:
        n = len(self.lines)
        try:
            return next(it)
        finally:
            self.rec.warnings.extend(self.lines[n:])

    def segments(self) -> Iterator[Segment]:
        segs = iter(self.inner.segments())
        while True:
            try:
                seg = self._next(segs)
            except StopIteration:
                break
            pieces: list[Trajectory] = []
            done = [False]
            self.rec.segments.append((seg.t0_ns, seg.label, pieces, done))
            yield Segment(t0_ns=seg.t0_ns, pieces=self._record(iter(seg.pieces), pieces, done), label=seg.label)
        self.rec.exhausted = True

    def _record(self, it: Iterator[Trajectory], store: list[Trajectory], done: list[bool]) -> Iterator[Trajectory]:
        while True:
            try:
                p = self._next(it)
            except StopIteration:
                break
            store.append(p)
            yield p
        done[0] = True

    def describe(self) -> dict[str, Any]:
        return self.inner.describe()

    def close(self) -> None:
        self.inner.close()

    def __getattr__(self, name: str) -> Any:  # recorded_imus, nav (read before the run), ...
        rec = self.__dict__["rec"]
        return rec.attrs[name] if name in rec.attrs else getattr(self.__dict__["inner"], name)


class _ReplaySource(TruthSource):
    """Yields a recording again; asking past its end is an error (never a short run)."""

    def __init__(self, spec: str, options: dict[str, Any], rec: _Recording) -> None:
        super().__init__(spec, options)
        self.rec = rec

    def segments(self) -> Iterator[Segment]:
        for t0_ns, label, pieces, done in self.rec.segments:
            yield Segment(t0_ns=t0_ns, pieces=self._replay(pieces, done[0]), label=label)
        if not self.rec.exhausted:
            raise SourceError(f"internal: the replay of {self.spec} was asked for more than its first run read")

    def _replay(self, pieces: list[Trajectory], complete: bool) -> Iterator[Trajectory]:
        yield from pieces
        if not complete:
            raise SourceError(f"internal: the replay of {self.spec} was asked for more than its first run read")

    def describe(self) -> dict[str, Any]:
        return copy.deepcopy(self.rec.description)

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["rec"].attrs[name]
        except KeyError:
            raise AttributeError(name) from None


class SourceCache:
    """The truth sources of a worker's last runs, keyed by everything that decides what the
    pipeline reads from them: spec, the options the source gets (IMU rate and accelerometer
    range included) and the --start/--duration window."""

    def __init__(self, entries: int) -> None:
        self.entries = entries
        self._store: OrderedDict[str, _Recording] = OrderedDict()

    @staticmethod
    def key(cfg: Any) -> str:
        """Also the file's identity (size, mtime, inode): a log rewritten in place is read again."""
        try:
            st = os.stat(cfg.source.split("?", 1)[0])
            ident: list[int] = [st.st_size, st.st_mtime_ns, st.st_ino]
        except (OSError, ValueError):
            ident = []
        from ..pipeline import run_source_options

        return json.dumps([cfg.source, ident, run_source_options(cfg), cfg.start_s, cfg.duration_s],
                          sort_keys=True, default=str)

    def source_for(self, cfg: Any, attrs: tuple[str, ...], lines: list[str]) -> tuple[TruthSource, _Recording | None]:
        """(source to run, recording to store with :meth:`keep` when the run succeeds). ``lines``:
        the run's warnings; a replay adds those its source gave when it was first read."""
        from ..pipeline import make_run_source

        k = self.key(cfg)
        rec = self._store.get(k)
        if rec is not None and all(a in rec.attrs for a in attrs):
            self._store.move_to_end(k)
            lines.extend(rec.warnings)
            return _ReplaySource(cfg.source, cfg.source_options, rec), None
        n = len(lines)
        inner = make_run_source(cfg)
        rec = _Recording()
        rec.warnings.extend(lines[n:])
        for a in attrs:  # read before the run: a source may drop its parsed data on close
            got = getattr(inner, a, None)
            rec.attrs[a] = _constant(got()) if callable(got) else got
        return _RecordingSource(inner, rec, lines), rec

    def keep(self, cfg: Any, rec: _Recording, description: dict[str, Any]) -> None:
        if self.entries <= 0:
            return
        rec.description = description
        k = self.key(cfg)
        self._store[k] = rec
        self._store.move_to_end(k)
        while len(self._store) > self.entries:
            self._store.popitem(last=False)


def _constant(value: Any) -> Any:
    """A method's result kept as a method (``source.recorded_imus()`` on a replay)."""
    return lambda: value


_CACHE: SourceCache | None = None


def source_cache() -> SourceCache:
    """This process's cache (size from AGISIM_REPLAY_SOURCE_CACHE, default 2 sources)."""
    global _CACHE
    if _CACHE is None:
        _CACHE = SourceCache(int(os.environ.get("AGISIM_REPLAY_SOURCE_CACHE", DEFAULT_CACHE_ENTRIES)))
    return _CACHE


# ---------------------------------------------------------------- URL sources
def local_copy(url: str) -> str:
    """Download ``url`` once per machine into the cache folder (AGISIM_REPLAY_CACHE, default
    ~/.cache/agisim-replay/sources) and return the local path (the file name keeps the
    URL's suffix, which picks the source type)."""
    root = Path(os.environ.get("AGISIM_REPLAY_CACHE") or Path.home() / ".cache" / "agisim-replay" / "sources")
    name = os.path.basename(url.split("?", 1)[0].split("#", 1)[0]) or "source"
    path = root / f"{hashlib.sha256(url.encode()).hexdigest()[:16]}-{name}"
    if path.exists():
        return str(path)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.partial")
    try:
        root.mkdir(parents=True, exist_ok=True)
        with urllib.request.urlopen(url, timeout=60) as resp, open(tmp, "wb") as fh:  # noqa: S310 - the plan's URL
            shutil.copyfileobj(resp, fh, 1 << 20)
        os.replace(tmp, path)
    except (OSError, ValueError) as err:
        tmp.unlink(missing_ok=True)
        raise SourceError(f"cannot download {url}: {getattr(err, 'reason', None) or err}") from err
    return str(path)


# ---------------------------------------------------------------- the task
class _Warnings(logging.Handler):
    """The run's warnings, for the row (a worker prints nothing per run)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(" ".join(record.getMessage().split()))


def execute(spec: RunSpec, out_dir: str | None, return_chunk: bool = False) -> dict[str, Any]:
    """Run ``spec``; returns its row (see docs/campaigns.md, results schema). With
    ``return_chunk`` the row also carries ``"_chunk"`` (the run's ImuChunk) and, with the
    validate metric, ``"_validation"`` (the ValidationRun) — not kept in the tables."""
    from ..cli import run_config
    from ..pipeline import make_sinks, run
    from .metrics import compute_metrics, needs_chunk, source_attrs

    t0 = time.perf_counter()
    row: dict[str, Any] = {"status": "failed", "error": "", "wall_s": None, "samples": 0,
                           "worker": f"{socket.gethostname()}:{os.getpid()}", "warnings": ""}
    pkg_log = logging.getLogger("agisim_replay")
    handler = _Warnings()
    pkg_log.addHandler(handler)
    propagate, pkg_log.propagate = pkg_log.propagate, False
    final: Path | None = None
    partial: Path | None = None
    try:
        cfg = run_config(dict(spec.config))
        cfg.quiet, cfg.overwrite = True, True
        if spec.outputs:
            if out_dir is None:
                raise AgisimError("internal: outputs asked for without a campaign folder")
            final = Path(out_dir) / "runs" / spec.key
            partial = final.with_name(spec.key + ".partial")
            shutil.rmtree(partial, ignore_errors=True)
            partial.mkdir(parents=True)
            cfg.outputs = [str(partial / f"imu{suffix}") for suffix in spec.outputs]
        if cfg.source.startswith(URL_SCHEMES):
            cfg.source = local_copy(cfg.source)
        cache = source_cache()
        source, rec = cache.source_for(cfg, source_attrs(spec.metrics), handler.lines)
        collector = Collector(keep=needs_chunk(spec.metrics) or return_chunk)
        summary = run(cfg, sinks=[*make_sinks(cfg), collector], source=source)
        chunk = concat_chunks(collector.chunks) if collector.chunks else None
        metrics, extra = compute_metrics(spec.metrics, chunk, cfg, source, summary["source"])
        if rec is not None:
            cache.keep(cfg, rec, summary["source"])
        if final is not None and partial is not None:
            shutil.rmtree(final, ignore_errors=True)
            os.replace(partial, final)
            for suffix in spec.outputs:
                row[f"output_{suffix.lstrip('.')}"] = os.path.join("runs", spec.key, f"imu{suffix}")
        row.update(metrics)
        row.update(status="ok", samples=int(summary["samples"]),
                   source_sha256=summary["source"].get("sha256"))
        if return_chunk:
            row["_chunk"] = chunk
            row.update(extra)
    except AgisimError as err:
        row["error"] = str(err)
    except Exception as err:  # a bug or a library's error: still one line in the row, the run fails alone
        from ..adapters.sources._logcommon import one_line

        row["error"] = f"{type(err).__name__}: {one_line(err)}"
    finally:
        pkg_log.removeHandler(handler)
        pkg_log.propagate = propagate
        if partial is not None and partial.exists():
            shutil.rmtree(partial, ignore_errors=True)
        row["warnings"] = "; ".join(handler.lines)
        row["wall_s"] = time.perf_counter() - t0
    return row
