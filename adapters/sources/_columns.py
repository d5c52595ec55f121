"""Columns of one message type of a log, as the reading layers hand them on."""

from __future__ import annotations

import numpy as np

from agisim_replay.errors import SourceError


class Columns(dict[str, np.ndarray]):
    """The columns (name -> array) of one message type; asking for a column the type does not
    have (its format definition damaged, or of another firmware) is a one-line
    :class:`SourceError` naming the message, the column and ``defined_by`` (what defines the
    columns in the file: "FMT record", "format definition"), never a ``KeyError``."""

    def __init__(self, path: str, name: str, data: dict[str, np.ndarray] | None = None,
                 defined_by: str = "format definition") -> None:
        super().__init__(data or {})
        self.path, self.name, self.defined_by = path, name, defined_by

    def __missing__(self, key: str) -> np.ndarray:
        raise SourceError(f"{self.path}: {self.name} messages have no column {key} "
                          f"(is their {self.defined_by} damaged?)")

    def where(self, sel: np.ndarray) -> Columns:
        """The rows ``sel`` (bool mask or indices) of every column."""
        return Columns(self.path, self.name, {k: v[sel] for k, v in self.items()}, self.defined_by)
