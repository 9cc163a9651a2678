"""The compiled kernel of moment matching (native/mm_pairs.c, native/mm_step.c), loaded with ctypes.

scripts/setup.sh compiles native/mm_pairs.c (the output pairs' n x n work, `moments`) and
native/mm_step.c (the rest of a moment-matching call, `gaussian_moments`) with the machine's gcc into
native/libtic_mm.so (no new Python dependency). `moment_matching.gaussian_moments` uses it when it is
there and falls back to its numpy code otherwise; the numpy code is also the kernel's test oracle.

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
import weakref

import numpy as np

__all__ = ["Backend", "set_backend", "resolve_backend", "library_path", "available", "moments", "set_series",
           "series_enabled", "set_off_pair_form", "gaussian_moments", "linear_policy_moments", "CompiledStep",
           "CostProgram", "AugmentedStep", "TrigCostProgram"]


class Backend(enum.StrEnum):
    NUMPY = "numpy"
    COMPILED = "compiled"


_LIB_NAME = "libtic_mm.so"
_state = {"lib": None, "tried": False, "warned": False, "backend": None, "series": None, "off_pair_form": None}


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
    signatures = {
        "tic_mm_moments": [ctypes.c_int] * 4 + [ctypes.c_void_p] * 22,
        "tic_mm_gaussian_moments": [ctypes.c_int] * 5 + [ctypes.c_void_p] * 23,
        "tic_policy_linear": [ctypes.c_int] * 4 + [ctypes.c_void_p] * 16,
        "tic_step": [ctypes.c_int] * 6 + [ctypes.c_void_p] * 12,
        "tic_cost_expected": [ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_double] + [ctypes.c_void_p] * 5,
        "tic_trajectory": ([ctypes.c_int] * 7 + [ctypes.c_void_p] * 4 + [ctypes.c_int, ctypes.c_double]
                           + [ctypes.c_void_p] * 7),
        "tic_aug_begin": [ctypes.c_void_p, ctypes.c_int] + [ctypes.c_void_p] * 12,
        "tic_aug_finish": [ctypes.c_void_p, ctypes.c_int, ctypes.c_int] + [ctypes.c_void_p] * 10,
        "tic_aug_trajectory": [ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_int] + [ctypes.c_void_p] * 11,
    }
    try:
        for name, argtypes in signatures.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = ctypes.c_int, argtypes
        lib.tic_aug_workspace.restype = ctypes.c_longlong
        lib.tic_aug_workspace.argtypes = [ctypes.c_void_p, ctypes.c_int]
        lib.tic_build_isa.restype, lib.tic_build_isa.argtypes = ctypes.c_char_p, []
    except AttributeError:
        return None          # a library built from older sources (not rebuilt by setup.sh): numpy, with the warning
    _state["lib"] = lib
    return lib


def available() -> bool:
    return _load() is not None


def build_isa() -> str | None:
    """The ISA level the compiled library was built for ("x86-64-v3", ...; None without the library)."""
    lib = _load()
    return None if lib is None else lib.tic_build_isa().decode()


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


# flags of native_kernel.moments (bits, as in native/mm_pairs.c); DIRECT: never the series form; RATIO_DMU (in
# gaussian_moments' flags_out only): a diagonal pair whose dS/dmu took the ratio form (mm_step.c diag_pair_bounded)
RATIO, SYMMETRIC, UNWEIGHTED, DIRECT, RATIO_DMU = 1, 2, 8, 16, 32


def set_series(enabled: bool | None) -> None:
    """Allow (True) or forbid (False) the series form of the exp pairs (native/mm_pairs.c, series_pair) in
    later calls; None: back to the environment (TIC_PILCO_SERIES=0 forbids it) / default (allowed)."""
    _state["series"] = None if enabled is None else bool(enabled)


def series_enabled() -> bool:
    if _state["series"] is not None:
        return _state["series"]
    return os.environ.get("TIC_PILCO_SERIES", "1").strip().lower() not in ("0", "false", "no", "off")


# the off-diagonal output pairs' form in the compiled kernel: chosen per pair (None, the default), or one form for
# every pair (tests and benchmarks only): bit 1 / bit 2 of tic_mm_gaussian_moments' `direct` argument
OFF_PAIR_FORMS = {None: 0, "ratio": 2, "bounded": 4}


def set_off_pair_form(form: str | None) -> None:
    """The form of the off-diagonal output pairs in later compiled calls: None (default) chooses per pair
    (native/mm_step.c off_pair_bounded: the bounded form where its error estimate is below 1e-6 of the scale of S
    and dS/dmu, else the ratio form, issue 25); "ratio" every pair in the ratio form (as on branch i25kernel: never
    less accurate, slower); "bounded" every pair in the bounded form (as before issue 25: the sum minus M_a M_b)."""
    if form not in OFF_PAIR_FORMS:
        raise ValueError(f"set_off_pair_form: form must be one of {sorted(map(str, OFF_PAIR_FORMS))}, got {form!r}")
    _state["off_pair_form"] = form


def _mode() -> int:
    """tic_mm_gaussian_moments' `direct` argument: bit 0 forbids the series forms, bits 1 and 2 the off-diagonal
    pairs' form (OFF_PAIR_FORMS)."""
    return int(not series_enabled()) | OFF_PAIR_FORMS[_state["off_pair_form"]]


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
    if series_factors is None:
        Lb, Rb = arrs[1], arrs[4]
    else:
        Lb, Rb = (np.ascontiguousarray(m, dtype=float) for m in series_factors)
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
                            _ptr(Lb), _ptr(Rb), None if degrees_out is None else _ptr(degrees_out), None, None)
    if rc != 0:
        raise MemoryError("native moments kernel could not allocate its scratch memory")
    return S, sum_G, sum_u, U2


