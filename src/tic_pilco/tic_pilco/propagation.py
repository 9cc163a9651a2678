"""Long-term prediction p(x_1), ..., p(x_T) through policy and GP, and J(theta) with dJ/dtheta.

One step (PILCO, Deisenroth & Rasmussen 2011 sec. 2.2; TPAMI 2015 sec. 4 and eqs. (10)-(12)):

 1. x_t ~ N(m, s).  The policy gives u_t: E[u] = M_u, cov[u] = S_u, cov[x, u] = C_xu     (policies)
 2. the joint z = (x_t, u_t) ~ N(m_z, s_z),  m_z = [m; M_u],  s_z = [[s, C_xu], [C_xu^T, S_u]]
 3. the GP gives Delta_t: E = M_d, cov = S_d (the latent f's, no observation noise, as PILCO's gp0;
    add_observation_noise_to_predictions adds diag(sn^2)), cov[z, Delta] = C_zd         (gp)
 4. x_{t+1} = x_t + Delta_t:  m' = m + M_d,  s' = s + S_d + C_xd + C_xd^T,
    C_xd = cov[x_t, Delta_t] = the first D rows of C_zd                        (TPAMI eqs. (10)-(12))

The expected long-term cost is J = sum_{t=0}^{T} E[c(x_t)] (the paper's eq. (5); E[c(x_0)] does not
depend on theta). Its gradient is accumulated forward in time (TPAMI 2015 sec. 5.2, eqs. (13)-(17)):
we carry dm_t/dtheta (D, P) and ds_t/dtheta (D, D, P) and apply the chain rule through the four
steps above, then dJ/dtheta = sum_t dE_t/dm_t dm_t/dtheta + dE_t/ds_t : ds_t/dtheta. Derivatives with
respect to a covariance are contracted with symmetric perturbations only, which is exact for both
the full-partial (policies, costs) and the symmetrised (gp) conventions.

The dynamics model is duck-typed: anything with predict_moments(m, s, grad) returning M, S, C and
the six derivative arrays of tic_pilco.gp.GPDynamicsModel works (tests use an exact linear model).

Trigonometric augmentation (propagate_step_augmented; PILCO's base/propagated.m, TPAMI 2015
sec. 5.3): with a tic_pilco.trig.TrigAugmentation the policy and the GP do not see x itself but
entries of v = (x, sin x_a, cos x_a), e.g. (dtheta, sin theta, cos theta) for the pendulum, while
the GP still predicts the differences of the raw x. The step keeps one joint Gaussian over all
intermediate quantities, appended one block at a time:

 A1. v = (x, t), t = (sin x_a, cos x_a): exact moments of t and T_t = E[dt/dx]            (trig)
 A2. u = pi(v_P) on the policy inputs P: moments of u, T_u = s_PP^-1 cov[v_P, u]          (policies)
 A3. Delta = f(z), z = (v_G, u) on the model inputs G: moments of Delta, T_d = E[df/dz] = dM/dm
     (Stein's lemma), plus the noise variance if asked for                             (gp)
 A4. x_{t+1} = x_t + Delta: m' = m + M_d, s' = s + S_d + C_xd + C_xd^T, C_xd = cov[x, Delta].

In every block, the covariance of the new quantity with anything already in the joint, y, is
cov[y, new] = cov[y, inputs] T with T the block's gradient form (PILCO's "inv(s) times the input-
output covariance"). For the inputs themselves this is the exact covariance; for an entry that is
not an input (the raw theta, which neither the policy nor the GP sees) it is exact when y and the
inputs are jointly Gaussian (Stein's lemma), i.e. it is the Gaussian approximation that moment
matching makes anyway. A3 uses T_d = dM/dm directly, so a degenerate joint (e.g. a policy with zero
gains, u deterministic) needs no inversion; A2 solves with the covariance of the policy's inputs,
which is positive definite whenever s is. The derivatives of every block's moments and of T are
chained forward exactly as in steps 1-4.
The previous action as a state (propagate_step_carried): with actuators that lag their command, the
command of the step before is where the fingers are still going, a state the measured x does not
show. The carried state is (x, u_{t-1}); A2-A3 run on that joint (the policy on x, the GP on
(x, u_{t-1}, u_t)), and the next state is the linear map (x + Delta, u_t) of the joint, whose
covariances are all exact in it (u_t is an input of the GP, so cov[Delta, u_t] comes from T_d).
The cost acts on x.
Pure numpy, no rclpy; on the compiled backend the plain step of a LinearPolicy with a GPDynamicsModel (and,
for the costs native_kernel.CostProgram knows, the whole horizon) runs in C (native/mm_step.c), and so does
the augmented step A1-A4 of a LinearPolicy, RBFPolicy or PseudoTargetRBFPolicy with a GPDynamicsModel
(native_kernel.AugmentedStep; with a TrigSaturatingCost on the augmentation's angles the whole horizon is one
C call; other policies' moments are computed here between its two C halves), this code being its fallback and
oracle (test_native_augmented.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tic_pilco import native_kernel
from tic_pilco.gaussian_block import cho_solve, cholesky
from tic_pilco.gp import GPDynamicsModel
from tic_pilco.policies import LinearPolicy, Policy


@dataclass(frozen=True)
class PredictedTrajectory:
    """Gaussian state predictions and expected costs over the horizon.

    means (T+1, D), covs (T+1, D, D), costs (T+1,) = E[c(x_t)], J = costs.sum() (eq. (5)),
    grad (P,) = dJ/dtheta or None.
    """

    means: np.ndarray
    covs: np.ndarray
    costs: np.ndarray
    J: float
    grad: np.ndarray | None


def observation_noise_variance(model, n_outputs: int) -> np.ndarray:
    """The per-output noise variances of a fitted GPDynamicsModel (zeros for a model without them)."""
    hyper = getattr(model, "hyperparameters_", None)
    if not hyper:
        return np.zeros(n_outputs)
    return np.array([h.noise_std ** 2 for h in hyper], dtype=float)


def _contract_s(d_ds: np.ndarray, ds: np.ndarray) -> np.ndarray:
    """sum_ij d_ds[..., i, j] ds[i, j, p] -> (..., P)."""
    # as a matrix product on reshaped views: the same sum, without tensordot's per-call overhead
    D2 = ds.shape[0] * ds.shape[1]
    return (d_ds.reshape(-1, D2) @ ds.reshape(D2, -1)).reshape(d_ds.shape[:-2] + ds.shape[2:])


def _contract_m(d_dm: np.ndarray, dm: np.ndarray) -> np.ndarray:
    """sum_k d_dm[..., k] dm[k, p] -> (..., P)."""
    return (d_dm.reshape(-1, dm.shape[0]) @ dm).reshape(d_dm.shape[:-1] + dm.shape[1:])


def propagate_step(m, s, policy, model, dm=None, ds=None, noise_var=None):
    """One step x_t -> x_{t+1} (module docstring, steps 1-4).

    m (D,), s (D, D); dm (D, P), ds (D, D, P) the sensitivities of (m, s) to theta (zeros at the
    start of the horizon). Returns (m', s', dm', ds'); with dm=None no derivatives are computed and
    dm', ds' are None. noise_var (D,) is added to the predicted covariance of Delta.
    """
    D = m.shape[0]
    want_grad = dm is not None
    pol = policy.moments(m, s)
    F = pol.M.shape[0]
    # Step 2: joint Gaussian over (x, u).
    m_z = np.concatenate([m, pol.M])
    s_z = np.block([[s, pol.C], [pol.C.T, pol.S]])
    s_z = 0.5 * (s_z + s_z.T)
    gp = model.predict_moments(m_z, s_z, grad=want_grad)
    E = gp.M.shape[0]
    if E != D:
        raise ValueError(f"the dynamics model predicts {E} state differences for a state of dimension {D}")
    noise = np.zeros(D) if noise_var is None else noise_var
    # Steps 3-4: x_{t+1} = x_t + Delta_t.
    C_xd = gp.C[:D]
    m_next = m + gp.M
    s_next = s + gp.S + np.diag(noise) + C_xd + C_xd.T
    s_next = 0.5 * (s_next + s_next.T)
    if not want_grad:
        return m_next, s_next, None, None

    P = policy.n_params
    # Step 1 chain rule: total derivatives of the policy moments w.r.t. theta.
    dMu = pol.dM_dm @ dm + _contract_s(pol.dM_ds, ds) + pol.dM_dp                  # (F, P)
    dSu = _contract_m(pol.dS_dm, dm) + _contract_s(pol.dS_ds, ds) + pol.dS_dp
    dCu = _contract_m(pol.dC_dm, dm) + _contract_s(pol.dC_ds, ds) + pol.dC_dp
    dSu = 0.5 * (dSu + dSu.transpose(1, 0, 2))
    # Step 2: sensitivities of the joint moments.
    dm_z = np.concatenate([dm, dMu], axis=0)                                         # (D+F, P)
    ds_z = np.zeros((D + F, D + F, P))
    ds_z[:D, :D] = ds
    ds_z[:D, D:] = dCu
    ds_z[D:, :D] = dCu.transpose(1, 0, 2)
    ds_z[D:, D:] = dSu
    # Step 3: the GP moments' sensitivities.
    dMd = gp.dM_dm @ dm_z + _contract_s(gp.dM_ds, ds_z)                               # (E, P)
    dSd = _contract_m(gp.dS_dm, dm_z) + _contract_s(gp.dS_ds, ds_z)
    dCd = _contract_m(gp.dC_dm, dm_z) + _contract_s(gp.dC_ds, ds_z)  # (D+F, E, P)
    dCxd = dCd[:D]
    # Step 4.
    dm_next = dm + dMd
    ds_next = ds + dSd + dCxd + dCxd.transpose(1, 0, 2)
    ds_next = 0.5 * (ds_next + ds_next.transpose(1, 0, 2))
    return m_next, s_next, dm_next, ds_next


class _JointGaussian:
    """A joint Gaussian over a growing vector v, with the sensitivities dm (n, P), dS (n, n, P) to theta.

    append(inputs, ...) adds a block computed from v[inputs] (module docstring, A1-A3).
    """

    def __init__(self, m, s, dm, ds):
        self.m, self.S, self.dm, self.dS = m, s, dm, ds

    @property
    def want_grad(self) -> bool:
        return self.dm is not None

    def inputs(self, idx):
        """Mean, covariance and their sensitivities of v[idx]."""
        ix = np.ix_(idx, idx)
        if not self.want_grad:
            return self.m[idx], self.S[ix], None, None
        return self.m[idx], self.S[ix], self.dm[idx], self.dS[ix]

    def total(self, d_dm, d_ds, idx, d_dp=None):
        """Total theta-derivative of a block output with partials d_dm (..., k), d_ds (..., k, k)."""
        _, _, dm_i, ds_i = self.inputs(idx)
        out = _contract_m(d_dm, dm_i) + _contract_s(d_ds, ds_i)
        return out if d_dp is None else out + d_dp

    def append(self, idx, M, S, T, dM=None, dS=None, dT=None):
        """Add a block with moments M (K,), S (K, K) and gradient form T (len(idx), K): cov[v, new] = S_v,idx T."""
        n, K = self.m.shape[0], M.shape[0]
        cross = self.S[:, idx] @ T                                                   # (n, K)
        S_new = np.block([[self.S, cross], [cross.T, S]])
        self.m = np.concatenate([self.m, M])
        if self.want_grad:
            P = self.dm.shape[1]
            d_cross = (np.einsum("vip,ik->vkp", self.dS[:, idx], T)
                       + np.einsum("vi,ikp->vkp", self.S[:, idx], dT))
            dS_new = np.zeros((n + K, n + K, P))
            dS_new[:n, :n] = self.dS
            dS_new[:n, n:] = d_cross
            dS_new[n:, :n] = d_cross.transpose(1, 0, 2)
            dS_new[n:, n:] = 0.5 * (dS + dS.transpose(1, 0, 2))
            self.dm = np.concatenate([self.dm, dM], axis=0)
            self.dS = dS_new
        self.S = 0.5 * (S_new + S_new.T)
        return np.arange(n, n + K)


def _policy_then_model(joint, policy_inputs, state_inputs, policy, model, n_raw, noise_var):
    """A2-A3 on a joint Gaussian: the policy on v[policy_inputs], then the GP on (v[state_inputs], u).

    Appends u and Delta to the joint; returns their indices in it. n_raw: how many state differences
    the model must predict.
    """
    want_grad = joint.want_grad
    # A2: the policy on its inputs; gradient form by a solve with their (positive-definite) covariance.
    m_p, s_p, _, ds_p = joint.inputs(policy_inputs)
    pol = policy.moments(m_p, s_p)
    chol = cholesky(s_p, "covariance of the policy inputs")
    T_u = cho_solve(chol, pol.C)                                                     # s_PP^-1 cov[v_P, u]
    if want_grad:
        dMu = joint.total(pol.dM_dm, pol.dM_ds, policy_inputs, pol.dM_dp)
        dSu = joint.total(pol.dS_dm, pol.dS_ds, policy_inputs, pol.dS_dp)
        dCu = joint.total(pol.dC_dm, pol.dC_ds, policy_inputs, pol.dC_dp)
        # d(s^-1 C) = s^-1 (dC - ds s^-1 C)
        dT_u = cho_solve(chol, (dCu - np.einsum("ijp,jk->ikp", ds_p, T_u)).reshape(len(policy_inputs), -1))
        u_idx = joint.append(policy_inputs, pol.M, pol.S, T_u, dMu, dSu, dT_u.reshape(dCu.shape))
    else:
        u_idx = joint.append(policy_inputs, pol.M, pol.S, T_u)
    # A3: the GP on (state inputs, u); T_d = E[df/dz] = dM/dm (Stein), exact without any inversion.
    zin = np.concatenate([state_inputs, u_idx])
    m_z, s_z, _, _ = joint.inputs(zin)
    # T_d needs dM/dm only: without gradients the GP's other derivatives (most of its cost) are not asked
    # for; a duck-typed model that gives no dM_dm without grad is asked again with it
    gp = model.predict_moments(m_z, s_z, grad=want_grad)
    if getattr(gp, "dM_dm", None) is None:
        gp = model.predict_moments(m_z, s_z, grad=True)
    E = gp.M.shape[0]
    if E != n_raw:
        raise ValueError(f"the dynamics model predicts {E} state differences for a state of dimension {n_raw}")
    noise = np.zeros(E) if noise_var is None else noise_var
    S_d = gp.S + np.diag(noise)
    T_d = gp.dM_dm.T                                                                   # (Dz, E)
    if want_grad:
        dMdm_ds = getattr(gp, "dMdm_ds", None)
        if dMdm_ds is None:
            raise ValueError("the dynamics model's predict_moments returned no dMdm_ds (d(dM/dm)/ds); the "
                             "augmented propagation needs it: use tic_pilco.gp.GPDynamicsModel or add it")
        dMd = joint.total(gp.dM_dm, gp.dM_ds, zin)
        dSd = joint.total(gp.dS_dm, gp.dS_ds, zin)
        # dT_d[j, e] = d(dM_e/dm_j): m-part d^2M/dm_j dm_k = 2 dM_ds[e, j, k] (heat equation), s-part dMdm_ds
        dT_d = joint.total(2.0 * gp.dM_ds, dMdm_ds, zin).transpose(1, 0, 2)
        d_idx = joint.append(zin, gp.M, S_d, T_d, dMd, dSd, dT_d)
    else:
        d_idx = joint.append(zin, gp.M, S_d, T_d)
    return u_idx, d_idx


def _linear_map(joint, A):
    """Moments (and sensitivities) of y = A v for the joint's v: the next state as a selection."""
    m_next = A @ joint.m
    s_next = A @ joint.S @ A.T
    s_next = 0.5 * (s_next + s_next.T)
    if not joint.want_grad:
        return m_next, s_next, None, None
    ds_next = np.einsum("ij,jkp,lk->ilp", A, joint.dS, A, optimize=True)
    return m_next, s_next, A @ joint.dm, 0.5 * (ds_next + ds_next.transpose(1, 0, 2))


