"""Compiled per-row kernels for the numeric core (numba).

The core's stage functions take and return whole chunks of numpy arrays; where numpy would
need dozens of temporaries per row (stacks of 3×3 matrices), the stage's body is a loop over
rows compiled here. Flags: IEEE arithmetic (no fastmath: results match the per-sample
reference to rounding), numpy's error model (NaN/inf propagate, no exceptions), compiled
code cached on disk (:func:`cache_dir`), and the GIL released (the pacing prefetch thread
computes while the sinks emit).

The on-disk cache lives in a per-user cache folder, never inside the installed package: a
cache folder left in site-packages outlives ``pip uninstall`` and then shadows the next
(editable) install as an empty namespace package. The folder is keyed by this package's
version and numba's (``<user cache>/agisim-replay/<version>-numba-<version>/``), and inside it
by the source folder's path (numba's own scheme), so two installs never overwrite each other's
kernels. ``AGISIM_REPLAY_CACHE_DIR`` replaces the user cache folder.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numba
import numpy as np
from numba.core.caching import CompileResultCacheImpl, FunctionCache, _CacheLocator, _SourceFileBackedLocatorMixin

from .. import __version__

#: environment variable that replaces the per-user cache folder of the compiled kernels
CACHE_ENV = "AGISIM_REPLAY_CACHE_DIR"


def cache_dir() -> Path:
    """Folder of this version's compiled kernels: ``$AGISIM_REPLAY_CACHE_DIR`` or the user cache
    folder (platformdirs: ``~/.cache/agisim-replay`` on Linux), then ``<version>-numba-<version>``."""
    root = os.environ.get(CACHE_ENV)
    if not root:
        import platformdirs

        root = platformdirs.user_cache_dir("agisim-replay", appauthor=False)
    return Path(root).expanduser() / f"{__version__}-numba-{numba.__version__}"


class _UserCacheLocator(_SourceFileBackedLocatorMixin, _CacheLocator):  # type: ignore[misc]
    """numba cache locator: :func:`cache_dir` / <source folder name>_<sha1 of its path>."""

    def __init__(self, py_func: Any, py_file: str) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(cache_dir() / self.get_suitable_cache_subpath(py_file))

    def get_cache_path(self) -> str:
        return self._cache_path


class _UserCacheImpl(CompileResultCacheImpl):  # type: ignore[misc]
    _locator_classes = [_UserCacheLocator]


class _UserFunctionCache(FunctionCache):  # type: ignore[misc]
    _impl_class = _UserCacheImpl


def kernel(fn: Callable[..., Any], inline: Literal["never", "always"] = "never") -> Any:
    """Compile ``fn`` (loops over rows, scalar locals) with the project's flags. Kernels are
    private to their stage module; the typed public function around each one checks shapes."""
    disp = numba.njit(cache=False, nogil=True, fastmath=False, error_model="numpy", inline=inline)(fn)
    try:
        disp._cache = _UserFunctionCache(fn)  # type: ignore[attr-defined]  # numba's enable_caching(), our locator
    except RuntimeError:  # no writable cache folder (read-only home): compile once per process
        pass
    return disp


def inline_kernel(fn: Callable[..., Any]) -> Any:
    """:func:`kernel` for a row body that other kernels call: inlined into each caller when the
    caller compiles (numba ``inline="always"``), so the caller's loop is optimised as if the
    body were written in it (a separate function hides its arrays' aliasing from the loop
    vectoriser and costs a call with every array argument unpacked)."""
    return kernel(fn, inline="always")


@kernel
def mat9(M: Any, k: int) -> tuple[float, ...]:  # pragma: no cover - compiled
    """Row k of an (N, 3, 3) stack as a row-major 9-tuple (kernels carry 3×3 matrices as
    tuples: values in registers, no allocation or reference counting per row)."""
    return (M[k, 0, 0], M[k, 0, 1], M[k, 0, 2], M[k, 1, 0], M[k, 1, 1], M[k, 1, 2], M[k, 2, 0], M[k, 2, 1], M[k, 2, 2])


@kernel
def store9(M: Any, k: int, t: Any) -> None:  # pragma: no cover - compiled
    """Row k of an (N, 3, 3) stack from a row-major 9-tuple (the inverse of :func:`mat9`)."""
    (M[k, 0, 0], M[k, 0, 1], M[k, 0, 2], M[k, 1, 0], M[k, 1, 1], M[k, 1, 2], M[k, 2, 0], M[k, 2, 1], M[k, 2, 2]) = t


# --- block work arrays (structure of arrays) ----------------------------------------------
# Kernels whose rows are independent copy a block of rows into one flat work buffer, component
# c of row k at [c * SOA + k], and compute in loops over k. SOA is a compile-time constant, so
# LLVM sees constant distances between components and vectorises those loops even in place
# (with runtime strides, or one array per group of components, it did not); it is not a power
# of two (a 2 KiB stride maps every component to the same L1 cache sets).
SOA = 264
BLOCK = 256  #: rows per block (< SOA: a spare column can hold a carried previous row)


@kernel
def get9(W: Any, c: int, k: int) -> tuple[float, ...]:  # pragma: no cover - compiled
    """Components c..c+8 of row k of a work buffer, as a 9-tuple."""
    return (W[c * SOA + k], W[(c + 1) * SOA + k], W[(c + 2) * SOA + k], W[(c + 3) * SOA + k], W[(c + 4) * SOA + k],
            W[(c + 5) * SOA + k], W[(c + 6) * SOA + k], W[(c + 7) * SOA + k], W[(c + 8) * SOA + k])


@kernel
def put9(W: Any, c: int, k: int, t: Any) -> None:  # pragma: no cover - compiled
    """Components c..c+8 of row k of a work buffer from a 9-tuple."""
    (W[c * SOA + k], W[(c + 1) * SOA + k], W[(c + 2) * SOA + k], W[(c + 3) * SOA + k], W[(c + 4) * SOA + k],
     W[(c + 5) * SOA + k], W[(c + 6) * SOA + k], W[(c + 7) * SOA + k], W[(c + 8) * SOA + k]) = t


@kernel
def get3(W: Any, c: int, k: int) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Components c..c+2 of row k of a work buffer."""
    return W[c * SOA + k], W[(c + 1) * SOA + k], W[(c + 2) * SOA + k]


