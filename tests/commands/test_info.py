"""``agisim-replay info FILE.mcap``: topics, schemas, counts, rates, span, metadata."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("mcap")

from agisim_replay.cli import main
from agisim_replay.commands.info import describe
from agisim_replay.pipeline import RunConfig, run

RATE = 200.0
DURATION = 4.0


@pytest.fixture(scope="module")
def mcap_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("info") / "run.mcap"
    run(
        RunConfig(
            source=f"synthetic:turn?duration={DURATION}",
            outputs=[str(path)],
            imu_rate_hz=RATE,
            seed=3,
            quiet=True,
        )
    )
    return path


def test_describe_reports_topics_counts_rates(mcap_file):
    d = describe(str(mcap_file))
    assert d["summary"] and d["profile"] == "ros2"
    topics = {t["topic"]: t for t in d["topics"]}
    n = int(DURATION * RATE)
    assert (
        topics["/imu/data"]["count"] == n and topics["/imu/data"]["schema"] == "sensor_msgs/msg/Imu"
    )
    # rate = (count - 1) / file span: exact for the full-rate topic
    assert topics["/imu/data"]["rate_hz"] == pytest.approx(RATE, rel=1e-9)
    # decimated topics: one message per slot, the span is the file's -> within one message
    for name, rate in (("/imu/truth", 50), ("/platform/fix", 10), ("/tf", 50)):
        assert abs(topics[name]["rate_hz"] - rate) <= rate / (DURATION * rate - 1) + 1e-9
    assert d["message_count"] == sum(t["count"] for t in d["topics"])
    assert d["duration_s"] == pytest.approx(DURATION - 1 / RATE, abs=1e-9)
    assert d["metadata"]["agisim-replay"]["seed"] == "3"
    assert d["metadata"]["agisim-replay.run"]["status"] == "ok"


def test_cli_text_and_json(mcap_file, capsys):
    assert main(["info", str(mcap_file)]) == 0
    text = capsys.readouterr().out
    assert "/imu/data" in text and "sensor_msgs/msg/Imu" in text and "200.00 Hz" in text
    assert f"{int(DURATION * RATE)}" in text and "[agisim-replay]" in text
    assert main(["info", str(mcap_file), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["topics"][0]["topic"] == "/imu/data"
    json.loads(doc["metadata"]["agisim-replay"]["config"])  # the config is strict JSON


def test_unfinished_file_is_scanned(mcap_file, tmp_path):
    cut = tmp_path / "cut.mcap"
    data = mcap_file.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    d = describe(str(cut))
    assert not d["summary"] and d["truncated"]
    full = {t["topic"]: t["count"] for t in describe(str(mcap_file))["topics"]}
    got = {t["topic"]: t["count"] for t in d["topics"]}
    assert set(got) == set(full) and all(got[k] <= full[k] for k in got)


@pytest.mark.parametrize("content", [None, b"not an mcap file at all"])
def test_bad_input_is_one_line_error(tmp_path, capsys, content):
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    assert main(["info", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("agisim-replay: error:") and "\n" not in err


@pytest.mark.parametrize("suffix", ["csv", "npz"])
def test_info_reads_csv_and_npz_outputs(tmp_path, capsys, suffix):
    import json

    import numpy as np

    from agisim_replay.pipeline import RunConfig, run

    out = tmp_path / f"run.{suffix}"
    run(RunConfig(source="synthetic:turn?duration=5", outputs=[str(out)], imu_rate_hz=100.0,
                  gimbal="point:32.0,52.04,0", quiet=True))
    assert main(["info", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["rows"] == 500 and d["rate_hz"] == pytest.approx(100.0)
    assert d["start_s"] == pytest.approx(0.0, abs=1e-9) and d["end_s"] == pytest.approx(5.0)
    assert {"signals", "truth", "gimbal", "gimbal command", "pointing error"} <= set(d["column_groups"])
    # |f| of a 3°/s coordinated turn at 60 m/s: g / cos(bank), bank = atan(V ω / g) (+ gimbal lever arms)
    bank = np.arctan(60.0 * np.radians(3.0) / 9.80665)
    lo, hi = d["ranges"]["|f| [m/s²]"]
    assert lo < 9.79 / np.cos(bank) + 0.5 and hi > 9.79 / np.cos(bank) - 0.5
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "rows:      500 at 100 Hz" in text and "pointing error" in text


# ---------------------------------------------------------------- gaps
def test_rate_within_segments_ignores_gaps_and_counts_bursts() -> None:
    import numpy as np

    from agisim_replay.commands.info import rate_within_segments

    ns = 1_000_000_000
    steady = np.arange(0, 10 * ns, ns // 50)  # 50 Hz for 10 s
    gappy = np.r_[steady, steady + 628 * ns]  # the same again after a 628 s gap
    assert rate_within_segments(steady) == pytest.approx(50.0, rel=1e-12)
    assert rate_within_segments(gappy) == pytest.approx(50.0, rel=1e-12)
    # (n - 1) / span over the gap, the old rate: 2000 messages in 648 s, 3.1 Hz
    assert (len(gappy) - 1) / ((gappy[-1] - gappy[0]) / ns) < 3.2
    # two messages per instant (e.g. two sensors at one stamp) count twice
    assert rate_within_segments(np.repeat(steady, 2)) == pytest.approx(100.0, rel=1e-2)
    assert rate_within_segments(np.array([5])) is None and rate_within_segments(np.array([7, 7])) is None


def test_rates_of_a_replay_with_a_gap_are_the_rates_while_it_ran(tmp_path) -> None:
    """A DataFlash log with a 600 s hole replays as two segments into one MCAP: info's rates
    are the configured ones, in the summary and in a scan of the unfinished file."""
    pytest.importorskip("pymavlink")
    from helpers.logedit import dataflash_index, dataflash_time_us, shift_times
    from test_dataflash import rocking_log

    log = rocking_log(tmp_path / "whole.bin", duration_s=20.0)
    data = log.read_bytes()
    later = [(o + 3, "<Q") for o, _, name, timed in dataflash_index(log)
             if timed and name != "PARM" and dataflash_time_us(data, o) >= 110_000_000]
    gappy = tmp_path / "gappy.bin"
    gappy.write_bytes(bytes(shift_times(data, later, 600_000_000)))
    out = tmp_path / "gappy.mcap"
    run(RunConfig(source=str(gappy), outputs=[str(out)], imu_rate_hz=RATE, quiet=True))
    d = describe(str(out))
    assert d["duration_s"] > 600.0
    topics = {t["topic"]: t for t in d["topics"]}
    assert topics["/imu/data"]["rate_hz"] == pytest.approx(RATE, rel=1e-9)
    for name, rate in (("/imu/truth", 50), ("/platform/fix", 10), ("/tf", 50)):
        assert topics[name]["rate_hz"] == pytest.approx(rate, rel=0.02), name
    cut = tmp_path / "cut.mcap"
    raw = out.read_bytes()
    cut.write_bytes(raw[: int(len(raw) * 0.9)])
    scanned = {t["topic"]: t for t in describe(str(cut))["topics"]}
    assert not describe(str(cut))["summary"]
    assert scanned["/imu/data"]["rate_hz"] == pytest.approx(RATE, rel=1e-9)
