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
    try:
        return numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(fn)
    except RuntimeError:  # no writable cache location (read-only install, no home): compile per process
        return numba.njit(cache=False, nogil=True, fastmath=False, error_model="numpy")(fn)


@kernel
def mat9(M: Any, k: int) -> tuple[float, ...]:  # pragma: no cover - compiled
    """Row k of an (N, 3, 3) stack as a row-major 9-tuple (kernels carry 3×3 matrices as
    tuples: values in registers, no allocation or reference counting per row)."""
    return (M[k, 0, 0], M[k, 0, 1], M[k, 0, 2], M[k, 1, 0], M[k, 1, 1], M[k, 1, 2], M[k, 2, 0], M[k, 2, 1], M[k, 2, 2])


@kernel
def mul9(A: Any, B: Any) -> tuple[float, ...]:  # pragma: no cover - compiled
    """A @ B for row-major 9-tuples."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = A
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = B
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22)


__all__ = ["kernel", "mat9", "mul9"]