def propagate_step_augmented(m, s, policy, model, augmentation, dm=None, ds=None, noise_var=None):
    """One step x_t -> x_{t+1} with the trigonometric augmentation (module docstring, A1-A4).

    Same arguments and returns as propagate_step; augmentation is a tic_pilco.trig.TrigAugmentation
    on the raw state x (D), policy.state_dim = len(augmentation.policy_inputs) and the model takes
    (v[augmentation.model_inputs], u). The model's predict_moments must also return dMdm_ds (the
    s-derivative of dM/dm) when derivatives are wanted, as GPDynamicsModel does.
    """
    D = m.shape[0]
    want_grad = dm is not None
    joint = _JointGaussian(m, s, dm, ds)
    raw = np.arange(D)
    # A1: (sin, cos) of the angles, exact moments; T_t = E[dt/dx].
    tr = augmentation.moments(m, s, grad=want_grad)
    if want_grad:
        joint.append(raw, tr.M, tr.S, tr.T, joint.total(tr.dM_dm, tr.dM_ds, raw), joint.total(tr.dS_dm, tr.dS_ds, raw),
                     joint.total(tr.dT_dm, tr.dT_ds, raw))
    else:
        joint.append(raw, tr.M, tr.S, tr.T)
    _, d_idx = _policy_then_model(joint, augmentation.policy_inputs, augmentation.model_inputs, policy, model, D,
                                  noise_var)
    # A4: x_{t+1} = x_t + Delta_t.
    A = np.zeros((D, joint.m.shape[0]))
    A[raw, raw] = 1.0
    A[raw, d_idx] = 1.0
    return _linear_map(joint, A)