# What the whole-call entry point reads from a GP summary, prepared once per summary (contiguous arrays and
# the addresses of the W factors); keyed by id, checked against a weak reference (the summary is frozen and
# holds arrays, so it is not hashable), removed when the summary is collected.
_prepared: dict = {}


def _prepare(gp):
    key = id(gp)
    hit = _prepared.get(key)
    if hit is not None and hit[0]() is gp:
        return hit[1]
    n, D = gp.support.shape
    E = gp.beta.shape[0]
    keep = {k: np.ascontiguousarray(getattr(gp, k), dtype=float)
            for k in ("support", "beta", "lengthscales", "signal_var", "W")}
    if gp.pair_weights is not None:
        diag_w = np.ascontiguousarray(gp.pair_weights[:E], dtype=float)
    else:
        diag_w = np.stack([np.outer(gp.beta[a], gp.beta[a]) - gp.W[a] for a in range(E)])
    nf = np.zeros(E, dtype=np.intc)
    fac = np.zeros(2 * E, dtype=np.int64)
    ford = np.zeros(2 * E, dtype=np.intc)
    factors = []
    if gp.W_factors is not None:
        for a, fa in enumerate(gp.W_factors):
            nf[a] = len(fa)
            for k, L in enumerate(fa[:2]):
                L = np.asarray(L, dtype=float)
                if not (L.flags.c_contiguous or L.flags.f_contiguous):
                    L = np.ascontiguousarray(L)
                factors.append(L)
                fac[2 * a + k] = L.ctypes.data
                ford[2 * a + k] = int(not L.flags.c_contiguous)
    prep = dict(keep, diag_w=diag_w, nf=nf, fac=fac, ford=ford, factors=factors, n=n, D=D, E=E)
    _prepared[key] = (weakref.ref(gp), prep)
    # dropped with the summary: the entry holds its arrays (a learner makes a new model every update)
    weakref.finalize(gp, _forget, key, _prepared[key][0])
    return prep


def _forget(key, ref) -> None:
    entry = _prepared.get(key)
    if entry is not None and entry[0] is ref:
        del _prepared[key]


