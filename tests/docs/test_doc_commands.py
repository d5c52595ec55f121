"""Every ``agisim-replay …`` command in README.md and docs/*.md runs and exits as the doc says.

Commands are found automatically (see ``helpers.doc_commands``): every line of a fenced shell
block that starts with ``agisim-replay`` (or has it after ``&&``), with its ``\\``
continuations; synopses (``SOURCE``, ``[--imu PRESET]``) are not commands. Each one runs
in-process (``agisim_replay.cli.main``) in a working folder of its own document, in the
document's order, so ``info sim.mcap`` reads what the command before it wrote.

What the test changes, and only that (the table and the rules are in ``helpers.doc_commands``):

* placeholders: ``flight.bin`` and the other example names become a shared log (skipped with a
  reason when ``../shared/logs`` is absent) or a file the test makes; ``samples/…`` is the repo's;
* loopback ports are replaced by free ones, and outputs that need a live peer
  (``sitl+ardupilot:``, ``sitl+px4:``) run against the peers of ``tests/peers``; a real CAN
  interface (``can:socketcan:can0``) becomes python-can's ``virtual`` bus;
* run length: a run without ``--duration`` gets ``--duration 4`` (``validate``: 12 s and 2
  seeds, ``allan``: 60 s) — the same command on a shorter stretch of the same source; a block
  marked ``<!-- doc-test: full -->`` runs as written;
* an output a previous example of the same document already wrote is replaced (``--overwrite``):
  the examples of a block are alternatives.

A block preceded by ``<!-- doc-test: exit=N -->`` must exit N; ``skip=REASON`` skips it.
Numbers the docs state are checked in ``test_doc_claims.py``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from helpers.doc_commands import DocCommand, DocRunner, find_commands

ROOT = Path(__file__).resolve().parents[2]
COMMANDS = find_commands(ROOT)


def test_docs_have_commands() -> None:
    # the discovery itself: every document of the repo that shows a command is found
    docs = {c.doc for c in COMMANDS}
    assert "README.md" in docs and "docs/jsbsim.md" in docs and "docs/validation.md" in docs
    assert len(COMMANDS) >= 25


@pytest.fixture(scope="module")
def runners(tmp_path_factory: pytest.TempPathFactory) -> dict[str, DocRunner]:
    out: dict[str, DocRunner] = {}
    for doc in sorted({c.doc for c in COMMANDS}):
        out[doc] = DocRunner(ROOT, tmp_path_factory.mktemp(doc.replace("/", "_").replace(".", "_")),
                             [c for c in COMMANDS if c.doc == doc])
    return out


@pytest.mark.parametrize("cmd", COMMANDS, ids=[c.id for c in COMMANDS])
def test_doc_command(cmd: DocCommand, runners: dict[str, DocRunner]) -> None:
    result = runners[cmd.doc].run(cmd)
    if result.skip:
        pytest.skip(result.skip)
    assert result.exit_code == cmd.expect_exit, (
        f"{cmd.doc}:{cmd.line}: {cmd.text}\nran: {result.argv}\nexit {result.exit_code}\n"
        f"stdout: {result.stdout[-2000:]}\nstderr: {result.stderr[-3000:]}")
    for problem in result.problems:
        pytest.fail(f"{cmd.doc}:{cmd.line}: {cmd.text}: {problem}\nstderr: {result.stderr[-2000:]}")