def propagate_step_carried(m, s, policy, model, n_actions: int, dm=None, ds=None, noise_var=None):
    """One step of the state carried with the previous action, (x_t, u_{t-1}) -> (x_{t+1}, u_t).

    The policy sees x (policy.state_dim = D), the GP (x, u_{t-1}, u_t) and predicts the D differences
    of x: with slow actuators the command of the step before is part of where the fingers are going,
    a state the measured x does not show. m (D + F,), s (D + F, D + F), F = n_actions. Steps A2-A3 of
    the module docstring on the joint over (x, u_{t-1}), then x_{t+1} = x_t + Delta_t and the carried
    action becomes u_t: cov[x_{t+1}, u_t] = cov[x_t, u_t] + cov[Delta_t, u_t], both exact in the
    joint (u_t is an input of the GP). Same returns as propagate_step.
    """
    n = m.shape[0]
    D = n - int(n_actions)
    if D < 1 or policy.action_dim != int(n_actions):
        raise ValueError(f"a carried state of {n} entries with the policy's {policy.action_dim} actions "
                         f"(n_actions={n_actions}) leaves no state")
    joint = _JointGaussian(m, s, dm, ds)
    raw = np.arange(D)
    u_idx, d_idx = _policy_then_model(joint, raw, np.arange(n), policy, model, D, noise_var)
    A = np.zeros((n, joint.m.shape[0]))
    A[raw, raw] = 1.0
    A[raw, d_idx] = 1.0
    A[np.arange(D, n), u_idx] = 1.0
    return _linear_map(joint, A)


