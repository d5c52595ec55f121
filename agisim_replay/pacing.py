"""Real-time pacing of the sample stream, and stream-clock scheduling helpers for sinks.

Pacing is a wrapper around the stream of :class:`~agisim_replay.records.ImuChunk` (DESIGN
§1), never a feature of a sink: :func:`paced` releases small sub-chunks when the wall clock
reaches each sample's deadline. Deadlines are *absolute*: sample k of a run is due at
``wall0 + (t_k - t_first) / speed``, computed from the stream clock ``t_s`` (interval end
times), never by accumulating sleeps, so a late wake-up or a slow sink never shifts later
deadlines and there is no drift over an hour.

:class:`Ticker` and :class:`Decimator` decide, on the *stream* clock, which samples carry a
periodic output (HEARTBEAT at 1 Hz, RAW_IMU at 100 Hz from a 400 Hz IMU, ...) and
integrate the signals over each output interval.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable, Generator, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from .errors import UsageError
from .records import ImuChunk

Array = np.ndarray

# A tick boundary t*rate that lands within this fraction of a period below an integer is
# counted as on it: t_k = k/rate_imu carries ~1e-16 relative rounding, far below this.
_TICK_EPS = 1e-6


def check_speed(speed: Any) -> float:
    """Validate a ``--speed`` factor (1 = real time, 2 = twice as fast); returns it as float."""
    try:
        s = float(speed)
    except (TypeError, ValueError) as err:
        raise UsageError(f"speed must be a number, got {speed!r}") from err
    if not math.isfinite(s) or s <= 0.0:
        raise UsageError(f"speed must be a positive finite factor, got {speed!r}")
    return s


@dataclass
class PacingStats:
    """Lateness of each release against its absolute deadline (s; >= 0 when on time or late).

    ``record`` is called by :func:`paced` at every release; ``summary`` gives p50/p99/max in
    microseconds. Lateness is wall time of release minus deadline: the send-time jitter a
    peer sees, up to the (small, constant) cost of the sink's write.
    """

    lateness_s: list[float] = field(default_factory=list)
    releases: int = 0
    samples: int = 0
    max_keep: int = 2_000_000

    def record(self, lateness_s: float, n_samples: int) -> None:
        self.releases += 1
        self.samples += n_samples
        if len(self.lateness_s) < self.max_keep:
            self.lateness_s.append(lateness_s)

    def summary(self) -> dict[str, float]:
        """``{"releases", "samples", "p50_us", "p99_us", "max_us", "mean_us"}``."""
        if not self.lateness_s:
            return {"releases": 0, "samples": 0, "p50_us": math.nan, "p99_us": math.nan,
                    "max_us": math.nan, "mean_us": math.nan}
        a = np.asarray(self.lateness_s) * 1e6
        return {
            "releases": self.releases,
            "samples": self.samples,
            "p50_us": float(np.percentile(a, 50)),
            "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max()),
            "mean_us": float(a.mean()),
        }

    def line(self) -> str:
        """One line for the user: ``pacing: 1200 releases, lateness p50 80 us, p99 310 us``."""
        s = self.summary()
        return (f"pacing: {s['releases']} releases, lateness p50 {s['p50_us']:.0f} us, "
                f"p99 {s['p99_us']:.0f} us, max {s['max_us']:.0f} us")


def paced(
    chunks: Iterable[ImuChunk],
    speed: float = 1.0,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    batch_s: float = 0.0,
    spin_s: float = 0.0,
    max_gap_s: float | None = None,
    stats: PacingStats | None = None,
    prefetch: int = 0,
) -> Iterator[ImuChunk]:
    """Yield the samples of ``chunks`` as sub-chunks (``ImuChunk.take``) at wall-clock deadlines.

    Sample k is released when ``clock() >= wall0 + (t_k - t_first) / speed`` (s), where wall0
    is the clock when the consumer has finished with the first release (its sinks are open)
    and t_first the first sample's stream time: absolute
    deadlines from the stream clock, so no drift accumulates. A sample is never released
    before its deadline (a real sensor cannot send a measurement before it is taken); a late
    consumer makes later releases catch up immediately instead of shifting the schedule.

    batch_s: a sub-chunk gathers the consecutive samples due within ``batch_s`` of its first
      sample (0: one sample per release; larger values trade latency for less overhead).
      It is released at its *last* sample's deadline.
    spin_s: sleep until ``spin_s`` before the deadline and busy-wait the rest (lower jitter,
      costs CPU); 0 sleeps all the way.
    max_gap_s: forward jumps of the stream clock longer than this (gaps between segments)
      are skipped instead of waited through (None: wait the gap, as the log did).
      A backward jump (a new segment restarting the clock) always re-anchors the schedule.
    stats: a :class:`PacingStats` that receives the lateness of every release.
    prefetch: compute up to this many chunks ahead in a background thread (0: no thread).
      Without it the next chunk is computed after the previous chunk's last release, which
      delays the first samples of each chunk by the compute time (~7 ms per 1 s chunk at
      400 Hz). With it, close the returned generator (``.close()``) before releasing what
      the chunk source uses: closing stops and joins the thread.
    """
    speed = check_speed(speed)
    if batch_s < 0 or spin_s < 0:
        raise UsageError("batch_s and spin_s must be >= 0")
    if prefetch:
        ahead = prefetched(chunks, prefetch)
        try:
            yield from _paced(ahead, speed, clock, sleep, batch_s, spin_s, max_gap_s, stats)
        finally:
            ahead.close()  # stops and joins the producer thread
        return
    yield from _paced(chunks, speed, clock, sleep, batch_s, spin_s, max_gap_s, stats)


class Schedule:
    """Absolute wall-clock deadlines for stream times (the clock behind :func:`paced`).

    A sample at stream time t is due at ``anchor_wall + (t - anchor_t) / speed + offset``: the
    anchor is the clock at the first call of :meth:`deadlines`; ``offset`` moves the schedule to
    the first :meth:`wait` (whatever came between is set-up) and adds the time the consumer spent
    on the first release (its sinks open then, a peer may be awaited), so that set-up never turns
    into a burst of late samples. A backward jump of the stream clock (a new segment)
    or a forward one longer than ``max_gap_s`` re-anchors the schedule one nominal period after
    the previous sample. Deadlines never accumulate sleeps, so nothing drifts.
    """

    def __init__(self, speed: float = 1.0, *, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, spin_s: float = 0.0,
                 max_gap_s: float | None = None, stats: PacingStats | None = None) -> None:
        self.speed = check_speed(speed)
        if spin_s < 0:
            raise UsageError("spin_s must be >= 0")
        self.clock, self.sleep, self.spin_s, self.max_gap_s, self.stats = clock, sleep, spin_s, max_gap_s, stats
        self.anchor_wall: float | None = None
        self.anchor_t = 0.0
        self.last_t: float | None = None
        self.offset = 0.0
        self._first = True
        self._started = False
        self._released_at = 0.0

    def deadlines(self, t_s: Array, step_s: float) -> Array:
        """Deadlines (s of ``clock``, before the first-release offset) of the sample times
        ``t_s`` (N,), consecutive with the previous call; ``step_s`` is the nominal period."""
        t = np.asarray(t_s, dtype=float)
        speed = self.speed
        if self.anchor_wall is None:
            self.anchor_wall, self.anchor_t = self.clock(), float(t[0])
        else:
            assert self.last_t is not None
            jump = float(t[0]) - self.last_t
            if jump < 0 or (self.max_gap_s is not None and jump > self.max_gap_s):
                # re-anchor: the first sample of the new stretch is due one nominal period
                # after the previous release would have been
                self.anchor_wall = self.anchor_wall + (self.last_t - self.anchor_t) / speed + max(step_s, 0.0) / speed
                self.anchor_t = float(t[0])
        self.last_t = float(t[-1])
        # within-chunk backward jumps are not expected (a segment's clock is monotonic);
        # np.maximum.accumulate keeps the schedule monotonic if one ever appears
        return self.anchor_wall + (np.maximum.accumulate(t) - self.anchor_t) / speed

    def wait(self, due_s: float, n_samples: int) -> float:
        """Sleep until deadline ``due_s`` (as :meth:`deadlines` gave it), never returning before
        it; records the lateness of a release of ``n_samples``; returns the clock."""
        if not self._started:  # the schedule starts with the first release (set-up before it is not lag)
            self._started = True
            self.offset = max(self.offset, self.clock() - due_s)
        due = due_s + self.offset
        now = self.clock()
        wait = due - now
        if wait > self.spin_s:
            self.sleep(wait - self.spin_s)
            now = self.clock()
        while now < due:
            now = self.clock()
        if self.stats is not None:
            self.stats.record(now - due, n_samples)
        self._released_at = now
        return now

    def consumed(self) -> None:
        """The consumer is done with the release just made (the first one sets the offset)."""
        if self._first:
            self._first = False
            self.offset += self.clock() - self._released_at


def _paced(chunks: Iterable[ImuChunk], speed: float, clock: Callable[[], float],
           sleep: Callable[[float], None], batch_s: float, spin_s: float,
           max_gap_s: float | None, stats: PacingStats | None) -> Iterator[ImuChunk]:
    sched = Schedule(speed, clock=clock, sleep=sleep, spin_s=spin_s, max_gap_s=max_gap_s, stats=stats)
    for chunk in chunks:
        n = len(chunk)
        if n == 0:
            continue
        deadlines = sched.deadlines(chunk.t_s, float(chunk.dt_s[0]) if len(chunk.dt_s) else 0.0)
        i = 0
        while i < n:
            if batch_s > 0.0:
                j = int(np.searchsorted(deadlines, deadlines[i] + batch_s, side="right"))
            else:
                j = i + 1
            sched.wait(float(deadlines[j - 1]), j - i)
            yield chunk if (i == 0 and j == n) else chunk.take(slice(i, j))
            sched.consumed()
            i = j


class _Failure:
    def __init__(self, exc: BaseException) -> None:
        self.exc = exc


_DONE = object()


_T = TypeVar("_T")


def prefetched(chunks: Iterable[_T], depth: int = 1) -> Generator[_T, None, None]:
    """Iterate ``chunks`` in a background thread, up to ``depth`` items ahead.

    Exceptions of the producer are re-raised in the consumer. Closing the returned generator
    (or an exception in the consumer) stops the producer, closes the source iterator in the
    producer thread, and joins it before returning.
    """
    if depth < 1:
        raise UsageError("prefetch depth must be >= 1")
    q: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        it = iter(chunks)
        try:
            for c in it:
                if not put(c):
                    return
            put(_DONE)
        except BaseException as err:  # noqa: BLE001 - handed to the consumer
            put(_Failure(err))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    th = threading.Thread(target=produce, name="agisim-prefetch", daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if item is _DONE:
                return
            if isinstance(item, _Failure):
                raise item.exc
            yield item
    finally:
        stop.set()
        th.join()


class Ticker:
    """Selects the samples at which a periodic output of ``rate_hz`` falls due (stream clock).

    A sample at time t falls due when ``floor(t * rate_hz)`` differs from that of the last
    sample seen, i.e. once per period, on the first sample at or after each multiple of
    1/rate_hz (s, relative to the stream epoch). The first sample of every segment falls
    due. ``rate_hz=None`` selects every sample.
    """

    def __init__(self, rate_hz: float | None) -> None:
        if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
            raise UsageError(f"rate must be a positive number of Hz, got {rate_hz!r}")
        self.rate_hz = rate_hz
        self._last: float | None = None
        self._segment: int | None = None

    def due(self, t_s: Array, segment: int = 0) -> Array:
        """Indices (int, sorted) of the samples of ``t_s`` (N,) s at which the output is due."""
        n = t_s.shape[0]
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        if segment != self._segment:
            self._segment, self._last = segment, None
        if self.rate_hz is None:
            self._last = 0.0
            return np.arange(n, dtype=np.int64)
        b = np.floor(t_s * self.rate_hz + _TICK_EPS)
        prev = np.empty_like(b)
        prev[0] = np.nan if self._last is None else self._last
        prev[1:] = b[:-1]
        self._last = float(b[-1])
        return np.flatnonzero(b != prev)


class Decimator:
    """A :class:`Ticker` that also sums per-sample values over each output interval.

    ``step(t_s, values, segment)`` returns ``(idx, sums)``: the due sample indices and, for
    each, the sum of ``values`` (N, k) over the samples since the previous due sample
    (exclusive) up to this one (inclusive), carried across chunks. Summing increments
    (dv, dtheta) and interval lengths dt gives the interval-average rate and specific force of
    the longer output interval, which is what a real IMU with a lower output rate reports.
    A new segment drops any partial sum (no averaging across a gap).
    """

    def __init__(self, rate_hz: float | None, width: int) -> None:
        self.ticker = Ticker(rate_hz)
        self._carry = np.zeros(width)
        self._segment: int | None = None

    def step(self, t_s: Array, values: Array, segment: int = 0) -> tuple[Array, Array]:
        if segment != self._segment:
            self._segment = segment
            self._carry = np.zeros_like(self._carry)
        idx = self.ticker.due(t_s, segment)
        if idx.size == 0:
            self._carry = self._carry + values.sum(axis=0)
            return idx, np.zeros((0, values.shape[1]))
        last = int(idx[-1])
        starts = np.concatenate(([0], idx[:-1] + 1))
        sums = np.add.reduceat(values[: last + 1], starts, axis=0)
        sums[0] += self._carry
        self._carry = values[last + 1:].sum(axis=0)
        return idx, sums