def gaussian_moments(gp, mu, Sigma, grad: bool, degrees_out: np.ndarray | None = None,
                     flags_out: np.ndarray | None = None):
    """One whole moment-matching call in C (native/mm_step.c, tic_mm_gaussian_moments): the same outputs as
    moment_matching.gaussian_moments, as a dict of its MomentResult fields; None when a matrix that must be
    positive definite is not (the caller's numpy code then raises its own error). degrees_out, flags_out:
    int32 arrays (E(E+1)/2,) that receive each pair's series degree and flags (as in `moments`)."""
    lib = _load()
    prep = _prepare(gp)
    n, D, E = prep["n"], prep["D"], prep["E"]
    mu = np.ascontiguousarray(mu, dtype=float)
    Sigma = np.ascontiguousarray(Sigma, dtype=float)
    if mu.shape != (D,) or Sigma.shape != (D, D):
        raise ValueError(f"native gaussian_moments: mu ({D},), Sigma ({D}, {D}) expected, "
                         f"got {mu.shape}, {Sigma.shape}")
    P = E * (E + 1) // 2
    for arr in (degrees_out, flags_out):
        if arr is not None and (arr.dtype != np.intc or arr.shape != (P,) or not arr.flags.c_contiguous):
            raise ValueError(f"degrees_out and flags_out must be C-contiguous int32 arrays of shape ({P},)")
    # dM_dm always: the mean's gradient is a by-product of M (mm_step.c), which the augmented propagation needs
    # for a J-only call too (propagation._policy_then_model's T_d)
    out = {"M": np.empty(E), "S": np.empty((E, E)), "C": np.empty((D, E)), "dM_dm": np.empty((E, D))}
    if grad:
        out.update(dM_ds=np.empty((E, D, D)), dS_dm=np.empty((E, E, D)),
                   dS_ds=np.empty((E, E, D, D)), dC_dm=np.empty((D, E, D)), dC_ds=np.empty((D, E, D, D)),
                   dMdm_ds=np.empty((E, D, D, D)))
        dptr = [_ptr(out[k]) for k in ("dM_dm", "dM_ds", "dS_dm", "dS_ds", "dC_dm", "dC_ds", "dMdm_ds")]
    else:
        dptr = [_ptr(out["dM_dm"])] + [None] * 6
    rc = lib.tic_mm_gaussian_moments(
        n, D, E, int(bool(grad)), _mode(), *(_ptr(prep[k]) for k in (
            "support", "beta", "lengthscales", "signal_var", "diag_w", "W", "nf", "fac", "ford")),
        _ptr(mu), _ptr(Sigma), _ptr(out["M"]), _ptr(out["S"]), _ptr(out["C"]), *dptr,
        None if flags_out is None else _ptr(flags_out), None if degrees_out is None else _ptr(degrees_out))
    if rc == -1:
        raise MemoryError("native gaussian_moments could not allocate its scratch memory")
    return None if rc != 0 else out


def _policy_arrays(policy):
    """What tic_policy_linear reads of a LinearPolicy: A, b, the bounds, contiguous; the squashing's code."""
    from tic_pilco.policies import Squashing

    kind = {Squashing.SINE: 0, Squashing.GSAT: 1}[policy.squashing]
    return kind, [np.ascontiguousarray(a, dtype=float) for a in (policy.A, policy.b, policy.action_lower,
                                                                  policy.action_upper)]


def linear_policy_moments(policy, m, s):
    """policies.LinearPolicy.moments in C (native/mm_step.c, tic_policy_linear): the same PolicyMoments
    fields (partials with respect to m, s and theta), as a dict. The propagation uses the C function with
    theta-directions directly (tic_step); this form is its test against the numpy code."""
    lib = _load()
    F, D = policy.action_dim, policy.state_dim
    P = policy.n_params
    X = D + D * D + P
    sc = policy.state_scale
    m_n = np.ascontiguousarray((np.asarray(m, dtype=float) - policy.state_offset) / sc)
    s_n = np.ascontiguousarray(np.asarray(s, dtype=float) / np.outer(sc, sc))
    dm = np.zeros((D, X))
    dm[:, :D] = np.eye(D)
    ds = np.zeros((D, D, X))
    ds.reshape(D * D, X)[:, D:D + D * D] = np.eye(D * D)
    dA = np.zeros((F, D, X))
    dA.reshape(F * D, X)[:, D + D * D:D + D * D + F * D] = np.eye(F * D)
    db = np.zeros((F, X))
    db[:, D + D * D + F * D:] = np.eye(F)
    kind, (A, b, lo, up) = _policy_arrays(policy)
    M, S, V = np.empty(F), np.empty((F, F)), np.empty((D, F))
    dM, dS, dV = np.empty((F, X)), np.empty((F, F, X)), np.empty((D, F, X))
    if lib.tic_policy_linear(F, D, X, kind, *map(_ptr, (A, b, lo, up, m_n, s_n, dm, ds, dA, db, M, S, V, dM, dS,
                                                         dV))) != 0:
        raise MemoryError("native tic_policy_linear could not allocate its scratch memory")
    inv_m, inv_s, row = 1.0 / sc, 1.0 / np.outer(sc, sc), sc[:, None]
    k_m, k_s = slice(0, D), slice(D, D + D * D)
    k_p = slice(D + D * D, X)
    return dict(M=M, S=S, C=row * V,
                dM_dm=dM[:, k_m] * inv_m, dM_ds=dM[:, k_s].reshape(F, D, D) * inv_s,
                dS_dm=dS[:, :, k_m] * inv_m, dS_ds=dS[:, :, k_s].reshape(F, F, D, D) * inv_s,
                dC_dm=row[:, :, None] * dV[:, :, k_m] * inv_m,
                dC_ds=row[:, :, None, None] * dV[:, :, k_s].reshape(D, F, D, D) * inv_s,
                dM_dp=dM[:, k_p], dS_dp=dS[:, :, k_p], dC_dp=row[:, :, None] * dV[:, :, k_p])


