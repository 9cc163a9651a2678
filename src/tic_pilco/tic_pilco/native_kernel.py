"""The compiled kernel of moment matching's output pairs (native/mm_pairs.c), loaded with ctypes.

scripts/setup.sh compiles native/mm_pairs.c with the machine's gcc into native/libtic_mm.so (no new
Python dependency). `moment_matching.gaussian_moments` uses it when it is there and falls back to
its numpy code otherwise; the numpy code is also the kernel's test oracle.

Backend choice, in this order: the `backend` argument of gaussian_moments; `set_backend(...)`; the
environment variable TIC_PILCO_BACKEND (`numpy` or `compiled`); else compiled when the library
loads. A missing library gives one warning (naming the command that builds it), never an error,
except when the compiled backend is asked for explicitly.
"""

from __future__ import annotations

import ctypes
import enum
import os
import warnings

import numpy as np

__all__ = ["Backend", "set_backend", "resolve_backend", "library_path", "available", "moments", "set_series",
           "series_enabled"]


class Backend(enum.StrEnum):
    NUMPY = "numpy"
    COMPILED = "compiled"


_LIB_NAME = "libtic_mm.so"
_state = {"lib": None, "tried": False, "warned": False, "backend": None, "series": None}


def library_path() -> str:
    """Where the library is looked for: $TIC_PILCO_NATIVE_LIB, else native/ next to this module's real file."""
    env = os.environ.get("TIC_PILCO_NATIVE_LIB")
    if env:
        return env
    return os.path.join(os.path.dirname(os.path.realpath(__file__)), "native", _LIB_NAME)


def _load():
    if _state["tried"]:
        return _state["lib"]
    _state["tried"] = True
    path = library_path()
    try:
        lib = ctypes.CDLL(path)
    except OSError:
        return None
    # arrays are passed as plain addresses (c_void_p from ndarray.ctypes.data): ctypes' typed
    # pointers (data_as) cost ~10 us each, 14 per call, which showed in the profile at n = 176
    lib.tic_mm_moments.restype = ctypes.c_int
    lib.tic_mm_moments.argtypes = [ctypes.c_int] * 4 + [ctypes.c_void_p] * 20
    _state["lib"] = lib
    return lib


def available() -> bool:
    return _load() is not None


def set_backend(backend: str | Backend | None) -> None:
    """Choose the backend for later calls (None: back to the environment / default rule)."""
    _state["backend"] = None if backend is None else _parse(backend)


def _parse(backend) -> Backend:
    try:
        return Backend(backend)
    except ValueError:
        raise ValueError(f"unknown moment-matching backend {backend!r}; allowed: 'numpy', 'compiled'") from None


def resolve_backend(backend=None) -> Backend:
    """The backend a call uses (see the module docstring); warns once if compiled is not available."""
    explicit = backend if backend is not None else _state["backend"]
    if explicit is None and os.environ.get("TIC_PILCO_BACKEND"):
        explicit = os.environ["TIC_PILCO_BACKEND"]
    if explicit is not None:
        choice = _parse(explicit)
        if choice is Backend.COMPILED and not available():
            raise RuntimeError(f"the compiled moment-matching kernel {library_path()} could not be loaded; "
                               "build it with scripts/setup.sh (needs gcc) or use backend 'numpy'")
        return choice
    if available():
        return Backend.COMPILED
    if not _state["warned"]:
        _state["warned"] = True
        warnings.warn(f"tic_pilco: compiled moment-matching kernel not found ({library_path()}); using the "
                      "slower numpy path. Build it with scripts/setup.sh (needs gcc).", RuntimeWarning,
                      stacklevel=3)
    return Backend.NUMPY


def _ptr(a: np.ndarray) -> int:
    """The address of a C-contiguous array's data (the caller has checked dtype and layout)."""
    return a.ctypes.data


# flags of native_kernel.moments (bits, as in native/mm_pairs.c); DIRECT: never the series form
RATIO, SYMMETRIC, UNWEIGHTED, DIRECT = 1, 2, 8, 16


def set_series(enabled: bool | None) -> None:
    """Allow (True) or forbid (False) the series form of the exp pairs (native/mm_pairs.c, series_pair) in
    later calls; None: back to the environment (TIC_PILCO_SERIES=0 forbids it) / default (allowed)."""
    _state["series"] = None if enabled is None else bool(enabled)