def _compiled_step(policy, model, augmentation, carried: int):
    """native_kernel.CompiledStep when the whole step can run in C, else None (the numpy step).

    In C: the plain step (no augmentation, no carried actions) of a LinearPolicy (either squashing) with a
    fitted GPDynamicsModel whose predict_moments is its own, of matching sizes, on the compiled backend
    (tic_pilco.native_kernel). Anything else, and any step the C code refuses, runs propagate_step.
    """
    if augmentation is not None or carried or type(policy) is not LinearPolicy:
        return None
    if not isinstance(model, GPDynamicsModel) or type(model).predict_moments is not GPDynamicsModel.predict_moments:
        return None
    summary = getattr(model, "_summary", None)
    D, F = policy.state_dim, policy.action_dim
    if summary is None or summary.support.shape[1] != D + F or summary.beta.shape[0] != D:
        return None
    if native_kernel.resolve_backend() is not native_kernel.Backend.COMPILED:
        return None
    return native_kernel.CompiledStep(policy, model)


def _compiled_augmented(policy, model, augmentation):
    """native_kernel.AugmentedStep when the augmented step can run in C, else None (the numpy step).

    In C: propagate_step_augmented with a fitted GPDynamicsModel whose predict_moments is its own, of matching
    sizes, on the compiled backend; a LinearPolicy wholly in C, any other tic_pilco Policy (the RBF ones) with its
    own `moments` between the two C halves of each step.
    """
    if augmentation is None or not isinstance(policy, Policy):
        return None
    if not isinstance(model, GPDynamicsModel) or type(model).predict_moments is not GPDynamicsModel.predict_moments:
        return None
    summary = getattr(model, "_summary", None)
    D = augmentation.state_dim
    if (summary is None or summary.support.shape[1] != augmentation.model_inputs.size + policy.action_dim
            or summary.beta.shape[0] != D):
        return None
    if native_kernel.resolve_backend() is not native_kernel.Backend.COMPILED:
        return None
    return native_kernel.AugmentedStep(policy, model, augmentation)