class CompiledStep:
    """propagation.propagate_step in C (native/mm_step.c, tic_step) for a LinearPolicy and a fitted
    gp.GPDynamicsModel: the policy's moments, the joint Gaussian, the GP's whole moment-matching call with
    predict_moments' checks, PSD clip and units, and the chain rule of the sensitivities, in one ctypes call.

    Built once per trajectory (theta and the model are fixed while it is used). Calling it returns
    (m', s', dm', ds') as propagate_step does, or None where the C step refused (an input covariance not
    positive semi-definite, a failed factorisation): the caller then runs the numpy step, which raises the
    error that names the problem or computes the step itself.
    """

    def __init__(self, policy, model):
        self.lib = _load()
        self.model = model
        self.D, self.F, self.P = policy.state_dim, policy.action_dim, policy.n_params
        self.kind, pol = _policy_arrays(policy)
        pol += [np.ascontiguousarray(a, dtype=float) for a in (policy.state_offset, policy.state_scale)]
        prep = _prepare(model._summary)
        self.n = prep["n"]
        norm = [np.ascontiguousarray(a, dtype=float) for a in (model._x_mean, model._x_std, model._y_mean,
                                                                model._y_std)]
        self._keep = (pol, prep, norm)
        self.pol = np.array([a.ctypes.data for a in pol], dtype=np.int64)
        self.gp = np.array([prep[k].ctypes.data for k in ("support", "beta", "lengthscales", "signal_var", "diag_w",
                                                           "W", "nf", "fac", "ford")]
                           + [a.ctypes.data for a in norm], dtype=np.int64)
        self.repairs = np.zeros(1, dtype=np.intc)

    def __call__(self, m, s, dm=None, ds=None, noise=None):
        D, P = self.D, self.P
        grad = dm is not None
        m = np.ascontiguousarray(m, dtype=float)
        s = np.ascontiguousarray(s, dtype=float)
        m1, s1 = np.empty(D), np.empty((D, D))
        if grad:
            dm = np.ascontiguousarray(dm, dtype=float)
            ds = np.ascontiguousarray(ds, dtype=float)
            dm1, ds1 = np.empty((D, P)), np.empty((D, D, P))
            grads = (_ptr(dm), _ptr(ds), _ptr(m1), _ptr(s1), _ptr(dm1), _ptr(ds1))
        else:
            dm1 = ds1 = None
            grads = (None, None, _ptr(m1), _ptr(s1), None, None)
        noise = None if noise is None else np.ascontiguousarray(noise, dtype=float)
        self.repairs[0] = 0
        rc = self.lib.tic_step(D, self.F, self.n, int(grad), self.kind, _mode(), _ptr(self.pol),
                               _ptr(self.gp), None if noise is None else _ptr(noise), _ptr(m), _ptr(s), *grads,
                               _ptr(self.repairs))
        return (m1, s1, dm1, ds1) if self._accepted(rc, "tic_step") else None

    def trajectory(self, program, m0, s0, horizon: int, grad: bool, noise=None):
        """The whole of predict_trajectory in C (tic_trajectory) with a CostProgram: (means, covs, costs,
        total_grad or None), or None where the C code refused (the caller then runs the step-by-step path)."""
        D, P, H = self.D, self.P, int(horizon)
        m0 = np.ascontiguousarray(m0, dtype=float)
        s0 = np.ascontiguousarray(s0, dtype=float)
        means, covs, costs = np.empty((H + 1, D)), np.empty((H + 1, D, D)), np.empty(H + 1)
        total = np.empty(P) if grad else None
        noise = None if noise is None else np.ascontiguousarray(noise, dtype=float)
        self.repairs[0] = 0
        rc = self.lib.tic_trajectory(D, self.F, self.n, H, int(bool(grad)), self.kind, _mode(),
                                     _ptr(self.pol), _ptr(self.gp), None if noise is None else _ptr(noise),
                                     _ptr(program.addresses), program.n_terms, program.constant, _ptr(m0), _ptr(s0),
                                     _ptr(means), _ptr(covs), _ptr(costs), None if total is None else _ptr(total),
                                     _ptr(self.repairs))
        return (means, covs, costs, total) if self._accepted(rc, "tic_trajectory") else None

    def _accepted(self, rc: int, what: str) -> bool:
        """A C step's or trajectory's return code: True (done; its PSD repairs counted on the model), False
        (refused: the caller runs the numpy code), or MemoryError."""
        if rc == -1:
            raise MemoryError(f"native {what} could not allocate its scratch memory")
        if rc != 0:
            return False
        self.model.n_psd_repairs_ += int(self.repairs[0])
        return True