def series_enabled() -> bool:
    if _state["series"] is not None:
        return _state["series"]
    return os.environ.get("TIC_PILCO_SERIES", "1").strip().lower() not in ("0", "false", "no", "off")


def moments(nu, Lm, Ql, cl, Rm, Qr, cr, am, bm, weights, s, s_col, flags, grad: bool, series: bool | None = None,
            series_factors=None, degrees_out: np.ndarray | None = None):
    """Every output pair of one moment-matching call (native/mm_pairs.c, tic_mm_moments).

    nu (n, D); per pair p the D x D matrices Lm, Ql, Rm, Qr, the D-vectors am, bm and constants cl, cr
    (P,) define left_i = [Lm nu_i, cl + nu_i^T Ql nu_i, 1], right_j = [Rm nu_j, 1, cr + nu_j^T Qr nu_j],
    A_i = am o nu_i, Bm_j = bm o nu_j; weights (Pw, n, n) the matrices of the pairs without UNWEIGHTED;
    s, s_col (P, n) row and column scales; flags (P,) int: RATIO form, SYMMETRIC pair (s_col = s),
    UNWEIGHTED (no matrix). Returns S (P,) and, with grad,
    sum_ij G_ij (P,), sum_ij G_ij u_ij (P, D), sum_ij G_ij u_ij u_ij^T (P, D, D), u_ij = A_i + Bm_j
    (else None three times).

    An exp pair without weights (neither RATIO nor weighted) is summed in its series form when the kernel
    finds that cheaper and exact to rounding (mm_pairs.c, series_pair): series_factors = (Lb, Rb), (P, D, D) each,
    factors of the same cross term (Lb^T Rb = Lm^T Rm) for the series' bound and features (default: Lm, Rm);
    series=False (default: series_enabled()) forbids the series, i.e. sets DIRECT on every pair (which
    also keeps the ratio pairs on the full exp routine). degrees_out, an int array (P,) if
    given, receives each pair's series degree (-1: the entry-by-entry pass).
    """
    lib = _load()
    n, D = nu.shape
    P = cl.shape[0]
    arrs = [np.ascontiguousarray(a, dtype=float) for a in (nu, Lm, Ql, cl, Rm, Qr, cr, am, bm, weights, s, s_col)]
    flags = np.ascontiguousarray(flags, dtype=np.intc)
    if not (series_enabled() if series is None else series):
        flags = flags | DIRECT
    if degrees_out is not None and (degrees_out.dtype != np.intc or degrees_out.shape != (P,)
                                    or not degrees_out.flags.c_contiguous):
        raise ValueError(f"degrees_out must be a C-contiguous int32 array of shape ({P},), "
                         f"got {degrees_out.dtype} {degrees_out.shape}")
    Lb, Rb = (arrs[1], arrs[4]) if series_factors is None else (np.ascontiguousarray(m, dtype=float) for m in series_factors)
    if Lb.shape != (P, D, D) or Rb.shape != (P, D, D):
        raise ValueError(f"native moments kernel: series_factors must be ({P}, {D}, {D}), got {Lb.shape}, {Rb.shape}")
    n_weighted = int(np.count_nonzero((flags & UNWEIGHTED) == 0))
    small = (P, D, D)
    if (any(arrs[k].shape != small for k in (1, 2, 4, 5)) or any(arrs[k].shape != (P, D) for k in (7, 8))
            or arrs[3].shape != (P,) or arrs[6].shape != (P,)
            or arrs[9].shape != (n_weighted, n, n) or arrs[10].shape != (P, n) or arrs[11].shape != (P, n)
            or flags.shape != (P,)):
        raise ValueError("native moments kernel: inconsistent array shapes "
                         f"{[a.shape for a in arrs]}, flags {flags.shape} ({n_weighted} weighted pairs)")
    S = np.empty(P)
    if grad:
        sum_G, sum_u, U2 = np.empty(P), np.empty((P, D)), np.empty((P, D, D))
        out = (_ptr(sum_G), _ptr(sum_u), _ptr(U2))
    else:
        sum_G = sum_u = U2 = None
        out = (None, None, None)
    rc = lib.tic_mm_moments(P, n, D, int(bool(grad)), *(_ptr(a) for a in arrs), _ptr(flags), _ptr(S), *out,
                            _ptr(Lb), _ptr(Rb), None if degrees_out is None else _ptr(degrees_out))
    if rc != 0:
        raise MemoryError("native moments kernel could not allocate its scratch memory")
    return S, sum_G, sum_u, U2