def predict_trajectory(policy, model, cost, m0, s0, horizon: int, grad: bool = True,
                       add_observation_noise_to_predictions: bool = False,
                       augmentation=None, carried_actions: int = 0) -> PredictedTrajectory:
    """J(theta) = sum_{t=0}^{T} E[c(x_t)] (eq. (5)) for the policy's current theta, with dJ/dtheta.

    add_observation_noise_to_predictions: add the GP's observation-noise variances diag(sn^2) to every
    predicted state covariance. Off by default, as in PILCO: gp0's predictive variances are those of
    the latent f, and propagated.m (pilco-matlab, newest commit) adds no noise; with it on, J moved by
    5e-4 and dJ by 2e-2 relative on the issue-12 workload.

    augmentation: None (the policy and the model see x itself), or a tic_pilco.trig.TrigAugmentation
    (the policy sees v[policy_inputs], the model (v[model_inputs], u); module docstring A1-A4). The
    cost always acts on the raw state x.

    carried_actions: F > 0 carries the previous action in the state (propagate_step_carried): m0, s0
    are over (x_0, u_{-1}), the command in force when the rollout starts; the policy and the cost see
    x, the model (x, u_{t-1}, u_t). The returned means and covs are over (x, u_{t-1}).

    On the compiled backend the plain step of a LinearPolicy with a GPDynamicsModel runs in C
    (native_kernel.CompiledStep, native/mm_step.c: the same formulas as propagate_step, one call per step);
    with a cost C evaluates too (native_kernel.CostProgram: saturating costs with widths, the reactive
    energy, their sums) the whole horizon is one C call. Other costs are evaluated here. With an augmentation
    the step runs in C as native_kernel.AugmentedStep (see _compiled_augmented), the whole horizon with a
    TrigSaturatingCost (native_kernel.TrigCostProgram).
    """
    m = np.asarray(m0, dtype=float).copy()
    s = np.asarray(s0, dtype=float).copy()
    D = m.shape[0]
    if s.shape != (D, D) or not np.allclose(s, s.T) or not np.all(np.isfinite(s)):
        raise ValueError(f"initial covariance must be a finite symmetric ({D},{D}) matrix, got shape {s.shape}")
    if int(horizon) < 1:
        raise ValueError(f"horizon must be >= 1 step, got {horizon}")
    carried = int(carried_actions)
    if carried:
        if augmentation is not None:
            raise ValueError("carried_actions with a trigonometric augmentation is not supported: use one of them")
        if policy.action_dim != carried or policy.state_dim != D - carried or cost.state_dim != D - carried:
            raise ValueError(f"a carried state of {D} = state + {carried} previous actions: the policy takes "
                             f"{policy.state_dim} inputs and {policy.action_dim} actions, the cost "
                             f"{cost.state_dim} states; both must see the {D - carried} states")
    elif augmentation is None:
        if policy.state_dim != D or cost.state_dim != D:
            raise ValueError(f"state dimension mismatch: m0 has {D}, policy {policy.state_dim}, cost {cost.state_dim}")
    else:
        if augmentation.state_dim != D or cost.state_dim != D:
            raise ValueError(f"state dimension mismatch: m0 has {D}, augmentation {augmentation.state_dim}, "
                             f"cost {cost.state_dim}")
        if policy.state_dim != augmentation.policy_inputs.size:
            raise ValueError(f"the policy takes {policy.state_dim} inputs but the augmentation gives it "
                             f"{augmentation.policy_inputs.size} (policy_inputs {augmentation.policy_inputs.tolist()})")
    P = policy.n_params
    noise = observation_noise_variance(model, D - carried) if add_observation_noise_to_predictions else None
    dm = np.zeros((D, P)) if grad else None
    ds = np.zeros((D, D, P)) if grad else None
    means, covs, costs = [m], [s], []
    total_grad = np.zeros(P) if grad else None
    x = slice(0, D - carried)                    # what the cost sees (views: no copy without carried actions)
    if augmentation is not None and not carried:                      # the augmented step in C, or None
        aug = _compiled_augmented(policy, model, augmentation)
        if aug is not None:
            out = aug.trajectory(native_kernel.TrigCostProgram.of(cost, augmentation), cost, m, s, int(horizon),
                                 grad, noise)
            if out is not None:
                means_c, covs_c, costs_c, grad_c = out
                return PredictedTrajectory(means_c, covs_c, costs_c, float(costs_c.sum()), grad_c)
    compiled = _compiled_step(policy, model, augmentation, carried)   # the whole step in C, or None
    program = None if compiled is None else native_kernel.CostProgram.of(cost)
    if program is not None:                                           # and the cost too: the whole loop in C
        out = compiled.trajectory(program, m, s, int(horizon), grad, noise)
        if out is not None:
            means_c, covs_c, costs_c, grad_c = out
            return PredictedTrajectory(means_c, covs_c, costs_c, float(costs_c.sum()), grad_c)
    for t in range(int(horizon) + 1):
        c = cost.expected(m[x], s[x, x])
        costs.append(c.value)
        if grad:
            total_grad += c.d_m @ dm[x] + _contract_s(c.d_s, ds[x, x])
        if t == int(horizon):
            break
        stepped = None if compiled is None else compiled(m, s, dm, ds, noise)
        if stepped is not None:
            m, s, dm, ds = stepped
        elif carried:
            m, s, dm, ds = propagate_step_carried(m, s, policy, model, carried, dm, ds, noise)
        elif augmentation is None:
            m, s, dm, ds = propagate_step(m, s, policy, model, dm, ds, noise)
        else:
            m, s, dm, ds = propagate_step_augmented(m, s, policy, model, augmentation, dm, ds, noise)
        means.append(m)
        covs.append(s)
    costs = np.asarray(costs)
    return PredictedTrajectory(np.asarray(means), np.asarray(covs), costs, float(costs.sum()), total_grad)


class PolicyObjective:
    """theta -> (J, dJ/dtheta) for a policy, a fitted model and a cost: what the optimiser calls.

    Installs theta into the policy on every call (the policy object is the single owner of theta).
    """

    def __init__(self, policy, model, cost, m0, s0, horizon: int, add_observation_noise_to_predictions: bool = False,
                 augmentation=None, carried_actions: int = 0):
        self.policy, self.model, self.cost = policy, model, cost
        self.m0, self.s0, self.horizon = m0, s0, int(horizon)
        self.add_observation_noise_to_predictions = bool(add_observation_noise_to_predictions)
        self.augmentation = augmentation
        self.carried_actions = int(carried_actions)
        self.n_evaluations = 0

    def __call__(self, theta):
        self.policy.set_theta(theta)
        self.n_evaluations += 1
        traj = predict_trajectory(self.policy, self.model, self.cost, self.m0, self.s0, self.horizon,
                                  grad=True,
                                  add_observation_noise_to_predictions=self.add_observation_noise_to_predictions,
                                  augmentation=self.augmentation, carried_actions=self.carried_actions)
        return traj.J, traj.grad
