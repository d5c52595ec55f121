"""Compiled per-row kernels for the numeric core (numba).

The core's stage functions take and return whole chunks of numpy arrays; where numpy would
need dozens of temporaries per row (stacks of 3×3 matrices), the stage's body is a loop over
rows compiled here. Flags: IEEE arithmetic (no fastmath: results match the per-sample
reference to rounding), numpy's error model (NaN/inf propagate, no exceptions), compiled
code cached on disk next to the module, and the GIL released (the pacing prefetch thread
computes while the sinks emit).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba


def kernel(fn: Callable[..., Any]) -> Any:
    """Compile ``fn`` (loops over rows, scalar locals) with the project's flags. Kernels are
    private to their stage module; the typed public function around each one checks shapes."""
    return numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(fn)


__all__ = ["kernel"]
