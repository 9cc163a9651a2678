"""Policies u = pi(x; theta), squashed to the actuator bounds, moment-matched at Gaussian states.

Two parameterisations of the pre-squash output u~ (F values):
  * LinearPolicy: u~ = A x_n + b, the paper's eq. (4) (Falco et al. 2018), theta = {A, b};
  * RBFPolicy:    u~_f = sum_i beta_if exp(-1/2 (x_n - c_i)^T L^-1 (x_n - c_i)), L = diag(l^2), the
    "more complex policy" the paper leaves for future work; it is the RBF network of PILCO
    (Deisenroth & Rasmussen 2011, sec. 3; TPAMI 2015 sec. 5.3.2 "nonlinear controller"),
    parameterised here directly by the weights beta instead of pseudo-targets.
Both see the normalised state x_n = (x - state_offset) / state_scale and are squashed to the
bounds, mid = (upper + lower) / 2, half = (upper - lower) / 2, by one of (`Squashing`):

    GSAT (default): u = mid + half * (9 sin(u~) + sin(3 u~)) / 8     PILCO's gSat (util/gSat.m, TPAMI
                    2015 sec. 5.3.3: the third-order Fourier approximation of a hard saturation);
    SINE:           u = mid + half * sin(u~)                          the plain sine, PILCO's gSin
                    (TPAMI 2015 eq. (27)) applied directly, which this package used before issue 12.

gSat is computed as PILCO does it: the pre-squash output is stacked with three times itself,
(u~, 3 u~) (a linear map, exact), the sine of that Gaussian vector is moment-matched exactly
(gSin), and the result is mixed with the weights (9/8, 1/8) (linear again).

Moment matching for x ~ N(m, s) returns E[u], cov[u] and the plain covariance cov[x, u] (the same
convention as tic_pilco.gp: C is a covariance, not PILCO's s^-1 cov), with all derivatives with
respect to m, s (full partials, see gaussian_block) and theta. For the linear policy the pre-squash
moments are exact; for the RBF policy they are exact too (Gaussian integrals, TPAMI 2015 eqs.
(20)-(23) with a noise-free GP). The sine step treats u~ as Gaussian with those moments: exact for
the linear policy (u~ is Gaussian), PILCO's moment-matching approximation for the RBF policy. Its
cross-covariance uses Stein's lemma cov[x, sin u~] = cov[x, u~] E[cos u~], exact when x and u~ are
jointly Gaussian (always for the linear policy).

Derivative layout (identical to GPDynamicsModel.predict_moments): output indices first, then
input indices: dM_dm (F, D), dM_ds (F, D, D), dS_dm (F, F, D), dS_ds (F, F, D, D), dC_dm (D, F, D),
dC_ds (D, F, D, D), dM_dp (F, P), dS_dp (F, F, P), dC_dp (D, F, P).

theta is flattened compatibly with tic_msgs/PolicyParameters:
  linear: [A row-major (F x D), b (F)];  rbf: [centres row-major (n x D), log lengthscales (D),
  weights row-major (n x F)].
Pure numpy, no rclpy.
"""

from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from tic_pilco.gaussian_block import GaussianBlock, cho_solve, cholesky


class Squashing(enum.StrEnum):
    """How a policy maps its pre-squash output u~ into the action bounds (module docstring)."""

    GSAT = "gsat"    # PILCO's gSat: mid + half (9 sin u~ + sin 3u~) / 8
    SINE = "sine"    # mid + half sin u~


class PolicyKind(enum.StrEnum):
    """Policy types; values equal the tic_msgs/PolicyParameters TYPE_* constants."""

    LINEAR = "linear"
    RBF = "rbf"
    RANDOM = "random"
    SCHEDULE = "schedule"


@dataclass(frozen=True)
class PolicyMoments:
    """Moments of u = pi(x) for x ~ N(m, s) and their derivatives (layout in the module docstring)."""

    M: np.ndarray
    S: np.ndarray
    C: np.ndarray
    dM_dm: np.ndarray
    dM_ds: np.ndarray
    dS_dm: np.ndarray
    dS_ds: np.ndarray
    dC_dm: np.ndarray
    dC_ds: np.ndarray
    dM_dp: np.ndarray
    dS_dp: np.ndarray
    dC_dp: np.ndarray


@dataclass
class _PreSquash:
    """Moments of u~ (before the sine): M (F,), S (F, F), V = cov[x_n, u~] (D, F), and derivatives
    as dicts keyed 'm' (..., D), 's' (..., D, D), 'p' (..., P) with respect to the normalised input."""

    M: np.ndarray
    S: np.ndarray
    V: np.ndarray
    dM: dict
    dS: dict
    dV: dict