class CostProgram:
    """A cost the C trajectory (tic_trajectory) evaluates itself: SaturatingCost with widths, ReactiveEnergyCost,
    and CostSums of them (flattened: constants and weights multiplied out, the terms in CostSum's order).
    `CostProgram.of(cost)` is None for any other cost (a weight matrix, angles, a subclass): the cost is then
    evaluated in Python, one C step at a time."""

    def __init__(self, terms, constant):
        ints = [np.ascontiguousarray(a, dtype=np.intc) for a in (
            [t[0] for t in terms], [len(t[2]) for t in terms], np.concatenate([t[2] for t in terms]))]
        dbl = [np.ascontiguousarray(a, dtype=float) for a in (
            [t[1] for t in terms], np.concatenate([t[3] for t in terms]), np.concatenate([t[4] for t in terms]),
            np.concatenate([t[5] for t in terms]), [t[6] for t in terms])]
        self._keep = ints + dbl
        self.addresses = np.array([a.ctypes.data for a in self._keep], dtype=np.int64)
        self.n_terms, self.constant = len(terms), float(constant)

    @classmethod
    def of(cls, cost):
        from tic_pilco.costs import CostSum, ReactiveEnergyCost, SaturatingCost

        terms = []

        def walk(c, weight):
            if type(c) is SaturatingCost and c._bump.weight_matrix is None:
                b = c._bump
                terms.append((0, weight, b.indices, b.target, b.widths_sq, b.widths_sq, 0.0))
                return 0.0
            if type(c) is ReactiveEnergyCost:
                a, a2 = c._alpha, c._alpha_sq
                terms.append((1, weight, a.indices, a.target, a.widths_sq, a2.widths_sq, c.alpha_des))
                return 0.0
            if type(c) is CostSum:
                const = weight * c.constant
                for w, term in c.terms:
                    part = walk(term, weight * w)
                    if part is None:
                        return None
                    const += part
                return const
            return None

        constant = walk(cost, 1.0)
        if constant is None or not terms:
            return None
        program = cls(terms, constant)
        program.state_dim = cost.state_dim
        return program

    def expected(self, m, s):
        """(value, d/dm, d/ds) in C (tic_cost_expected), as the cost's expected(m, s) gives them; None if a
        width matrix plus s is not positive definite."""
        D = self.state_dim
        m = np.ascontiguousarray(m, dtype=float)
        s = np.ascontiguousarray(s, dtype=float)
        value, vm, vs = np.zeros(1), np.empty(D), np.empty((D, D))
        rc = _load().tic_cost_expected(D, _ptr(self.addresses), self.n_terms, self.constant, _ptr(m), _ptr(s),
                                       _ptr(value), _ptr(vm), _ptr(vs))
        if rc == -1:
            raise MemoryError("native tic_cost_expected could not allocate its scratch memory")
        return None if rc != 0 else (float(value[0]), vm, vs)


