"""Progress (tqdm on stderr): %, elapsed and ETA where the length is known, a final 100 %,
the line closed before anything else is printed (a Ctrl-C message gets a line of its own)."""

from __future__ import annotations

import io
import re

from agisim_replay.pipeline import RunConfig, run
from agisim_replay.progress import Progress


def test_known_length_ends_at_100_percent() -> None:
    buf = io.StringIO()
    p = Progress(buf)
    try:
        run(RunConfig(source="synthetic:turn?duration=7", outputs=["null:"], chunk_s=1.0, quiet=True), progress=p)
    finally:
        p.finish()
    text = buf.getvalue()
    assert p.total_s == 7.0
    last = text.replace("\r", "\n").strip().splitlines()[-1]
    assert re.search(r"100%\|.*\| 7\.0/7\.0 s \[\d\d:\d\d<00:00, 1,400 samples\]", last), last
    assert text.endswith("\n")  # closed: the next message starts on its own line


def test_duration_sets_the_length_and_unknown_length_counts_seconds(tmp_path) -> None:
    buf = io.StringIO()
    p = Progress(buf)
    run(RunConfig(source="synthetic:turn?duration=100", outputs=["null:"], duration_s=3.0, quiet=True), progress=p)
    p.finish()
    assert p.total_s == 3.0 and "3.0/3.0 s" in buf.getvalue()
    csv = tmp_path / "t.csv"
    t = "\n".join(f"{k * 0.1:.1f},0.5,0.9,100,0,0,0,0,0,0" for k in range(31))
    csv.write_text("t_s,lat_rad,lon_rad,h_m,vn_mps,ve_mps,vd_mps,roll_rad,pitch_rad,yaw_rad\n" + t + "\n")
    buf = io.StringIO()
    p = Progress(buf)
    run(RunConfig(source=str(csv), outputs=["null:"], quiet=True), progress=p)
    p.finish()
    assert p.total_s is None and "%" not in buf.getvalue() and "3.0 s" in buf.getvalue()


def test_interrupted_run_closes_the_line_before_the_message(monkeypatch) -> None:
    """Ctrl-C in the middle of a run: the CLI closes the bar (finally) and then prints its message,
    which therefore starts a line of its own on the same stream."""
    from agisim_replay.adapters.sinks.null import NullSink

    import agisim_replay.cli as cli

    buf = io.StringIO()
    writes = {"n": 0}

    def write(self, chunk):  # the user presses Ctrl-C during the third chunk
        writes["n"] += 1
        if writes["n"] == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(NullSink, "write", write)
    monkeypatch.setattr(cli.Progress if hasattr(cli, "Progress") else Progress, "for_terminal",
                        classmethod(lambda cls, stream: cls(buf)))
    monkeypatch.setattr("sys.stderr", buf)
    assert cli.main(["synthetic:turn?duration=10", "--out", "null:", "--chunk", "1"]) == 130
    text = buf.getvalue()
    assert "\ragisim-replay: interrupted" not in text and "\nagisim-replay: interrupted" in text
    assert re.search(r"stream time: +\d+%\|", text)  # the bar was shown before the stop
