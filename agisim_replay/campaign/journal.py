"""The campaign folder's append-only journal: one JSON line per finished run.

A line is written (flushed and fsync'ed) as soon as its run finishes, so a campaign stopped
by Ctrl-C, a crash or a dead machine keeps every run it finished; ``--resume`` reads the
journal and runs only the keys it lacks. A last line cut short by a crash is ignored; a
damaged line anywhere else is an error (the journal is not the campaign's any more).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import IO, Any

from ..errors import InputError

JOURNAL = "journal.jsonl"


def read_journal(folder: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """Run key -> its row (the latest line of that key wins)."""
    path = Path(folder) / JOURNAL
    rows: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return rows
    lines = path.read_text(encoding="utf-8").split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            key = row["key"]
        except (json.JSONDecodeError, KeyError, TypeError) as err:
            if i == len(lines) - 1:  # the line a crash cut short: that run is simply redone
                break
            raise InputError(f"{path}: line {i + 1} is damaged ({err}); the journal cannot be resumed") from err
        rows[key] = row
    return rows


class JournalWriter:
    """Appends rows to the journal, each one durable before the next run is recorded."""

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.path = Path(folder) / JOURNAL
        self._fh: IO[str] | None = None

    def __enter__(self) -> JournalWriter:
        if self.path.exists():  # a crash may have cut the last line: drop it (its run is redone)
            with open(self.path, "rb+") as fh:
                data = fh.read()
                if data and not data.endswith(b"\n"):
                    fh.truncate(data.rfind(b"\n") + 1)
        self._fh = open(self.path, "a", encoding="utf-8")
        return self

    def append(self, row: dict[str, Any]) -> None:
        assert self._fh is not None
        self._fh.write(json.dumps(row, sort_keys=False, default=str) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def __exit__(self, *exc: object) -> None:
        if self._fh is not None:
            self._fh.close()
