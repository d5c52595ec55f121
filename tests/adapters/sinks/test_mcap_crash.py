"""Crash-safe MCAP: a run killed with SIGKILL leaves a ``.partial`` whose complete chunks
``agisim-replay recover`` turns into a valid indexed file; SIGTERM finalises like Ctrl-C.

What is checked with readers nobody here wrote: @mcap/core's McapStreamReader counts the
messages of the complete chunks of the killed file (no index needed), @mcap/core's indexed
reader opens the recovered file and finds exactly those messages, and every recovered message
is byte-identical to the same message of an uninterrupted run (same input, config and seed).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

mcap_reader = pytest.importorskip("mcap.reader")

from agisim_replay.cli import main  # noqa: E402
from agisim_replay.pipeline import RunConfig, run  # noqa: E402

from helpers.mcap_readers import js_digest, node_unavailable  # noqa: E402

RATE = 200.0
SOURCE = "synthetic:turn?duration=600"


def _start(out: Path, *extra: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "agisim_replay", SOURCE, "--out", str(out), "--imu-rate", str(RATE), "--seed", "4",
         "--gnss", "-q", *extra],
        cwd=out.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _wait_for_partial(proc: subprocess.Popen[bytes], partial: Path) -> float:
    """Wall time at which the sinks opened (the partial file appeared, holding its header)."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if partial.exists() and partial.stat().st_size > 0:
            return time.monotonic()
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    raise AssertionError("the run did not open its output in 120 s")