def _as_vector(value, length: int, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.size == 1 and length > 1:
        array = np.full(length, float(array[0]))
    if array.shape != (length,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be {length} finite numbers, got {value!r}")
    return array


class Policy(ABC):
    """Common part: bounds, state normalisation, sine squashing, the theta vector."""

    kind: PolicyKind

    def __init__(self, state_dim: int, action_dim: int, action_lower, action_upper,
                 state_offset=0.0, state_scale=1.0, squashing=Squashing.GSAT):
        try:
            self.squashing = Squashing(squashing)
        except ValueError:
            raise ValueError(f"squashing must be one of {[k.value for k in Squashing]}, got {squashing!r}") from None
        if int(state_dim) < 1 or int(action_dim) < 1:
            raise ValueError(f"state_dim and action_dim must be >= 1, got {state_dim}, {action_dim}")
        self.state_dim = int(state_dim)
        self.action_dim = int(action_dim)
        self.action_lower = _as_vector(action_lower, self.action_dim, "action_lower")
        self.action_upper = _as_vector(action_upper, self.action_dim, "action_upper")
        if np.any(self.action_upper <= self.action_lower):
            raise ValueError(f"action_upper {self.action_upper} must exceed action_lower {self.action_lower} "
                             "in every dimension")
        self.state_offset = _as_vector(state_offset, self.state_dim, "state_offset")
        self.state_scale = _as_vector(state_scale, self.state_dim, "state_scale")
        if np.any(self.state_scale <= 0):
            raise ValueError(f"state_scale must be positive, got {self.state_scale}")

    # --- parameters -------------------------------------------------------------------------
    @property
    @abstractmethod
    def n_params(self) -> int: ...

    @abstractmethod
    def get_theta(self) -> np.ndarray: ...

    @abstractmethod
    def _set_theta(self, theta: np.ndarray) -> None: ...

    def set_theta(self, theta) -> Policy:
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.shape != (self.n_params,):
            raise ValueError(f"{type(self).__name__} needs theta of length {self.n_params}, got {theta.shape}")
        if not np.all(np.isfinite(theta)):
            raise ValueError("theta contains non-finite values; refusing to install it")
        self._set_theta(theta.copy())
        return self

    @abstractmethod
    def randomize(self, rng: np.random.Generator) -> Policy:
        """Random parameters for the first policy of a trial (paper sec. V, following [23])."""

    # --- evaluation --------------------------------------------------------------------------
    def _normalise(self, x):
        return (np.asarray(x, dtype=float) - self.state_offset) / self.state_scale

    @abstractmethod
    def _pre_squash_point(self, x_n: np.ndarray) -> np.ndarray: ...

    @abstractmethod
    def _pre_squash_moments(self, m_n: np.ndarray, s_n: np.ndarray) -> _PreSquash: ...

    def __call__(self, x) -> np.ndarray:
        """The deterministic action for one state x (D,) or a batch (N, D)."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != self.state_dim:
            raise ValueError(f"state must have {self.state_dim} entries, got shape {x.shape}")
        u_tilde = self._pre_squash_point(self._normalise(x))
        mid = 0.5 * (self.action_upper + self.action_lower)
        half = 0.5 * (self.action_upper - self.action_lower)
        if self.squashing is Squashing.GSAT:
            return mid + half * (9.0 * np.sin(u_tilde) + np.sin(3.0 * u_tilde)) / 8.0
        return mid + half * np.sin(u_tilde)

    def moments(self, m, s) -> PolicyMoments:
        """Moments of u for x ~ N(m, s), with derivatives (module docstring)."""
        m = np.asarray(m, dtype=float)
        s = np.asarray(s, dtype=float)
        D = self.state_dim
        if m.shape != (D,) or s.shape != (D, D):
            raise ValueError(f"policy input must be m ({D},), s ({D},{D}); got {m.shape}, {s.shape}")
        sc = self.state_scale
        pre = self._pre_squash_moments((m - self.state_offset) / sc, s / np.outer(sc, sc))
        if self.squashing is Squashing.GSAT:
            out = _gsat(pre, self.action_lower, self.action_upper)
        else:
            out = _squash(pre, self.action_lower, self.action_upper)
        # Back from the normalised input x_n = (x - o) / sc: d/dm = d/dm_n / sc,
        # d/ds_kl = d/ds_n_kl / (sc_k sc_l), and cov[x, u] = sc * cov[x_n, u] row-wise.
        inv_m = 1.0 / sc
        inv_s = 1.0 / np.outer(sc, sc)
        row = sc[:, None]
        return PolicyMoments(
            M=out["M"], S=out["S"], C=row * out["C"],
            dM_dm=out["dM"]["m"] * inv_m, dM_ds=out["dM"]["s"] * inv_s,
            dS_dm=out["dS"]["m"] * inv_m, dS_ds=out["dS"]["s"] * inv_s,
            dC_dm=row[:, :, None] * out["dC"]["m"] * inv_m,
            dC_ds=row[:, :, None, None] * out["dC"]["s"] * inv_s,
            dM_dp=out["dM"]["p"], dS_dp=out["dS"]["p"], dC_dp=row[:, :, None] * out["dC"]["p"])

    # --- messages ----------------------------------------------------------------------------
    def to_fields(self) -> dict:
        """The fields of tic_msgs/PolicyParameters (plain Python types) for this policy.

        The message has no squashing field and policy_from_fields builds gSat policies, so a policy
        with another squashing is refused here rather than executed with the wrong one.
        """
        if self.squashing is not Squashing.GSAT:
            raise ValueError(f"a {self.squashing.value}-squashed policy cannot be sent as tic_msgs/PolicyParameters "
                             "(no squashing field; executors rebuild gSat policies); use squashing='gsat'")
        return {"policy_type": self.kind.value, "state_dim": self.state_dim, "action_dim": self.action_dim,
                "theta": self.get_theta().tolist(), "action_lower": self.action_lower.tolist(),
                "action_upper": self.action_upper.tolist(), "state_offset": self.state_offset.tolist(),
                "state_scale": self.state_scale.tolist(), "state_names": [], "seed": 0}


def _squash(pre: _PreSquash, lower: np.ndarray, upper: np.ndarray) -> dict:
    """u = mid + half sin(u~) for u~ ~ N(M, S) (TPAMI 2015 eq. (27)), with the chain rule.

    Exact Gaussian identities: E[sin a] = exp(-S_aa/2) sin M_a and
    E[sin a sin b] = 1/2 [P_ab cos(M_a - M_b) - R_ab cos(M_a + M_b)],
    P_ab = exp(-(S_aa + S_bb - 2 S_ab)/2), R_ab = exp(-(S_aa + S_bb + 2 S_ab)/2).
    Cross-covariance by Stein's lemma: cov[x, u_b] = V[:, b] half_b exp(-S_bb/2) cos M_b.
    """
    M, S, V = pre.M, pre.S, pre.V
    F = M.shape[0]
    mid = 0.5 * (upper + lower)
    half = 0.5 * (upper - lower)
    var = np.diag(S)
    damp = np.exp(-0.5 * var)
    sin_m, cos_m = np.sin(M), np.cos(M)
    mean_sin = damp * sin_m                                            # E[sin u~]
    Mu = mid + half * mean_sin

    eye = np.eye(F)
    # dMu/dM (F, F) and dMu/dS (F, F, F): only the diagonal entry S_aa enters output a.
    dMu_dM = np.diag(half * damp * cos_m)
    dMu_dS = np.zeros((F, F, F))
    dMu_dS[np.arange(F), np.arange(F), np.arange(F)] = -0.5 * half * mean_sin

    diff = M[:, None] - M[None, :]
    summ = M[:, None] + M[None, :]
    vsum = var[:, None] + var[None, :]
    P = np.exp(-0.5 * (vsum - 2.0 * S))
    R = np.exp(-0.5 * (vsum + 2.0 * S))
    second = 0.5 * (P * np.cos(diff) - R * np.cos(summ))              # E[sin a sin b]
    hh = np.outer(half, half)
    Su = hh * (second - np.outer(mean_sin, mean_sin))

    # d second_ab / dM_k and / dS_kl, built from the three scalar dependences (M_a, M_b), S_aa, S_bb, S_ab.
    d_second_dMa = 0.5 * (-P * np.sin(diff) + R * np.sin(summ))       # partial wrt M_a
    d_second_dMb = 0.5 * (P * np.sin(diff) + R * np.sin(summ))        # partial wrt M_b
    d_second_dvar = 0.5 * (-0.5 * P * np.cos(diff) + 0.5 * R * np.cos(summ))   # wrt S_aa (= wrt S_bb)
    d_second_dSab = 0.5 * (P * np.cos(diff) + R * np.cos(summ))
    dmean_sin_dM = damp * cos_m
    dmean_sin_dvar = -0.5 * mean_sin
    dSu_dM = np.zeros((F, F, F))
    dSu_dS = np.zeros((F, F, F, F))
    # entry (a, b) depends on M_a, M_b, S_aa, S_bb, S_ab; the a = b duplicates hit the same element in
    # different statements, and within one statement every (a, b) indexes a distinct element, so a
    # fancy-indexed += adds exactly what np.add.at would (at a fraction of its per-call cost)
    ai, bi = (idx.ravel() for idx in np.meshgrid(np.arange(F), np.arange(F), indexing="ij"))
    dSu_dM[ai, bi, ai] += (d_second_dMa - np.outer(dmean_sin_dM, mean_sin)).ravel()
    dSu_dM[ai, bi, bi] += (d_second_dMb - np.outer(mean_sin, dmean_sin_dM)).ravel()
    dSu_dS[ai, bi, ai, ai] += (d_second_dvar - np.outer(dmean_sin_dvar, mean_sin)).ravel()
    dSu_dS[ai, bi, bi, bi] += (d_second_dvar - np.outer(mean_sin, dmean_sin_dvar)).ravel()
    dSu_dS[ai, bi, ai, bi] += d_second_dSab.ravel()
    dSu_dM *= hh[:, :, None]
    dSu_dS *= hh[:, :, None, None]

    factor = half * damp * cos_m                                       # E[d u_b / d u~_b]
    Cu = V * factor[None, :]
    dfactor_dM = -half * damp * sin_m
    dfactor_dvar = -0.5 * factor

    def chain(d_dM, d_dS, key):
        """Total derivative of an output with partials d_dM (..., F) and d_dS (..., F, F)."""
        dm_key, ds_key = pre.dM[key], pre.dS[key]
        F2 = F * F
        return ((d_dM.reshape(-1, F) @ dm_key.reshape(F, -1)).reshape(d_dM.shape[:-1] + dm_key.shape[1:])
                + (d_dS.reshape(-1, F2) @ ds_key.reshape(F2, -1)).reshape(d_dS.shape[:-2] + ds_key.shape[2:]))

    out = {"M": Mu, "S": Su, "C": Cu, "dM": {}, "dS": {}, "dC": {}}
    for key in ("m", "s", "p"):
        out["dM"][key] = chain(dMu_dM, dMu_dS, key)
        out["dS"][key] = chain(dSu_dM, dSu_dS, key)
        # d factor_b = dfactor_dM_b dM_b + dfactor_dvar_b dS_bb
        dM_key, dS_key = pre.dM[key], pre.dS[key]
        d_factor = (dfactor_dM.reshape((F,) + (1,) * (dM_key.ndim - 1)) * dM_key
                    + dfactor_dvar.reshape((F,) + (1,) * (dM_key.ndim - 1)) * dS_key[eye.astype(bool)])
        extra = (1,) * (dM_key.ndim - 1)
        out["dC"][key] = (pre.dV[key] * factor.reshape((1, F) + extra)
                          + V.reshape(V.shape + extra) * d_factor[None])
    return out


def _linear_map(T: np.ndarray, M, S, C, dM: dict, dS: dict, dC: dict) -> dict:
    """Moments of y = T a (T (K, F)) from those of a: mean, covariance, cross-covariance (D, F) and their
    derivative dicts (same keys); exact, as the map is linear."""
    K, F = T.shape

    def first(d):
        return (T @ d.reshape(F, -1)).reshape((K,) + d.shape[1:])

    def second(d):                                   # T d T^T over the first two axes
        inner = (T @ d.reshape(F, -1)).reshape(K, F, -1)
        return (T @ inner).reshape((K, K) + d.shape[2:])

    def cross(d):                                    # d (D, F, ...) -> (D, K, ...)
        return (T @ d.reshape(d.shape[0], F, -1)).reshape((d.shape[0], K) + d.shape[2:])

    return {"M": T @ M, "S": T @ S @ T.T, "C": C @ T.T,
            "dM": {k: first(d) for k, d in dM.items()},
            "dS": {k: second(d) for k, d in dS.items()}, "dC": {k: cross(d) for k, d in dC.items()}}


def _gsat(pre: _PreSquash, lower: np.ndarray, upper: np.ndarray) -> dict:
    """u = mid + half (9 sin u~ + sin 3u~) / 8 (PILCO's gSat) for u~ ~ N(M, S), with the chain rule.

    As gSat.m: a = (u~, 3 u~) is Gaussian (linear map), E/cov of sin(a) are exact (_squash with
    mid 0, half 1), and u = mid + half K sin(a), K = [9/8 I, 1/8 I], is linear in sin(a).
    """
    F = pre.M.shape[0]
    eye = np.eye(F)
    a = _linear_map(np.vstack([eye, 3.0 * eye]), pre.M, pre.S, pre.V, pre.dM, pre.dS, pre.dV)
    s = _squash(_PreSquash(a["M"], a["S"], a["C"], a["dM"], a["dS"], a["dC"]), -np.ones(2 * F), np.ones(2 * F))
    K = np.hstack([9.0 / 8.0 * eye, 1.0 / 8.0 * eye]) * (0.5 * (upper - lower))[:, None]
    out = _linear_map(K, s["M"], s["S"], s["C"], s["dM"], s["dS"], s["dC"])
    out["M"] = out["M"] + 0.5 * (upper + lower)
    return out


class LinearPolicy(Policy):
    """u = squash(A x_n + b): the paper's linear policy eq. (4), squashed to the bounds (gSat by default)."""

    kind = PolicyKind.LINEAR

    def __init__(self, state_dim, action_dim, action_lower, action_upper, A=None, b=None,
                 state_offset=0.0, state_scale=1.0, squashing=Squashing.GSAT):
        super().__init__(state_dim, action_dim, action_lower, action_upper, state_offset, state_scale, squashing)
        self.A = np.zeros((self.action_dim, self.state_dim)) if A is None else np.array(A, dtype=float)
        self.b = np.zeros(self.action_dim) if b is None else np.array(b, dtype=float).reshape(-1)
        self.set_theta(np.concatenate([self.A.reshape(-1), self.b]))

    @property
    def n_params(self) -> int:
        return self.action_dim * self.state_dim + self.action_dim

    def get_theta(self) -> np.ndarray:
        return np.concatenate([self.A.reshape(-1), self.b])

    def _set_theta(self, theta):
        F, D = self.action_dim, self.state_dim
        self.A = theta[:F * D].reshape(F, D)
        self.b = theta[F * D:]

    def randomize(self, rng, weight_scale: float = 0.1) -> LinearPolicy:
        """A, b ~ N(0, weight_scale^2): small random gains around the middle of the bounds."""
        return self.set_theta(weight_scale * rng.standard_normal(self.n_params))

    def _pre_squash_point(self, x_n):
        return x_n @ self.A.T + self.b

    def _pre_squash_moments(self, m, s) -> _PreSquash:
        A, F, D = self.A, self.action_dim, self.state_dim
        eyeF = np.eye(F)
        # u~ = A x + b: mean A m + b, covariance A s A^T, cov[x, u~] = s A^T (exact).
        M = A @ m + self.b
        S = A @ s @ A.T
        V = s @ A.T
        sAT = s @ A.T
        dM_dA = np.einsum("fk,l->fkl", eyeF, m)                           # dM_f/dA_kl = d_fk m_l
        dS_dA = (np.einsum("fk,lg->fgkl", eyeF, sAT) + np.einsum("gk,fl->fgkl", eyeF, A @ s))
        dV_dA = np.einsum("fk,al->afkl", eyeF, s)                         # dV_af/dA_kl = d_fk s_al
        dM = {"m": A.copy(), "s": np.zeros((F, D, D)),
              "p": np.concatenate([dM_dA.reshape(F, F * D), eyeF], axis=1)}
        dS = {"m": np.zeros((F, F, D)), "s": np.einsum("fa,gb->fgab", A, A),
              "p": np.concatenate([dS_dA.reshape(F, F, F * D), np.zeros((F, F, F))], axis=2)}
        dV = {"m": np.zeros((D, F, D)), "s": np.einsum("ac,fd->afcd", np.eye(D), A),
              "p": np.concatenate([dV_dA.reshape(D, F, F * D), np.zeros((D, F, F))], axis=2)}
        return _PreSquash(M, S, V, dM, dS, dV)


class RBFPolicy(Policy):
    """u = squash(sum_i beta_i k(x_n, c_i)): PILCO's RBF network with shared lengthscales (gSat by default)."""

    kind = PolicyKind.RBF

    def __init__(self, state_dim, action_dim, action_lower, action_upper, n_basis: int = 10,
                 centres=None, log_lengthscales=None, weights=None, state_offset=0.0, state_scale=1.0,
                 squashing=Squashing.GSAT):
        super().__init__(state_dim, action_dim, action_lower, action_upper, state_offset, state_scale, squashing)
        if int(n_basis) < 1:
            raise ValueError(f"n_basis must be >= 1, got {n_basis}")
        self.n_basis = int(n_basis)
        n, D, F = self.n_basis, self.state_dim, self.action_dim
        centres = np.zeros((n, D)) if centres is None else np.asarray(centres, dtype=float)
        log_l = np.zeros(D) if log_lengthscales is None else np.asarray(log_lengthscales, dtype=float)
        weights = np.zeros((n, F)) if weights is None else np.asarray(weights, dtype=float)
        self.set_theta(np.concatenate([centres.reshape(-1), log_l.reshape(-1), weights.reshape(-1)]))

    @property
    def n_params(self) -> int:
        return self.n_basis * (self.state_dim + self.action_dim) + self.state_dim

    def get_theta(self):
        return np.concatenate([self.centres.reshape(-1), self.log_lengthscales, self.weights.reshape(-1)])

    def _set_theta(self, theta):
        n, D, F = self.n_basis, self.state_dim, self.action_dim
        self.centres = theta[:n * D].reshape(n, D)
        self.log_lengthscales = theta[n * D:n * D + D]
        self.weights = theta[n * D + D:].reshape(n, F)

    def randomize(self, rng, centre_mean=None, centre_cov=None, log_lengthscale=0.0,
                  weight_scale: float = 0.1) -> RBFPolicy:
        """Centres drawn from N(centre_mean, centre_cov) (raw state units, typically the initial state
        distribution, as PILCO does), lengthscales exp(log_lengthscale) (scalar or (D,)) in normalised units, weights
        ~ N(0, weight_scale^2) so the first actions stay near the middle of the bounds."""
        n, D, F = self.n_basis, self.state_dim, self.action_dim
        mean = self.state_offset if centre_mean is None else _as_vector(centre_mean, D, "centre_mean")
        cov = np.diag(self.state_scale ** 2) if centre_cov is None else np.asarray(centre_cov, dtype=float)
        raw = rng.multivariate_normal(mean, cov, size=n)
        centres = (raw - self.state_offset) / self.state_scale
        theta = np.concatenate([centres.reshape(-1), _as_vector(log_lengthscale, D, "log_lengthscale"),
                                weight_scale * rng.standard_normal(n * F)])
        return self.set_theta(theta)

    def _pre_squash_point(self, x_n):
        lam = np.exp(2.0 * self.log_lengthscales)
        diff = x_n[..., None, :] - self.centres                         # (..., n, D)
        k = np.exp(-0.5 * np.sum(diff ** 2 / lam, axis=-1))
        return k @ self.weights

    def _pre_squash_moments(self, m, s) -> _PreSquash:
        c, beta = self.centres, self.weights
        n, D = c.shape
        F = beta.shape[1]
        lam = np.exp(2.0 * self.log_lengthscales)

        # --- mean: M_f = sum_i beta_if G_i (TPAMI 2015 eq. (20)-(21)) ---
        g1 = GaussianBlock.evaluate(m, s, c, lam)
        G, A, Qi = g1.value, g1.a, g1.q_inv
        BG = beta * G[:, None]                                          # beta_if G_i
        M = beta.T @ G
        dM_dm = -BG.T @ A                                               # (F, D)
        dM_ds = 0.5 * (np.einsum("if,id,ie->fde", BG, A, A) - BG.sum(0)[:, None, None] * Qi[None])
        dM_dc = np.einsum("if,id->fid", BG, A)                          # (F, n, D)
        dM_dlogl = beta.T @ g1.d_log_width()                            # (F, D)
        dM_dbeta = np.einsum("fg,i->fig", np.eye(F), G)                 # (F, n, F)

        # --- cross-covariance: V[:, f] = cov[x, u~_f] = s dM_f/dm (Stein's lemma, exact here) ---
        gvec = dM_dm                                                    # g_f = dM_f/dm, (F, D)
        BA = BG.T @ A                                                   # sum_i BG_if a_i, (F, D)
        dg_dm = 2.0 * dM_ds                                             # d^2 M/dm^2 = 2 dM/ds (heat eq.)
        dg_ds = (np.einsum("jk,fl->fjkl", Qi, BA) - 0.5 * np.einsum("if,ij,ik,il->fjkl", BG, A, A, A)
                 + 0.5 * np.einsum("fj,kl->fjkl", BA, Qi))
        dg_dc = -np.einsum("if,ij,id->fjid", BG, A, A) + np.einsum("if,jd->fjid", BG, Qi)
        dqi = np.diag(Qi)
        dg_dlam = (np.einsum("if,jd,id->fjd", BG, Qi, A)
                   - 0.5 * np.einsum("if,ij,id->fjd", BG, A, (1.0 / lam)[None, :] - dqi[None, :] + A ** 2))
        dg_dlogl = dg_dlam * (2.0 * lam)[None, None, :]
        dg_dbeta = -np.einsum("fg,ij->fjig", np.eye(F), G[:, None] * A)  # (F, D, n, F)
        V = s @ gvec.T                                                  # (D, F)
        dV_dm = np.einsum("ab,fbk->afk", s, dg_dm)
        dV_ds = np.einsum("ak,fl->afkl", np.eye(D), gvec) + np.einsum("ab,fbkl->afkl", s, dg_ds)
        dg_dp = np.concatenate([dg_dc.reshape(F, D, n * D), dg_dlogl, dg_dbeta.reshape(F, D, n * F)], axis=2)
        dV_dp = np.einsum("ab,fbp->afp", s, dg_dp)

        # --- second moment: E[u~_f u~_g] = beta_f^T Qm beta_g, Qm_ij = E[k_i(x) k_j(x)]
        #     = kappa_ij G(m, s; (c_i + c_j)/2, L/2), kappa_ij = exp(-(c_i - c_j)^T L^-1 (c_i - c_j) / 4)
        #     (product of two Gaussians; TPAMI 2015 eq. (22)-(23)). ---
        cbar = 0.5 * (c[:, None, :] + c[None, :, :])                    # (n, n, D)
        dc = c[:, None, :] - c[None, :, :]
        kappa = np.exp(-0.25 * np.sum(dc ** 2 / lam, axis=2))
        g2 = GaussianBlock.evaluate(m, s, cbar.reshape(n * n, D), 0.5 * lam)
        Qm = kappa * g2.value.reshape(n, n)
        A2 = g2.a.reshape(n, n, D)
        Q2i = g2.q_inv
        E2 = beta.T @ Qm @ beta
        S = E2 - np.outer(M, M)
        S = 0.5 * (S + S.T)
        W = np.einsum("if,jg,ij->fgij", beta, beta, Qm)                 # beta_if beta_jg Qm_ij
        dE2_dm = -np.einsum("fgij,ijd->fgd", W, A2)
        dE2_ds = 0.5 * (np.einsum("fgij,ijk,ijl->fgkl", W, A2, A2) - E2[:, :, None, None] * Q2i[None, None])
        X = Qm[:, :, None] * (0.5 * A2 - 0.5 * dc / lam)                # dQm_kj/dc_k, (n, n, D)
        dE2_dc = (np.einsum("kjd,kf,jg->fgkd", X, beta, beta) + np.einsum("kjd,kg,jf->fgkd", X, beta, beta))
        dG2_dlogl = g2.d_log_width().reshape(n, n, D)
        dQm_dlogl = kappa[:, :, None] * dG2_dlogl + Qm[:, :, None] * (0.5 * dc ** 2 / lam)
        dE2_dlogl = np.einsum("if,jg,ijd->fgd", beta, beta, dQm_dlogl)
        Qb = Qm @ beta                                                  # (n, F)
        eyeF = np.eye(F)
        dE2_dbeta = np.einsum("fh,kg->fgkh", eyeF, Qb) + np.einsum("gh,kf->fgkh", eyeF, Qb)
        dE2_dp = np.concatenate([dE2_dc.reshape(F, F, n * D), dE2_dlogl, dE2_dbeta.reshape(F, F, n * F)],
                                axis=2)
        dM_dp = np.concatenate([dM_dc.reshape(F, n * D), dM_dlogl, dM_dbeta.reshape(F, n * F)], axis=1)

        def d_cov(dE2, dMk):
            """d(E2 - M M^T) given dE2 (F, F, ...) and dM (F, ...)."""
            return dE2 - np.einsum("f...,g->fg...", dMk, M) - np.einsum("f,g...->fg...", M, dMk)

        dM = {"m": dM_dm, "s": dM_ds, "p": dM_dp}
        dS = {"m": d_cov(dE2_dm, dM_dm), "s": d_cov(dE2_ds, dM_ds), "p": d_cov(dE2_dp, dM_dp)}
        dV = {"m": dV_dm, "s": dV_ds, "p": dV_dp}
        return _PreSquash(M, S, V, dM, dS, dV)


class PseudoTargetRBFPolicy(RBFPolicy):
    """PILCO's "mean of a GP" policy (control/congp.m): the RBF network parameterised by pseudo-targets.

    u~(x) = k(x, c) beta with beta = (K + sn^2 I)^-1 t, K_ij = k(c_i, c_j) = exp(-1/2 (c_i - c_j)^T L^-1 (c_i - c_j)):
    the posterior mean of a GP with signal variance 1 and noise std sn = 0.01 (congp fixes both) on
    the pseudo-inputs c_i (the centres) with pseudo-targets t_i (TPAMI 2015 sec. 5.3.2). It is the
    same function class as RBFPolicy, but theta = [centres (n x D), log lengthscales (D), targets
    (n x F)]: a target moves the policy's output near its own centre, whatever the others do, so the
    optimisation is well conditioned even when the centres are clustered (as at the start, where
    they are drawn from the initial state distribution). The moments are RBFPolicy's with the weights
    beta; their theta-derivatives are chained through beta(c, l, t):
        dbeta = A^-1 (dt - dA beta),  A = K + sn^2 I,
        dK_ij/dc_kd = -K_ij (c_id - c_jd) / l_d^2 (delta_ik - delta_jk),  dK_ij/dlog l_d = K_ij (c_id - c_jd)^2 / l_d^2.
    to_fields() sends the equivalent plain RBF theta [centres, log lengthscales, beta], so an
    executor rebuilds the identical function with policy_from_fields.
    """

    NOISE_STD = 0.01    # congp: policy.hyp(end) = log(0.01)

    def get_theta(self):
        return np.concatenate([self.centres.reshape(-1), self.log_lengthscales, self.targets.reshape(-1)])

    def _set_theta(self, theta):
        n, D, F = self.n_basis, self.state_dim, self.action_dim
        self.centres = theta[:n * D].reshape(n, D)
        self.log_lengthscales = theta[n * D:n * D + D]
        self.targets = theta[n * D + D:].reshape(n, F)
        lam = np.exp(2.0 * self.log_lengthscales)
        dc = self.centres[:, None, :] - self.centres[None, :, :]
        self._K = np.exp(-0.5 * np.sum(dc ** 2 / lam, axis=2))
        # A = K + sn^2 I is positive definite (the noise term bounds its smallest eigenvalue by sn^2).
        self._A_chol = cholesky(self._K + self.NOISE_STD ** 2 * np.eye(n), "pseudo-target matrix K + sn^2 I")
        self.weights = cho_solve(self._A_chol, self.targets)             # beta = A^-1 t

    def _weights_jacobian(self) -> np.ndarray:
        """d theta_RBF / d theta (P, P): theta_RBF = [centres, log l, beta(centres, log l, targets)]."""
        n, D, F = self.n_basis, self.state_dim, self.action_dim
        c, K, beta, chol = self.centres, self._K, self.weights, self._A_chol
        lam = np.exp(2.0 * self.log_lengthscales)
        delta = (c[:, None, :] - c[None, :, :]) / lam                    # (n, n, D): (c_i - c_j) / l^2
        # (dA/dc_kd beta)_i = -delta_ik sum_j K_kj delta_kjd beta_j + K_ik delta_ikd beta_k
        first = np.einsum("kj,kjd,jf->kdf", K, delta, beta)              # (n_k, D, F)
        v_c = np.einsum("ik,ikd,kf->ikdf", K, delta, beta)               # (n_i, n_k, D, F)
        v_c[np.arange(n), np.arange(n)] -= first
        # dbeta = -A^-1 (dA beta), by Cholesky solves: (n_a, n_k, D, F) -> (n, F, n, D)
        dbeta_dc = -cho_solve(chol, v_c.reshape(n, -1)).reshape(n, n, D, F).transpose(0, 3, 1, 2)
        d2 = (c[:, None, :] - c[None, :, :]) ** 2 / lam                  # (n, n, D)
        v_l = np.einsum("ij,ijd,jf->idf", K, d2, beta)                   # (n, D, F)
        dbeta_dl = -cho_solve(chol, v_l.reshape(n, -1)).reshape(n, D, F).transpose(0, 2, 1)   # (n, F, D)
        # dbeta/dt = A^-1 itself: this block of the Jacobian is the inverse, so it is formed here.
        dbeta_dt = np.einsum("ai,fg->afig", cho_solve(chol, np.eye(n)), np.eye(F))            # (n, F, n, F)
        P = self.n_params
        J = np.eye(P)
        rows = slice(n * D + D, P)
        J[rows, :n * D] = dbeta_dc.reshape(n * F, n * D)
        J[rows, n * D:n * D + D] = dbeta_dl.reshape(n * F, D)
        J[rows, n * D + D:] = dbeta_dt.reshape(n * F, n * F)
        return J

    def moments(self, m, s) -> PolicyMoments:
        out = super().moments(m, s)                                       # derivatives w.r.t. [c, log l, beta]
        J = self._weights_jacobian()
        return PolicyMoments(M=out.M, S=out.S, C=out.C, dM_dm=out.dM_dm, dM_ds=out.dM_ds, dS_dm=out.dS_dm,
                             dS_ds=out.dS_ds, dC_dm=out.dC_dm, dC_ds=out.dC_ds, dM_dp=out.dM_dp @ J,
                             dS_dp=out.dS_dp @ J, dC_dp=out.dC_dp @ J)

    def randomize(self, rng, centre_mean=None, centre_cov=None, log_lengthscale=0.0,
                  target_scale: float = 0.1) -> PseudoTargetRBFPolicy:
        """settings_pendulum.m's start: centres from N(centre_mean, centre_cov), targets 0.1 N(0, 1)."""
        return super().randomize(rng, centre_mean, centre_cov, log_lengthscale, weight_scale=target_scale)

    def to_fields(self) -> dict:
        fields = super().to_fields()
        fields["theta"] = np.concatenate([self.centres.reshape(-1), self.log_lengthscales,
                                          self.weights.reshape(-1)]).tolist()
        return fields


class _ExecutedOnly:
    """Dimensions and action bounds of a policy that is only executed, never optimised (no moments)."""

    kind: PolicyKind

    def __init__(self, state_dim: int, action_dim: int, action_lower, action_upper):
        self.state_dim, self.action_dim = int(state_dim), int(action_dim)
        if self.state_dim < 1 or self.action_dim < 1:
            raise ValueError(f"state_dim and action_dim must be >= 1, got {state_dim}, {action_dim}")
        self.action_lower = _as_vector(action_lower, self.action_dim, "action_lower")
        self.action_upper = _as_vector(action_upper, self.action_dim, "action_upper")
        if np.any(self.action_upper <= self.action_lower):
            raise ValueError(f"action_upper {self.action_upper} must exceed action_lower {self.action_lower}")


class RandomActionPolicy(_ExecutedOnly):
    """Uniform random actions within the bounds (tic_msgs TYPE_RANDOM): a first rollout that explores.

    Not moment-matched: it is only ever executed, never optimised.
    """

    kind = PolicyKind.RANDOM

    def __init__(self, state_dim: int, action_dim: int, action_lower, action_upper, seed: int = 0):
        super().__init__(state_dim, action_dim, action_lower, action_upper)
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)

    def __call__(self, x) -> np.ndarray:
        return self._rng.uniform(self.action_lower, self.action_upper)


class SchedulePolicy(_ExecutedOnly):
    """An open-loop command sequence (tic_msgs TYPE_SCHEDULE): the k-th call returns row k, whatever x.

    theta = the commands (horizon x action_dim) flattened row-major; every entry inside
    [action_lower, action_upper] (the grasp bounds the executor's hand registered), since a schedule
    is sent as it is, without the squashing that keeps the other policies inside them. Only executed,
    never optimised: it is how the identification's excitation protocol (tic_sysid.excitation) runs
    through the graph's rollout executor, which calls its policy exactly once per control step from
    step 0, so a schedule runs a goal of exactly its own horizon (check_horizon).
    """

    kind = PolicyKind.SCHEDULE
    seed = 0

    def __init__(self, state_dim: int, action_dim: int, action_lower, action_upper, commands):
        super().__init__(state_dim, action_dim, action_lower, action_upper)
        commands = np.asarray(commands, dtype=float)
        if commands.ndim == 1:
            if commands.size % self.action_dim:
                raise ValueError(f"schedule theta has {commands.size} values, not a multiple of action_dim "
                                 f"{self.action_dim} (theta = the commands, horizon x action_dim, row-major)")
            commands = commands.reshape(-1, self.action_dim)
        if commands.ndim != 2 or commands.shape[1] != self.action_dim or len(commands) < 1:
            raise ValueError(f"schedule commands must be (horizon >= 1, {self.action_dim}), got shape {commands.shape}")
        if not np.all(np.isfinite(commands)):
            step = int(np.flatnonzero(~np.all(np.isfinite(commands), axis=1))[0])
            raise ValueError(f"schedule theta: step {step}'s command {commands[step].tolist()} is not finite")
        outside = (commands < self.action_lower) | (commands > self.action_upper)
        if np.any(outside):
            step, finger = (int(v) for v in np.argwhere(outside)[0])
            raise ValueError(f"schedule theta: step {step}'s command {commands[step].tolist()} (entry {finger}: "
                             f"{commands[step, finger]:.6g}) is outside action_lower {self.action_lower.tolist()} .. "
                             f"action_upper {self.action_upper.tolist()}; clip the schedule to the hand's grasp "
                             f"bounds ({int(outside.any(axis=1).sum())} of {len(commands)} steps are outside)")
        self.commands = commands.copy()
        self._next = 0

    @property
    def horizon(self) -> int:
        return len(self.commands)

    def check_horizon(self, horizon: int) -> None:
        """A goal's horizon must equal the schedule's length: one call per control step, row k at step k."""
        if int(horizon) != self.horizon:
            raise ValueError(f"a schedule policy of {self.horizon} steps cannot run a goal of horizon {horizon}: "
                             f"send horizon={self.horizon} (one step per row of theta), or a schedule of "
                             f"{horizon} rows")

    def __call__(self, x) -> np.ndarray:
        if self._next >= self.horizon:
            raise ValueError(f"the schedule's {self.horizon} steps are used up: it was called once more than "
                             "it has rows (one call per control step)")
        command = self.commands[self._next].copy()
        self._next += 1
        return command

    def to_fields(self) -> dict:
        return {"policy_type": self.kind.value, "state_dim": self.state_dim, "action_dim": self.action_dim,
                "theta": self.commands.reshape(-1).tolist(), "action_lower": self.action_lower.tolist(),
                "action_upper": self.action_upper.tolist(), "state_offset": [], "state_scale": [],
                "state_names": [], "seed": 0}


def check_horizon(policy, horizon: int) -> None:
    """ValueError when policy cannot run a goal of `horizon` steps (a schedule of another length)."""
    if isinstance(policy, SchedulePolicy):
        policy.check_horizon(horizon)


def policy_from_fields(fields: dict) -> Policy | RandomActionPolicy | SchedulePolicy:
    """Rebuild a policy from tic_msgs/PolicyParameters fields (a dict, e.g. from Policy.to_fields)."""
    try:
        kind = PolicyKind(fields["policy_type"])
    except ValueError:
        raise ValueError(f"policy_type {fields['policy_type']!r} is not one of "
                         f"{[k.value for k in PolicyKind]}") from None
    D, F = int(fields["state_dim"]), int(fields["action_dim"])
    lower, upper = fields["action_lower"], fields["action_upper"]
    if kind is PolicyKind.RANDOM:
        return RandomActionPolicy(D, F, lower, upper, seed=int(fields.get("seed", 0)))
    theta = np.asarray(fields["theta"], dtype=float)
    if kind is PolicyKind.SCHEDULE:
        return SchedulePolicy(D, F, lower, upper, theta)
    offset = fields.get("state_offset") or 0.0
    scale = fields.get("state_scale") or 1.0
    if kind is PolicyKind.LINEAR:
        policy = LinearPolicy(D, F, lower, upper, state_offset=offset, state_scale=scale)
    else:
        n_basis, remainder = divmod(theta.size - D, D + F)
        if remainder or n_basis < 1:
            raise ValueError(f"an RBF theta for D={D}, F={F} has length n*(D+F)+D; got {theta.size}")
        policy = RBFPolicy(D, F, lower, upper, n_basis=n_basis, state_offset=offset, state_scale=scale)
    return policy.set_theta(theta)
