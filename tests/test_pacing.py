"""Real-time pacing: absolute deadlines from the stream clock, no drift, stats; tickers."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agisim_replay.errors import UsageError
from agisim_replay.pacing import Decimator, PacingStats, Ticker, check_speed, paced
from agisim_replay.records import ImuChunk, ImuSignals, PoseTruth, concat_chunks


def _pose(n: int) -> PoseTruth:
    z = np.zeros(n)
    return PoseTruth(z, z, z, np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((n, 3)))


def chunk_at(t: np.ndarray, dt: float, segment: int = 0) -> ImuChunk:
    n = t.shape[0]
    v = np.column_stack([t, -t, 2 * t])
    sig = ImuSignals(v, v, v * dt, v * dt)
    return ImuChunk(0, t, np.full(n, dt), sig, sig, _pose(n), _pose(n), np.zeros((n, 3)),
                    segment)


def stream(rate: float, n: int, chunk: int, t0: float = 0.0) -> list[ImuChunk]:
    t = t0 + (1 + np.arange(n)) / rate
    return [chunk_at(t[i:i + chunk], 1 / rate) for i in range(0, n, chunk)]


class FakeClock:
    """Simulated monotonic clock; sleep overshoots like a real OS (deterministic pseudo-random)."""

    def __init__(self, overshoot_s: float = 0.0, seed: int = 0) -> None:
        self.now = 1000.0
        self.overshoot = overshoot_s
        self.rng = np.random.default_rng(seed)
        self.sleeps = 0

    def clock(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        assert s >= 0
        self.sleeps += 1
        self.now += s + self.rng.uniform(0, self.overshoot)


def test_release_times_are_absolute_and_never_early() -> None:
    rate, n = 400.0, 4000
    fc = FakeClock(overshoot_s=0.002)
    rel = []
    for sub in paced(stream(rate, n, 400), 1.0, clock=fc.clock, sleep=fc.sleep):
        rel.append((float(sub.t_s[-1]), fc.now))
        fc.now += 50e-6  # the sink's write takes 50 µs
    t = np.array([r[0] for r in rel])
    w = np.array([r[1] for r in rel])
    assert len(rel) == n  # one sample per release by default
    # the schedule starts when the consumer is done with the first release (50 µs later)
    deadline = w[0] + 50e-6 + (t - t[0])
    late = (w - deadline)[1:]
    # never before its deadline, and late by at most one sleep overshoot plus the previous
    # write (the consumer's 50 µs can delay a release that was due immediately)
    assert late.min() >= -1e-12
    assert late.max() <= 0.002 + 50e-6 + 1e-9


def test_slow_first_write_does_not_cause_a_burst() -> None:
    # sinks open on the first chunk; a tcpin sink may wait seconds for its client
    fc = FakeClock()
    w = []
    for k, _ in enumerate(paced(stream(100.0, 50, 10), 1.0, clock=fc.clock, sleep=fc.sleep)):
        w.append(fc.now)
        if k == 0:
            fc.now += 5.0
    np.testing.assert_allclose(np.diff(w[1:]), 0.01, atol=1e-9)
    assert w[1] - w[0] == pytest.approx(5.01)


def test_no_drift_over_an_hour() -> None:
    # 1 h at 20 Hz with a sleep that always overshoots by up to 3 ms: relative sleeps would
    # drift by ~n * 1.5 ms = 108 s; absolute deadlines keep the last release within 3 ms
    rate, n = 20.0, 72_000
    fc = FakeClock(overshoot_s=0.003, seed=1)
    last = None
    first = None
    for sub in paced(stream(rate, n, 2000), 1.0, clock=fc.clock, sleep=fc.sleep):
        if first is None:
            first = (float(sub.t_s[0]), fc.now)
        last = (float(sub.t_s[-1]), fc.now)
    assert first is not None and last is not None
    expected = first[1] + (last[0] - first[0])
    assert 0 <= last[1] - expected <= 0.003
    assert last[0] - first[0] == pytest.approx(3600 - 1 / rate)


def test_speed_scales_deadlines() -> None:
    fc = FakeClock()
    out = [(float(s.t_s[0]), fc.now) for s in paced(stream(100, 300, 50), 4.0, clock=fc.clock,
                                                    sleep=fc.sleep)]
    t, w = np.array(out).T
    np.testing.assert_allclose(w - w[0], (t - t[0]) / 4.0, atol=1e-9)


def test_late_consumer_catches_up_without_shifting_schedule() -> None:
    rate = 100.0
    fc = FakeClock()
    out = []
    for k, s in enumerate(paced(stream(rate, 100, 100), 1.0, clock=fc.clock, sleep=fc.sleep)):
        out.append((float(s.t_s[0]), fc.now))
        if k == 10:
            fc.now += 0.055  # one write stalls for 5.5 periods
    t, w = np.array(out).T
    deadline = w[0] + (t - t[0])
    late = w - deadline
    assert late[11] == pytest.approx(0.055 - 0.01)  # released at once after the stall
    assert np.all(late[11:16] > 0) and late[15] > 0   # catching up...
    np.testing.assert_allclose(late[17:], 0.0, atol=1e-12)  # ...then back on the schedule


def test_batches_and_subchunks_reassemble() -> None:
    src = stream(400.0, 1000, 333)
    fc = FakeClock()
    subs = list(paced(src, 1.0, clock=fc.clock, sleep=fc.sleep, batch_s=0.01))
    # 10 ms batches at 400 Hz: 5 samples (deadlines within 10 ms of the first, inclusive)
    # apart from the remainders at chunk ends
    assert max(len(s) for s in subs) == 5
    whole, back = concat_chunks(src), concat_chunks(subs)
    np.testing.assert_array_equal(back.t_s, whole.t_s)
    np.testing.assert_array_equal(back.meas.dv_ibI_bI, whole.meas.dv_ibI_bI)


def test_gaps_waited_or_skipped_and_backward_jumps_reanchor() -> None:
    a = chunk_at(np.array([0.1, 0.2, 0.3]), 0.1)
    gap = chunk_at(np.array([10.0, 10.1]), 0.1, segment=1)  # 9.7 s gap
    back = chunk_at(np.array([0.5, 0.6]), 0.1, segment=2)   # clock restarts
    for max_gap, expect_gap in ((None, 9.7), (1.0, 0.1)):
        fc = FakeClock()
        w = [fc.now for _ in paced([a, gap, back], 1.0, clock=fc.clock, sleep=fc.sleep,
                                   max_gap_s=max_gap)]
        d = np.diff(w)
        np.testing.assert_allclose(d, [0.1, 0.1, expect_gap, 0.1, 0.1, 0.1], atol=1e-9)


def test_stats_and_real_clock() -> None:
    # real time: 0.25 s at 400 Hz; the machine is shared, so only loose bounds hold
    stats = PacingStats()
    t0 = time.monotonic()
    n = sum(len(s) for s in paced(stream(400.0, 100, 100), 1.0, stats=stats))
    elapsed = time.monotonic() - t0
    assert n == 100 and stats.releases == 100 and stats.samples == 100
    assert 99 / 400 - 1e-3 <= elapsed <= 99 / 400 + 0.2
    s = stats.summary()
    assert 0 <= s["p50_us"] <= s["p99_us"] <= s["max_us"]
    assert "p99" in stats.line()


@pytest.mark.parametrize("bad", [0, -1, float("nan"), float("inf"), "fast"])
def test_bad_speed(bad: object) -> None:
    with pytest.raises(UsageError, match="speed"):
        check_speed(bad)
    with pytest.raises(UsageError):
        list(paced(stream(10, 2, 2), bad))  # type: ignore[arg-type]


def test_speed_accepts_numbers() -> None:
    assert check_speed("2.5") == 2.5


# ---------------------------------------------------------------- tickers
def test_ticker_rate_and_segments() -> None:
    t = (1 + np.arange(1200)) / 400.0  # 3 s at 400 Hz
    tk = Ticker(1.0)
    idx = tk.due(t)
    # first sample, then the first sample at or after each whole second: t = 1, 2, 3 s
    np.testing.assert_allclose(t[idx], [0.0025, 1.0, 2.0, 3.0])
    assert tk.due(t[-1:] + 0.001).size == 0  # same second: not due again
    assert tk.due(t[-1:] + 0.001, segment=1).size == 1  # new segment: due at once


splits = st.lists(st.integers(1, 60), min_size=1, max_size=30)


@settings(max_examples=60, deadline=None)
@given(cuts=splits, rate=st.sampled_from([None, 1.0, 7.0, 100.0, 400.0]))
def test_decimator_chunked_equals_one_shot(cuts: list[int], rate: float | None) -> None:
    n = sum(cuts)
    t = (1 + np.arange(n)) / 400.0
    v = np.random.default_rng(n).normal(size=(n, 3))
    whole = Decimator(rate, 3)
    i1, s1 = whole.step(t, v)
    parts = Decimator(rate, 3)
    i2, s2, k = [], [], 0
    for c in cuts:
        i, s = parts.step(t[k:k + c], v[k:k + c])
        i2.append(i + k)
        s2.append(s)
        k += c
    np.testing.assert_array_equal(i1, np.concatenate(i2))
    np.testing.assert_allclose(s1, np.concatenate(s2), rtol=1e-12, atol=1e-12)
    # every sample up to the last due one is summed exactly once
    if i1.size:
        np.testing.assert_allclose(s1.sum(0), v[: i1[-1] + 1].sum(0), atol=1e-9)


# ---------------------------------------------------------------- prefetch thread
def test_prefetch_same_output_and_errors() -> None:
    src = stream(400.0, 900, 300)
    fc = FakeClock()
    a = [(float(s.t_s[0]), fc.now) for s in paced(src, 1.0, clock=fc.clock, sleep=fc.sleep)]
    fc = FakeClock()
    b = [(float(s.t_s[0]), fc.now) for s in paced(src, 1.0, clock=fc.clock, sleep=fc.sleep,
                                                   prefetch=2)]
    assert a == b

    def failing():
        yield src[0]
        raise ValueError("source broke")

    with pytest.raises(ValueError, match="source broke"):
        for _ in paced(failing(), 1000.0, prefetch=1):
            pass


def test_prefetch_close_stops_and_closes_source() -> None:
    import threading

    closed = threading.Event()

    def endless():
        try:
            k = 0
            while True:
                yield chunk_at(np.array([k + 1.0]) / 400, 1 / 400)
                k += 1
        finally:
            closed.set()

    fc = FakeClock()
    gen = paced(endless(), 1.0, clock=fc.clock, sleep=fc.sleep, prefetch=2)
    for _ in range(5):
        next(gen)
    gen.close()
    assert closed.is_set()  # the source generator was closed (in its own thread)
    assert not any(t.name == "agisim-prefetch" for t in threading.enumerate())


def test_a_lockstep_bridge_paced_at_real_time_for_60_s_keeps_within_5_ms() -> None:
    """The pacer a lockstep bridge calls before each sample (pipeline._SampleClock on a Schedule),
    on a simulated clock: 60 s at 400 Hz in chunks, the peer taking 0.1-1.5 ms a step and once
    stalling 0.3 s, the OS oversleeping up to 2 ms. Every sample leaves at or after its deadline,
    within 5 ms of it except while catching up the stall, and at the end on time as at the start."""
    from agisim_replay.pacing import Schedule
    from agisim_replay.pipeline import _SampleClock

    fc = FakeClock(overshoot_s=0.002, seed=3)
    sched = Schedule(1.0, clock=fc.clock, sleep=fc.sleep)
    pacer = _SampleClock(sched)
    rng = np.random.default_rng(9)
    rate, n = 400.0, 24000
    sent, due = [], []
    for group in stream(rate, n, 2000):
        pacer.group([group])
        for t in group.t_s:
            pacer(float(t))
            sent.append(fc.now)
            due.append(float(t))
            fc.now += rng.uniform(1e-4, 1.5e-3)  # the peer's step
            if len(sent) == 10000:
                fc.now += 0.3  # a stall
    sent, due = np.array(sent), np.array(due)
    lag = (sent - sent[0]) - (due - due[0])
    assert lag.min() >= -1e-12  # never early
    calm = np.r_[0:10000, 10400:n]  # 0.3 s at 400 Hz caught up within 120 samples (1.5 ms each)
    assert lag[calm].max() < 5e-3
    assert abs(np.median(lag[-4000:]) - np.median(lag[:4000])) < 2e-4  # no drift over 60 s
