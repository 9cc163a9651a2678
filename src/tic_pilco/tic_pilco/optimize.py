"""Policy improvement: minimise J(theta) with L-BFGS-B, bounded iterations, warm start.

PILCO (TPAMI 2015 sec. 5.2) minimises the expected long-term cost with a quasi-Newton method using
the analytic gradient dJ/dtheta; here scipy's L-BFGS-B, started from the previous policy's theta
(warm start: the new model usually moves the optimum only a little) and stopped after max_iter
iterations so that one policy update has a bounded run time on the robot's schedule.

If the objective ever returns a non-finite value (e.g. a covariance that lost positive
definiteness far from the data), the search stops and the best finite theta seen is returned with
status NONFINITE: nothing learned so far is lost. The same holds when, after a valid start, the
prediction itself fails numerically at a trial theta (a predicted covariance that is not positive
semi-definite, e.g. the round-off of beta^T Q beta - M^2 in an RBF policy whose weights grew very
large): status INVALID_PREDICTION.

Two optimisers (`PolicyOptimiser`): scipy's L-BFGS-B (the default; max_iter counts its iterations)
and BFGS_LINE_SEARCH, the method pilco-matlab's util/minimize.m applies to PILCO's policies (its
default for fewer than 1000 parameters), written here from its description: dense BFGS from the
identity, each iteration one line search along -H g that starts from the previous accepted step
length capped at unit length in parameter space, extrapolates by cubic fits (1.1 to 5 times the
step) while the slope stays steep, interpolates by cubic fits (kept 10 % inside the bracket) and
accepts a point whose value is not above the start's and whose slope is at most half the start's
in size (Wolfe-Powell, sigma 0.5, rho 0); at most max_evaluations_per_line_search evaluations each
(opt.MFEPLS = 30 in settings_cp.m); max_iter then counts line searches (opt.length = 150). A trial
point where the prediction fails or is not finite is bisected back towards the last good one
instead of ending the search. A failed line search is followed by one more (from the best point it
reached, with the same H, as minimize.m's BFGS does); two in a row end it.
Pure numpy/scipy, no rclpy.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize


class PolicyOptimiser(enum.StrEnum):
    LBFGSB = "lbfgsb"                        # scipy's L-BFGS-B, max_iter iterations
    BFGS_LINE_SEARCH = "bfgs_line_search"    # minimize.m's method (module docstring), max_iter line searches


class OptimStatus(enum.Enum):
    CONVERGED = "converged"                  # L-BFGS-B met its tolerance
    ITERATION_LIMIT = "iteration_limit"      # max_iter reached (the usual case with a small budget)
    LINE_SEARCH_FAILED = "line_search_failed"  # scipy gave up (abnormal termination); best theta kept
    NONFINITE = "nonfinite"                  # J or its gradient became non-finite; best theta kept
    INVALID_PREDICTION = "invalid_prediction"  # the prediction failed numerically at a trial theta; best kept


@dataclass(frozen=True)
class PolicyOptimResult:
    theta: np.ndarray       # the best theta found (never worse than the start)
    J: float                # J(theta)
    J_initial: float        # J at the warm start
    n_iterations: int
    n_evaluations: int
    status: OptimStatus
    message: str
    start: int = 0          # the search that gave theta: 0 the warm start, k the k-th random restart (PilcoLearner)


class _NonFinite(Exception):
    pass


class _InvalidPrediction(Exception):
    pass


def optimize_policy(objective, theta0, max_iter: int = 50, bounds=None, gtol: float = 1e-12,
                    ftol: float = 1e-15, restart_after_line_search_failure: bool = False,
                    method: PolicyOptimiser = PolicyOptimiser.LBFGSB,
                    max_evaluations_per_line_search: int = 30) -> PolicyOptimResult:
    """Minimise objective(theta) -> (J, dJ/dtheta) from theta0 (warm start) with L-BFGS-B.

    max_iter bounds the iterations (each iteration costs one or a few objective evaluations).
    bounds: optional sequence of (low, high) per parameter, as scipy expects.
    The tolerances are tiny on purpose: like the original PILCO's minimize (a fixed number of line
    searches), the budget, not a tolerance, normally ends the search. The saturating cost is nearly
    flat far from the goal (gradients ~1e-8 at the start of a swing-up), and scipy's defaults would
    stop there; L-BFGS-B's first step has unit length whatever the gradient's size, so it escapes.

    restart_after_line_search_failure: when L-BFGS-B gives up in a line search while iterations are
    left, start it again from the best theta with its memory cleared (a steepest-descent step), until
    the budget is spent or a restarted run fails again without having improved J (after PILCO's
    minimize.m: a failed line search there resets the search direction to the gradient and tries
    again; a second failure in a row ends it). The curvature pairs L-BFGS-B collected on an
    ill-conditioned stretch (e.g. an RBF policy's clustered centres) are what make its next line search
    fail; cleared, the search can go on. Off by default (the hand's learner uses one run).

    method: PolicyOptimiser.BFGS_LINE_SEARCH runs minimize.m's method instead (module docstring);
    max_iter is then the number of line searches, bounds and the tolerances do not apply, and
    restart_after_line_search_failure is its built-in behaviour.
    """
    theta0 = np.asarray(theta0, dtype=float).copy()
    if int(max_iter) < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    try:
        method = PolicyOptimiser(method)
    except ValueError:
        raise ValueError(f"method must be one of {[m.value for m in PolicyOptimiser]}, got {method!r}") from None
    if method is PolicyOptimiser.BFGS_LINE_SEARCH:
        if bounds is not None:
            raise ValueError("bounds are not supported by the BFGS line-search optimiser; use method='lbfgsb'")
        return _bfgs_line_search(objective, theta0, int(max_iter), int(max_evaluations_per_line_search))
    best = {"J": np.inf, "theta": theta0.copy(), "n": 0, "J0": None}

    def fun(theta):
        try:
            J, grad = objective(theta)
        except (ValueError, np.linalg.LinAlgError) as exc:
            if best["J0"] is None:
                raise                               # at the warm start: a real error, report it as is
            raise _InvalidPrediction(f"the prediction failed at evaluation {best['n'] + 1}: {exc}") from exc
        best["n"] += 1
        if not (np.isfinite(J) and np.all(np.isfinite(grad))):
            raise _NonFinite(f"non-finite J={J} at evaluation {best['n']}")
        if best["J0"] is None:
            best["J0"] = float(J)
        if J < best["J"]:
            best["J"], best["theta"] = float(J), np.array(theta, dtype=float)
        return float(J), np.asarray(grad, dtype=float)

    n_iter, failures_in_a_row, start = 0, 0, theta0
    while True:
        J_before = best["J"]
        try:
            res = minimize(fun, start, jac=True, method="L-BFGS-B", bounds=bounds,
                           options={"maxiter": int(max_iter) - n_iter, "gtol": gtol, "ftol": ftol})
        except _NonFinite as exc:
            if best["J0"] is None:
                raise ValueError(f"the objective is not finite at the warm start theta0 ({exc}); "
                                 "check the initial state distribution and the model") from exc
            status, message, n_iter = OptimStatus.NONFINITE, str(exc), -1
            break
        except _InvalidPrediction as exc:
            status, message, n_iter = OptimStatus.INVALID_PREDICTION, str(exc), -1
            break
        n_iter += int(res.nit)
        message = str(res.message)
        if res.status == 0:
            status = OptimStatus.CONVERGED
        elif res.status == 1:
            status = OptimStatus.ITERATION_LIMIT
        else:
            status = OptimStatus.LINE_SEARCH_FAILED
        if status is not OptimStatus.LINE_SEARCH_FAILED or not restart_after_line_search_failure:
            break
        failures_in_a_row = failures_in_a_row + 1 if not best["J"] < J_before else 1
        if failures_in_a_row >= 2 or n_iter >= int(max_iter):
            break
        start = best["theta"]
    # The objective installs theta into the policy on each call; the caller installs result.theta.
    return PolicyOptimResult(theta=best["theta"], J=best["J"], J_initial=best["J0"], n_iterations=n_iter,
                             n_evaluations=best["n"], status=status, message=message)


# ----------------------------------------------------------------------------------------------
# BFGS with minimize.m's line search (module docstring)

_EXTRAPOLATE_MIN, _EXTRAPOLATE_MAX = 1.1, 5.0   # an extrapolated step grows by 1.1 .. 5 times
_INTERPOLATE_MARGIN = 0.1                       # an interpolated point stays 10 % inside its bracket
_SLOPE_FRACTION = 0.5                           # accept |slope| <= 0.5 |initial slope|


@dataclass
class _Point:
    """A point on the search line: distance a along the direction, value f, gradient g, slope g.d."""

    a: float
    f: float
    g: np.ndarray | None
    slope: float

    @property
    def good(self) -> bool:
        return bool(np.isfinite(self.f) and np.isfinite(self.slope))


def _cubic_minimum(x: float, df: float, s0: float, s1: float, extrapolate: bool) -> float:
    """The minimiser z of the cubic through (0, 0) with slope s0 and (x, df) with slope s1, kept
    in [1.1 x, 5 x] when extrapolating and in [0.1 x, 0.9 x] when interpolating (x/2 or 5 x when
    the cubic has no usable minimum)."""
    A = -6.0 * df + 3.0 * (s0 + s1) * x
    B = 3.0 * df - (2.0 * s0 + s1) * x
    disc = B * B - A * s0 * x
    with np.errstate(all="ignore"):
        z = -s0 * x * x / (B + np.sqrt(disc)) if disc >= 0 else np.nan
    if extrapolate:
        if not np.isfinite(z) or z < x or z > _EXTRAPOLATE_MAX * x:
            z = _EXTRAPOLATE_MAX * x
        return max(z, _EXTRAPOLATE_MIN * x)
    if not np.isfinite(z) or z < 0 or z > x:
        z = x / 2.0
    return min(max(z, _INTERPOLATE_MARGIN * x), (1.0 - _INTERPOLATE_MARGIN) * x)


def _bfgs_line_search(objective, theta0, max_line_searches: int, max_evals: int) -> PolicyOptimResult:
    if max_evals < 2:
        raise ValueError(f"max_evaluations_per_line_search must be >= 2, got {max_evals}")
    n_evals = [0]

    def evaluate(theta):
        """(J, gradient), or (nan, None) where the prediction fails (ValueError, LinAlgError) or is not finite."""
        n_evals[0] += 1
        try:
            J, grad = objective(theta)
        except (ValueError, np.linalg.LinAlgError):
            return np.nan, None
        grad = np.asarray(grad, dtype=float)
        if not (np.isfinite(J) and np.all(np.isfinite(grad))):
            return np.nan, None
        return float(J), grad

    J0, g0 = objective(theta0)                       # at the warm start an error is a real one: raised as is
    n_evals[0] = 1
    g0 = np.asarray(g0, dtype=float)
    if not (np.isfinite(J0) and np.all(np.isfinite(g0))):
        raise ValueError(f"the objective is not finite at the warm start theta0 (J={J0}); "
                         "check the initial state distribution and the model")
    J0 = float(J0)
    x, f, g = theta0.copy(), J0, g0
    H = np.eye(x.size)
    direction = -g
    slope = float(direction @ g)
    step = 1.0 / (1.0 - slope)                       # the first step: 1 / (1 + |g|^2) along -g
    searches, previous_failed = 0, False
    status, message = OptimStatus.ITERATION_LIMIT, f"{max_line_searches} line searches"
    while searches < max_line_searches:
        norm = float(np.linalg.norm(direction))
        if norm == 0.0 or not slope < 0.0:
            direction, slope, norm = -g, -float(g @ g), float(np.linalg.norm(g))   # not a descent direction
            if norm == 0.0 or not slope < 0.0:
                # g is zero, or its square underflows (entries below ~1e-162: J flat where a rollout's cost
                # saturates; five Visual RL + minimize_search + prev_command trials of each object divided
                # by this norm): no descent is measurable in float, so this is a stationary point
                status, message = OptimStatus.CONVERGED, ("zero gradient" if not np.any(g) else
                                                          "gradient below floating-point resolution (|g|^2 underflows)")
                break
        step = max(min(step, 1.0 / norm), 1e-7 / norm)   # at most unit length in parameter space
        point, ok = _line_search(evaluate, x, f, g, direction, slope, step, max_evals)
        searches += 1
        if point.a > 0 and point.f <= f:
            x_new, g_new = x + point.a * direction, point.g
            if ok:
                H = _bfgs_inverse_update(H, x_new - x, g_new - g)
            x, f, g = x_new, point.f, g_new
            step = point.a
        if not ok:
            if previous_failed:
                status, message = OptimStatus.LINE_SEARCH_FAILED, "two line searches in a row failed"
                break
            previous_failed = True                   # one more from the point reached (minimize.m keeps H)
        else:
            previous_failed = False
        direction = -H @ g
        slope = float(direction @ g)
    return PolicyOptimResult(theta=x, J=f, J_initial=J0, n_iterations=searches, n_evaluations=n_evals[0],
                             status=status, message=message)


# Below this curvature t.y the update's 1 / (t.y)^2 loses precision and, below about 2e-162, is 1 / 0.
_SMALL_CURVATURE = 1e-150


def _bfgs_inverse_update(H: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """BFGS's update of the inverse Hessian H for the step t and the gradient change y (minimize.m's
    form): H + (t.y + y'Hy) / (t.y)^2 t t' - (H y t' + t y'H) / t.y, so that the new H maps y to t.

    H is returned unchanged when the curvature t.y is not positive (the Wolfe slope condition makes
    it positive; round-off can undo that) or when 1 / t.y is not finite. Where t.y is so small that
    its square underflows (below about 2e-162: a flat stretch of J, a tiny step) the same update is
    taken with rho = 1 / t.y in place of the square, which would otherwise divide by zero."""
    ty = float(t @ y)
    if not ty > 0.0:
        return H
    Hy = H @ y
    if ty > _SMALL_CURVATURE:                        # the form the runs before this guard used, bit for bit
        return H + (ty + y @ Hy) / ty ** 2 * np.outer(t, t) - (np.outer(Hy, t) + np.outer(t, Hy)) / ty
    rho = 1.0 / ty
    if not np.isfinite(rho):
        return H
    with np.errstate(over="ignore", invalid="ignore"):
        u = rho * t                                  # t / t.y: each factor of a product stays in range
        updated = H + (1.0 + rho * float(y @ Hy)) * np.outer(u, t) - (np.outer(Hy, u) + np.outer(u, Hy))
    return updated if np.all(np.isfinite(updated)) else H


def _line_search(evaluate, x0, f0, g0, d, s0, a, max_evals):
    """One line search from x0 along d (slope s0 < 0), first trial step a: returns (best point, Wolfe met).

    The best point never has a value above f0 (it is the start itself when nothing better was found)."""
    start = _Point(0.0, f0, g0, s0)
    threshold = _SLOPE_FRACTION * abs(s0)

    def probe(a_):
        J, grad = evaluate(x0 + a_ * d)
        return _Point(a_, J, grad, float(grad @ d) if grad is not None else np.nan)

    def accepted(p):                                 # value not above the start's and a flat enough slope
        return p.good and p.f <= f0 and abs(p.slope) <= threshold

    evals = 0

    def probe_or_bisect(a_, good):
        """The point at a_, bisected back towards the good point while the evaluation fails; None when
        the line search's evaluations run out first."""
        nonlocal evals
        while evals < max_evals:
            evals += 1
            p = probe(a_)
            if p.good:
                return p
            a_ = 0.5 * (good.a + a_)
        return None

    lower, before = start, start                     # lower: the furthest point that still descends
    # extrapolate while the value stays at or below f0 and the slope is still steep and negative
    while True:
        trial = probe_or_bisect(a, lower)
        if trial is None:
            return lower, False
        if not (trial.f <= f0 and trial.slope < -threshold) or evals >= max_evals:
            break
        before, lower = lower, trial
        a = before.a + _cubic_minimum(lower.a - before.a, lower.f - before.f, before.slope, lower.slope, True)
    upper = trial
    # interpolate inside [lower, upper] until a point meets both conditions
    while True:
        best = upper if upper.f < lower.f else lower
        if accepted(best) or evals >= max_evals:
            return best, accepted(best)
        width = upper.a - lower.a
        a = lower.a + _cubic_minimum(width, upper.f - lower.f, lower.slope, upper.slope, False)
        mid = probe_or_bisect(a, lower)
        if mid is None:
            return best, False
        if mid.f > f0 or mid.slope > 0:
            upper = mid
        else:
            lower = mid
