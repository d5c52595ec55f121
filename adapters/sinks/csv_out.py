"""CSV output: one row per IMU sample, columns :data:`columns.COLUMNS` (SI units, rad).

Signals are the b_I (FRD) interval averages and increments; truth columns are geodetic
(ellipsoidal height), NED velocity and Groves Euler angles. Extra arrays of the run (e.g. the
virtual GNSS: ``gnss_valid`` 0/1, ``gnss_lat_rad``, …, NaN between fixes) follow. Floats are written with 17
significant digits (``%.17g``: float64 round-trips exactly), so the file is deterministic.
"""

from __future__ import annotations

from typing import IO, Any

import numpy as np

from ...errors import SinkError, UsageError
from ...plugins import ImuSink
from ...records import ImuChunk, RunInfo
from ._files import AtomicFile
from .columns import COLUMNS, chunk_table, extra_columns


class CsvSink(ImuSink):
    """``*.csv``: the whole run as one CSV table."""

    section = "csv"
    live = False  # a file: each piece of the stream is written after the live outputs have it

    def __init__(self, target: str, options: dict[str, Any]) -> None:
        super().__init__(target, options)
        unknown = sorted(set(options) - {"overwrite", "quiet"})
        if unknown:
            raise UsageError(f"unknown CSV option(s): {', '.join(unknown)}")
        self.file = AtomicFile(target, bool(options.get("overwrite")))
        self._fh: IO[str] | None = None
        self._extra: dict[str, int] = {}
        self.rows = 0

    def open(self, info: RunInfo) -> None:
        path = self.file.prepare()
        try:
            self._fh = open(path, "w", newline="")
        except OSError as err:
            raise SinkError(f"cannot write {path}: {err.strerror}") from err
        self._extra = dict(info.extra_fields)
        self._fh.write(",".join(COLUMNS + extra_columns(self._extra)) + "\n")

    def write(self, chunk: ImuChunk) -> None:
        assert self._fh is not None
        try:
            np.savetxt(self._fh, chunk_table(chunk, self._extra), fmt="%.17g", delimiter=",")
        except OSError as err:
            raise SinkError(f"writing {self.file.partial} failed: {err.strerror}") from err
        self.rows += len(chunk)

    def close(self, status: str) -> str | None:
        if self._fh is not None:
            self._fh.close()
        if status == "failed":
            self.file.discard()
            return None
        self.file.commit()
        if status == "interrupted":
            return f"interrupted: {self.file.path} holds the {self.rows} samples written before the stop"
        return None
