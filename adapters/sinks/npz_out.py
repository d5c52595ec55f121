"""NumPy ``.npz`` output: every CSV column as a named array (held in memory until the end)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...errors import SinkError, UsageError
from ...plugins import ImuSink
from ...records import ImuChunk, RunInfo
from ._files import AtomicFile
from .columns import COLUMNS, chunk_table, extra_columns


class NpzSink(ImuSink):
    """``*.npz``: arrays named as the CSV columns, plus ``t0_ns`` and ``segment``."""

    section = "npz"
    live = False  # a file: each piece of the stream is written after the live outputs have it

    def __init__(self, target: str, options: dict[str, Any]) -> None:
        super().__init__(target, options)
        unknown = sorted(set(options) - {"overwrite", "quiet"})
        if unknown:
            raise UsageError(f"unknown NPZ option(s): {', '.join(unknown)}")
        self.file = AtomicFile(target, bool(options.get("overwrite")))
        self._tables: list[np.ndarray] = []
        self._segments: list[np.ndarray] = []
        self._t0_ns = 0
        self._extra: dict[str, int] = {}

    def open(self, info: RunInfo) -> None:
        self.file.prepare()
        self._t0_ns = info.t0_ns
        self._extra = dict(info.extra_fields)

    def write(self, chunk: ImuChunk) -> None:
        self._tables.append(chunk_table(chunk, self._extra))
        self._segments.append(np.full(len(chunk), chunk.segment, dtype=np.int32))

    def close(self, status: str) -> str | None:
        if status == "failed":
            return None
        names = COLUMNS + extra_columns(self._extra)
        table = np.vstack(self._tables) if self._tables else np.zeros((0, len(names)))
        arrays = {name: table[:, i] for i, name in enumerate(names)}
        arrays["segment"] = np.concatenate(self._segments) if self._segments else np.zeros(0, np.int32)
        arrays["t0_ns"] = np.array(self._t0_ns, dtype=np.int64)
        try:
            with open(self.file.partial, "wb") as fh:
                np.savez(fh, **arrays)
        except OSError as err:
            self.file.discard()
            raise SinkError(f"writing {self.file.partial} failed: {err.strerror}") from err
        self.file.commit()
        if status == "interrupted":
            return f"interrupted: {self.file.path} holds the {len(table)} samples written before the stop"
        return None