@kernel
def put3(W: Any, c: int, k: int, t: Any) -> None:  # pragma: no cover - compiled
    """Components c..c+2 of row k of a work buffer from a 3-tuple."""
    W[c * SOA + k], W[(c + 1) * SOA + k], W[(c + 2) * SOA + k] = t


@kernel
def mul9(A: Any, B: Any) -> tuple[float, ...]:  # pragma: no cover - compiled
    """A @ B for row-major 9-tuples."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = A
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = B
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22)


# --- sin and cos of whole arrays, vectorised -------------------------------------------------
# libm's scalar sin and cos cost ~15 ns each per call; the kernels call them for every row
# (position, attitude, joint angles). This pass computes both for a whole array in a loop
# that LLVM vectorises (~3 ns per element for the pair): Cody–Waite reduction by pi/2 in three
# parts (fdlibm's constants; exact to rounding for |x| < 1e5) and fdlibm's minimax kernels on
# [-pi/4, pi/4]. Error <= 2 ulp, absolute <= 2.3e-16 (tests/core/test_sincos.py); beyond
# |x| = 1e5, and for NaN or infinity, libm's own result is used.

_PIO2_1, _PIO2_2, _PIO2_3 = 1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624871116645580e-21
_INVPIO2 = 6.36619772367581382433e-01
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
_SINCOS_MAX = 1e5


@kernel
def _sincos_rows(x: Any, s: Any, c: Any) -> int:  # pragma: no cover - compiled
    """Fill s, c; return how many elements are far (|x| >= 1e5), infinite or NaN."""
    far = 0
    for k in range(x.shape[0]):
        xx = x[k]
        q = np.rint(xx * _INVPIO2)
        r = ((xx - q * _PIO2_1) - q * _PIO2_2) - q * _PIO2_3
        z = r * r
        sp = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
        cp = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
        near = abs(xx) < _SINCOS_MAX
        far += 0 if near else 1
        n = np.int64(q) & 3 if near else 0  # the quadrant
        sv = sp if (n & 1) == 0 else cp
        cv = cp if (n & 1) == 0 else sp
        s[k] = -sv if (n & 2) != 0 else sv
        c[k] = -cv if ((n + 1) & 2) != 0 else cv
    return far


@kernel
def sincos_into(x: Any, s: Any, c: Any) -> None:  # pragma: no cover - compiled
    """:func:`sincos` of a 1-D array into s and c, callable from kernels."""
    if _sincos_rows(x, s, c):
        for k in range(x.shape[0]):
            if not abs(x[k]) < _SINCOS_MAX:
                s[k], c[k] = np.sin(x[k]), np.cos(x[k])


def sincos(x: Any) -> tuple[np.ndarray, np.ndarray]:
    """(sin x, cos x) of an array (any shape, rad), C-contiguous float64 results."""
    a = x if isinstance(x, np.ndarray) and x.dtype == np.float64 else np.asarray(x, dtype=float)
    flat = a.reshape(-1) if a.flags.c_contiguous else np.ascontiguousarray(a).reshape(-1)
    s, c = np.empty_like(flat), np.empty_like(flat)
    if _sincos_rows(flat, s, c):
        far = ~(np.abs(flat) < _SINCOS_MAX)  # large, infinite or NaN: libm
        with np.errstate(invalid="ignore"):  # sin(inf) is NaN, as the caller's checks expect
            s[far], c[far] = np.sin(flat[far]), np.cos(flat[far])
    return s.reshape(a.shape), c.reshape(a.shape)


__all__ = ["BLOCK", "SOA", "get3", "get9", "inline_kernel", "kernel", "mat9", "mul9", "put3", "put9", "sincos", "sincos_into", "store9"]
