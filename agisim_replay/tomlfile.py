"""Reading the TOML files a user writes (run configs, campaign plans, motion files)."""

from __future__ import annotations

import os
import tomllib
from typing import Any

from .errors import UsageError


def read_toml(path: str | os.PathLike[str], what: str) -> dict[str, Any]:
    """The tables of the TOML file ``path``; ``what`` names it in the one-line UsageError for a
    missing, unreadable or invalid file (e.g. "config file", "plan", "motion file")."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise UsageError(f"{what} {os.fspath(path)} not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise UsageError(f"cannot read {what} {os.fspath(path)}: {err}") from err
    except tomllib.TOMLDecodeError as err:
        raise UsageError(f"{what} {os.fspath(path)} is not valid TOML: {err}") from err


def check_keys(table: dict[str, Any], known: Any, where: str) -> None:
    """UsageError naming the keys of ``table`` that are not in ``known`` (``where``: e.g.
    "[initial] of flight.toml"), and listing the known ones."""
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise UsageError(f"unknown key(s) in {where}: {', '.join(unknown)} (known: {', '.join(known)})")