class TrigCostProgram:
    """A costs.TrigSaturatingCost the compiled augmented step evaluates itself (native/mm_step.c, aj_trig_cost): its
    weight root R and target z over v = (x, sin, cos), when its angles are the augmentation's (in the same order).
    `TrigCostProgram.of(cost, augmentation)` is None for any other cost (it is then evaluated in Python)."""

    def __init__(self, root, target):
        self._keep = [np.ascontiguousarray(root, dtype=float), np.ascontiguousarray(target, dtype=float)]
        self.addresses = np.array([a.ctypes.data for a in self._keep], dtype=np.int64)

    @classmethod
    def of(cls, cost, augmentation):
        from tic_pilco.costs import TrigSaturatingCost

        if type(cost) is not TrigSaturatingCost or augmentation is None:
            return None
        if cost.state_dim != augmentation.state_dim or not np.array_equal(cost.angle_indices,
                                                                           augmentation.angle_indices):
            return None
        return cls(cost._root, cost.target)


class AugmentedStep:
    """propagation.propagate_step_augmented in C (native/mm_step.c, tic_aug_begin / tic_aug_finish /
    tic_aug_trajectory) for a fitted gp.GPDynamicsModel and a trig.TrigAugmentation: the trig moments of the
    angles, the policy on the augmented Gaussian, the GP, the joint's bookkeeping and the chain rule of dm/dtheta,
    ds/dtheta. A LinearPolicy, RBFPolicy or PseudoTargetRBFPolicy (either squashing) runs wholly in C (with a
    TrigCostProgram the whole horizon is one call); any other policy (or policy_in_c=False) has its moments computed
    by its own `moments` between the two C halves of each step, which take its partials.

    Built once per trajectory (theta and the model are fixed while it is used). trajectory() returns
    (means, covs, costs, total_grad or None), or None where the C code refused (the caller then runs the numpy
    steps, which raise the error that names the problem or compute the step themselves)."""

    def __init__(self, policy, model, augmentation, policy_in_c: bool = True):
        from tic_pilco.policies import LinearPolicy, PseudoTargetRBFPolicy, RBFPolicy, Squashing

        self.lib = _load()
        self.model, self.policy = model, policy
        D = augmentation.state_dim
        self.D, self.F, self.P = D, policy.action_dim, policy.n_params
        prep = _prepare(model._summary)
        self.linear = type(policy) is LinearPolicy
        nc = 0
        scaling = [np.ascontiguousarray(a, dtype=float) for a in (policy.state_offset, policy.state_scale)]
        if self.linear:
            kind, pol = _policy_arrays(policy)
            pol += scaling
        elif policy_in_c and type(policy) in (RBFPolicy, PseudoTargetRBFPolicy):
            # the RBF policies' moments in C too (mm_step.c rbf_policy): kind 3 + 2 pseudo + gsat
            pseudo = type(policy) is PseudoTargetRBFPolicy
            kind = 3 + 2 * int(pseudo) + int(policy.squashing is Squashing.GSAT)
            nc = policy.n_basis
            pol = [np.ascontiguousarray(a, dtype=float) for a in (policy.centres, policy.log_lengthscales,
                                                                  policy.weights, policy.action_lower,
                                                                  policy.action_upper)]
            pol += scaling + [np.array([PseudoTargetRBFPolicy.NOISE_STD ** 2 if pseudo else 0.0])]
            self.linear = True                    # wholly in C, as the linear policy
        else:
            kind, pol = 2, []
        norm = [np.ascontiguousarray(a, dtype=float) for a in (model._x_mean, model._x_std, model._y_mean,
                                                                model._y_std)]
        self._keep = (pol, prep, norm)
        self.pol = np.array([a.ctypes.data for a in pol] or [0], dtype=np.int64)
        self.gp = np.array([prep[k].ctypes.data for k in ("support", "beta", "lengthscales", "signal_var", "diag_w",
                                                           "W", "nf", "fac", "ford")]
                           + [a.ctypes.data for a in norm], dtype=np.int64)
        ang, pidx, gidx = augmentation.angle_indices, augmentation.policy_inputs, augmentation.model_inputs
        self.Pn = pidx.size
        self.spec = np.ascontiguousarray(np.concatenate([[D, ang.size, pidx.size, gidx.size, self.F, self.P,
                                                          prep["n"], kind, nc], ang, pidx, gidx]), dtype=np.intc)
        self.ws = {g: np.empty(int(self.lib.tic_aug_workspace(_ptr(self.spec), int(g)))) for g in (False, True)}
        self.repairs = np.zeros(1, dtype=np.intc)

    def trajectory(self, program, cost, m0, s0, horizon: int, grad: bool, noise=None):
        """The trajectory's means (H+1, D), covs, costs (H+1,) and total_grad (P,) (None without grad); program a
        TrigCostProgram or None (then `cost.expected` is called on each state in Python). None: refused."""
        D, P, H = self.D, self.P, int(horizon)
        grad = bool(grad)
        m0 = np.ascontiguousarray(m0, dtype=float)
        s0 = np.ascontiguousarray(s0, dtype=float)
        means, covs, costs = np.empty((H + 1, D)), np.empty((H + 1, D, D)), np.empty(H + 1)
        total = np.zeros(P) if grad else None
        noise = None if noise is None else np.ascontiguousarray(noise, dtype=float)
        noise_p = None if noise is None else _ptr(noise)
        self.repairs[0] = 0
        if self.linear and program is not None:
            rc = self.lib.tic_aug_trajectory(_ptr(self.spec), H, int(grad), _mode(), _ptr(self.pol), _ptr(self.gp),
                                             noise_p, _ptr(program.addresses), _ptr(m0), _ptr(s0), _ptr(means),
                                             _ptr(covs), _ptr(costs), None if total is None else _ptr(total),
                                             _ptr(self.repairs))
            return (means, covs, costs, total) if self._accepted(rc) else None
        lib, spec, ws, mode = self.lib, _ptr(self.spec), _ptr(self.ws[grad]), _mode()
        Pn = self.Pn
        means[0], covs[0] = m0, s0
        dm, ds = (np.zeros((D, P)), np.zeros((D, D, P))) if grad else (None, None)
        value = np.zeros(1)
        cgrad = np.zeros(P) if grad else None
        m_p, s_p = np.empty(Pn), np.empty((Pn, Pn))
        given = np.zeros(12, dtype=np.int64)
        x = slice(0, D)
        for t in range(H + 1):
            m, s = means[t], covs[t]
            rc = lib.tic_aug_begin(spec, int(grad), ws, None if program is None else _ptr(program.addresses),
                                   _ptr(m), _ptr(s), None if dm is None else _ptr(dm), None if ds is None else _ptr(ds),
                                   _ptr(value), None if cgrad is None else _ptr(cgrad), _ptr(m_p), _ptr(s_p),
                                   None, None)
            if rc != 0:
                return None
            if program is not None:
                costs[t] = value[0]
            else:
                c = cost.expected(m, s)
                costs[t] = c.value
                if grad:
                    total += c.d_m @ dm[x] + (c.d_s.reshape(1, D * D) @ ds.reshape(D * D, P))[0]
            if t == H:
                break
            keep = None
            if not self.linear:
                pm = self.policy.moments(m_p, s_p)
                keep = [np.ascontiguousarray(getattr(pm, k), dtype=float) for k in (
                    "M", "S", "C", "dM_dm", "dM_ds", "dS_dm", "dS_ds", "dC_dm", "dC_ds", "dM_dp", "dS_dp", "dC_dp")]
                given[:] = [a.ctypes.data for a in keep]
            dm1, ds1 = (np.empty((D, P)), np.empty((D, D, P))) if grad else (None, None)
            rc = lib.tic_aug_finish(spec, int(grad), mode, ws, _ptr(self.pol), _ptr(given), _ptr(self.gp), noise_p,
                                    _ptr(means[t + 1]), _ptr(covs[t + 1]), None if dm1 is None else _ptr(dm1),
                                    None if ds1 is None else _ptr(ds1), _ptr(self.repairs))
            del keep
            if rc == -1:
                raise MemoryError("native tic_aug_finish could not allocate its scratch memory")
            if rc != 0:
                return None
            dm, ds = dm1, ds1
        if program is not None and grad:
            total += cgrad
        self.model.n_psd_repairs_ += int(self.repairs[0])
        return means, covs, costs, total

    def _accepted(self, rc: int) -> bool:
        if rc == -1:
            raise MemoryError("native tic_aug_trajectory could not allocate its scratch memory")
        if rc != 0:
            return False
        self.model.n_psd_repairs_ += int(self.repairs[0])
        return True