def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    with open(path, "rb") as fh:
        out: dict[str, list[tuple[int, bytes]]] = {}
        for _s, ch, m in mcap_reader.make_reader(fh).iter_messages(log_time_order=False):
            out.setdefault(ch.topic, []).append((m.log_time, bytes(m.data)))
    return {k: sorted(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[tuple[int, bytes]]]:
    """An uninterrupted 40 s run of the same input and seed (long enough for every kill below)."""
    path = tmp_path_factory.mktemp("ref") / "ref.mcap"
    run(RunConfig(source=SOURCE, outputs=[str(path)], imu_rate_hz=RATE, seed=4, duration_s=40.0,
                  gnss={"enabled": True}, quiet=True))
    return _messages(path)


def _chunk_spans(partial: Path) -> list[tuple[int, int]]:
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    spans = []
    with open(partial, "rb") as fh:
        try:
            for rec in StreamReader(fh, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    spans.append((rec.message_start_time, rec.message_end_time))
        except Exception:  # noqa: BLE001 - the torn end
            pass
    return spans


def _wait_for_size(proc: subprocess.Popen[bytes], partial: Path, size: int) -> None:
    deadline = time.monotonic() + 120
    while partial.stat().st_size < size:
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before the kill"
        time.sleep(0.002)


# Kill instants: a paced (--realtime) run 0.5 s and 2.6 s after it opened its output (wall
# time), and an unpaced run as soon as its file passed 100 kB and 3 MB (its speed depends on
# the machine's load, so its instants are set by progress, not by the clock).
@pytest.mark.parametrize(("realtime", "after_s", "after_bytes"), [
    (True, 0.5, 0), (True, 2.6, 0), (False, 0.0, 100_000), (False, 0.0, 3_000_000)])
def test_sigkill_then_recover_keeps_every_complete_chunk(tmp_path, reference, realtime, after_s, after_bytes):
    reason = node_unavailable()
    if reason is not None and os.environ.get("CI") != "true":
        pytest.skip(reason)
    out = tmp_path / "run.mcap"
    partial = Path(str(out) + ".partial")
    proc = _start(out, *(["--realtime"] if realtime else []))
    try:
        opened = _wait_for_partial(proc, partial)
        time.sleep(max(0.0, opened + after_s - time.monotonic()))
        _wait_for_size(proc, partial, after_bytes)
        proc.kill()  # SIGKILL: no handler runs, nothing is finalised
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL and partial.exists() and not out.exists()
    # an indexed reader cannot open what the kill left (no summary, no footer)
    with pytest.raises(Exception):  # noqa: B017 - any of mcap's errors
        with open(partial, "rb") as fh:
            mcap_reader.make_reader(fh).get_summary()
    spans = _chunk_spans(partial)
    if realtime:
        # paced: each chunk holds < 1 s of log time and is on disk once its second has passed
        assert all(t1 // 10**9 == t0 // 10**9 for t0, t1 in spans)
        # the chunk of second k is written when second k + 1 starts: by 2.6 s of wall time the
        # first two seconds (less the scheduling slack of a loaded machine: at least the first)
        assert len(spans) >= (1 if after_s > 2 else 0)
    streamed = js_digest([partial], stream=True)[str(partial)]
    assert streamed["error"] is None and not streamed["done"]

    assert main(["recover", str(partial), "-q"]) == 0
    assert out.exists()
    js = js_digest([out])[str(out)]
    assert "open_error" not in js, js
    kept = {t: v["count"] for t, v in js["topics"].items()}
    assert kept == streamed["topics"] and js["message_count"] == streamed["messages"]
    assert all(v["errors"] == 0 for v in js["topics"].values())
    got = _messages(out)
    for topic, msgs in got.items():
        n = min(len(msgs), len(reference[topic]))  # the reference is 40 s long
        assert msgs[:n] == reference[topic][:n], topic  # a prefix of the uninterrupted run
    with open(out, "rb") as fh:
        meta = {m.name: m.metadata for m in mcap_reader.make_reader(fh).iter_metadata()}
    assert meta["agisim-replay.recover"]["messages"] == str(streamed["messages"])
    assert meta["agisim-replay.recover"]["input_complete"] == "false"
    assert "agisim-replay" in meta and meta["agisim-replay"]["tool"] == "agisim-replay"
    if realtime and after_s < 1.0:
        assert streamed["messages"] == 0  # no second of the stream has ended: no chunk yet
    else:
        imu = kept["/imu/data"]
        assert imu >= RATE * 0.5 and len(got["/robot_description"]) == 1


@pytest.mark.parametrize(("sig", "code", "word"), [(signal.SIGINT, 130, b"interrupted"),
                                                   (signal.SIGTERM, 143, b"terminated")])
def test_ctrl_c_and_sigterm_finish_the_file(tmp_path, sig, code, word):
    """Ctrl-C (SIGINT) and SIGTERM (kill, a service stop) both finalise the outputs: a finished,
    indexed file of what was written, renamed from its .partial."""
    out = tmp_path / "stop.mcap"
    partial = Path(str(out) + ".partial")
    proc = _start(out, "--realtime")
    try:
        opened = _wait_for_partial(proc, partial)
        time.sleep(max(0.0, opened + 1.5 - time.monotonic()))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err.decode()
    assert word + b"; outputs were finalised" in err
    assert out.exists() and not partial.exists()
    with open(out, "rb") as fh:
        reader = mcap_reader.make_reader(fh)
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        n_read = sum(1 for _ in reader.iter_messages(topics=["/imu/data"]))
    assert summary is not None and meta["agisim-replay.run"]["status"] == "interrupted"
    n = int(meta["agisim-replay.run"]["imu_samples"])
    # ~1.5 s of a paced 200 Hz stream (fewer on a loaded machine: pacing never runs ahead)
    assert 1 <= n <= RATE * 4.0 and summary.statistics.channel_message_counts[1] == n == n_read


def test_recover_errors_and_a_complete_input(tmp_path, capsys):
    missing = tmp_path / "none.mcap.partial"
    assert main(["recover", str(missing)]) == 1
    empty = tmp_path / "empty.mcap.partial"
    empty.write_bytes(b"")
    assert main(["recover", str(empty)]) == 1
    junk = tmp_path / "junk.mcap.partial"
    junk.write_bytes(b"not an mcap file at all")
    assert main(["recover", str(junk)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert [e.split(": error: ")[1] for e in err] == [
        f"cannot read {missing}: no such file",
        f"{empty} is shorter than the MCAP magic (0 bytes): nothing to recover",
        f"{junk} is not an MCAP file (bad magic)",
    ]
    assert not any(p.name.endswith((".recovering", ".mcap")) for p in tmp_path.iterdir())
    done = tmp_path / "done.mcap"
    run(RunConfig(source="synthetic:turn?duration=3", outputs=[str(done)], imu_rate_hz=100.0, quiet=True))
    assert main(["recover", str(done)]) == 0
    assert "the input was complete" in capsys.readouterr().out
    again = tmp_path / "done.recovered.mcap"
    assert _messages(again) == _messages(done)
    assert main(["recover", str(done)]) == 1  # the output exists now
    assert "already exists" in capsys.readouterr().err
