"""Maximum-likelihood fit of the simulator's constants to recordings, with a Laplace approximation.

The likelihood is Gaussian in every measured stream, with the sensors' documented noise as its
variances (recordings.py): each residual (prediction - measurement) / sigma is one entry of a
whitened residual vector r(z), and -log L = |r|^2 / 2 + const. So the maximum-likelihood constants
minimise |r|^2, which scipy's least_squares does (trust-region reflective, bounded by the prior
ranges). Its Jacobian J (forward differences, one parameter set per constant, all replayed in one
vectorised batch: replay.simulate) gives the Laplace approximation at the optimum: the negative
log-likelihood's Hessian is J^T J (Gauss-Newton; exact for a Gaussian likelihood where the
residuals are small), the covariance of z its inverse, when the noise is white.

It is not: an FSR's gain drifts as a random walk common to all of a recording's samples, a held
stroke keeps its quantisation error. So the reported covariance is the sandwich A^-1 E[s s^T] A^-1
(A = J^T J) with the score s = J^T r's spread taken from the sensors' noise model itself: recordings
redrawn around the fit's prediction with that noise (noise_replicate, NOISE_REPLICATES of them; no
replay needed). The same replicates say how far below the truth's -log L the fit should lie and what
-log L an optimum should have; a fit above that is started again (fit's restarts). Each variance is at
least the cluster-robust one (each stream's channel in one recording a cluster: what the noise model
misses but is common inside a part) and the white-noise one. Each recording's start yaw is a nuisance
constant fitted with the others (one more set in the Jacobian's batch covers all of them); each
recording's height level (where the object stands at zero slide, in the tracker's frame) is one
too, profiled out in closed form (the residual is linear in it).

z is each constant's transform (log or linear, parameters.py) scaled so that its prior range is
[0, 1]: an interval of width > 1 in z is wider than the prior range, and the Hessian's eigenvalues
are comparable between constants. A constant is reported as not identifiable when its 95 % interval
is wider than its prior range, when it sits on a direction of the Hessian that is that flat (an
eigenvector whose one-sigma spread exceeds a quarter of the prior range), or when it is at a bound of
its range; strongly correlated pairs (|rho| > 0.95) are named.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import qmc

from tic_hand_driver.hand_model import FINGERS, SimParams
from tic_sysid.parameters import DEFAULT_PARAMETERS, FitParameter, apply, check_unique, nominal_values
from tic_sysid.recordings import HEIGHT_SIGMA_M, STROKE_SIGMA, STROKE_STEP, Recording
from tic_sysid.replay import simulate

Z95 = 1.959963984540054   # two-sided 95 % quantile of the standard normal
FLAT_SIGMA = 0.25          # [prior ranges] one-sigma spread along an eigenvector that counts as flat
STRONG_CORRELATION = 0.95
# starting points spread over the prior ranges (Latin hypercube), besides the nominal: at least this many, and
# one per constant (the screening batch then costs what a Jacobian batch does). With 7 for 23 constants draw
# 102 ended 74677 above the truth's -log L in every restart; with 23 it converged (gap 52, 73 expected)
SCREENING_STARTS = 7
CHANNEL_RESTART_CONSTANTS = 5   # constants re-spread after a fit inconsistent in some channels
CHANNEL_RESTART_POINTS = 16     # the restart's screening batch in their subspace
CHANNEL_RESTART_CHANNELS = 2     # ... when at most this many channels are off
CHANNEL_RESTART_COST_FACTOR = 2.0   # ... and -log L is within this factor of the expected optimum's
FIT_CONTINUATIONS = 6      # budgets a still-descending fit may go on for, besides its restarts
CONSISTENT_SIGMAS = 4.0    # an optimum's -log L above the noise model's expectation by more: restart
# the start yaw's nuisance range around the frames' mean: the object can turn while those frames are taken,
# by 6-22 deg in sysid draw 514 (a rolling gain of 9 rad and 0.2 s of camera latency), where +-3 deg could
# not reach the truth and every fit ended in a wrong optimum
START_YAW_RANGE_RAD = math.radians(30.0)
# the finite-difference step of both Jacobians (_fd_jacobian), in units of a constant's prior range
# (a start yaw's unit is 2 * START_YAW_RANGE_RAD)
FD_STEP = 2e-4
NOISE_REPLICATES = 200     # redrawn recordings for the noise model's covariance (its sigmas to ~5 %)
# The staged start (Identification._staged_start): each stage's screening batch in its own constants, and its
# least-squares budget in batches (a stage's batch replays 2-7 parameter sets, a full one 25)
STAGE_SCREENING_POINTS = 16
STAGE_STARTS = 3
STAGE_BATCHES = 25
FINGER_SCREENING_POINTS = 24

# What makes each kind of constant identifiable: said for the constants the data did not pin down.
MOTIONS = {
    "actuator_time_constant_s": "small, fast command steps of each finger (less than 0.05 stroke)",
    "actuator_speed_per_s": "large command steps (more than 0.15 stroke) so the actuator runs at its limit",
    "contact_stroke": "opening that finger slowly from the hold to the registered contact and back",
    "fsr_gain": "pressing that finger over its whole force range (and a known-weights calibration, fsr_calibrate)",
    "friction_coefficient": "fast turns that make the contacts slide, and loosening the grip until the object creeps",
    "roll_gain_rad": "slow differential strokes (thumb against the fingers) over the yaw range",
    "pad_hysteresis_loss": "turns at several grip forces: the pads' rolling resistance grows with N^(4/3)",
    "palm_normal_force_n": "slow turns at a light grip, where the palm's sliding is most of the resistance",
    "viscous_friction_s_per_m": "loosening the grip slowly until the object creeps (reflex on catches it)",
    "viscous_saturation_m_per_s": "a fast slide: loosen the grip quickly with the reflex off over a soft catch",
    "camera_latency_s": "fast turns seen by the camera (the lag between the strokes and the yaw)",
    "finger_stiffness": "pressing that finger from the contact to a firm grip in small steps (the force's curvature)",
    "roll_arm": "differential strokes of that finger alone against the thumb over the yaw range",
    "fsr_contact_offset": "turns that carry that finger's contact to the edge of its FSR's active area and back",
}


def motion_for(name: str) -> str:
    for key, text in MOTIONS.items():
        if name.startswith(key):
            return text
    return "motions that change this constant's effect on yaw, forces, strokes or slide"


@dataclass
class ConstantEstimate:
    name: str
    unit: str
    value: float
    interval: tuple[float, float]      # 95 % (Laplace, in the transformed coordinate, mapped back)
    prior: tuple[float, float]
    sigma_z: float                     # one sigma in prior-range units
    identifiable: bool
    reasons: list[str] = field(default_factory=list)
    motion: str = ""

    def contains(self, value: float) -> bool:
        return self.interval[0] <= value <= self.interval[1]


@dataclass
class FitResult:
    parameters: tuple[FitParameter, ...]
    estimates: list[ConstantEstimate]
    params: SimParams                  # the identified simulator
    observation: dict
    covariance_z: np.ndarray
    correlation: np.ndarray
    eigenvalues: np.ndarray
    cost: float                        # |r|^2 / 2 at the optimum
    n_residuals: int
    n_recordings: int
    evaluations: int
    seconds: float
    message: str
    expected_gap: float = float("nan")   # E[-log L(truth) - -log L(fit)] under the noise model
    sigma_variants: dict = field(default_factory=dict)   # name -> one sigma (prior-range units) per constant
    start_yaw: np.ndarray = None       # (R,) [rad] each recording's fitted start yaw (nuisance)
    nuisance_unit: np.ndarray = None   # (R,) the same in the fit's unit coordinates
    expected_cost: float = float("nan")     # -log L the noise model expects at an optimum
    expected_cost_sd: float = float("nan")
    starts: int = 1                    # optimiser runs (restarts after a failed consistency check + 1)
    # channels whose -log L is above what the noise model's replicates give them: (channel, cost, mean, sd)
    inconsistent_channels: tuple = ()

    @property
    def consistent(self) -> bool:
        """-log L within what the noise model expects at an optimum (CONSISTENT_SIGMAS of its spread), in total
        and in every channel (a stream's channel over all recordings: one finger's forces, the yaw, ...)."""
        return (self.cost <= self.expected_cost + CONSISTENT_SIGMAS * self.expected_cost_sd
                and not self.inconsistent_channels)

    def estimate(self, name: str) -> ConstantEstimate:
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(f"no fitted constant {name!r}; fitted: {[e.name for e in self.estimates]}")

    def summary(self) -> str:
        lines = [f"{self.n_recordings} recordings, {self.n_residuals} residuals, cost {self.cost:.1f} "
                 f"(per residual {2 * self.cost / max(1, self.n_residuals):.3f}; 1 if the noise model holds), "
                 f"{self.evaluations} batches in {self.seconds:.0f} s; the noise model expects "
                 f"{self.expected_cost:.1f} +- {self.expected_cost_sd:.1f} at an optimum"
                 f"{'' if self.consistent else ' (NOT consistent: the model may not describe the recordings)'}, "
                 f"{self.starts} optimiser run(s)"]
        for channel, cost, mean, sd in self.inconsistent_channels:
            lines.append(f"  NOT consistent in {channel}: -log L {cost:.1f} against {mean:.1f} +- {sd:.1f} of the "
                         "noise model's replicates (a wrong optimum, or a model that misses this stream)")
        for e in self.estimates:
            flag = "identified" if e.identifiable else "NOT identifiable: " + "; ".join(e.reasons)
            lines.append(f"  {e.name:28s} {e.value:10.4g} {e.unit:6s} 95 % [{e.interval[0]:.4g}, {e.interval[1]:.4g}]"
                         f"  prior [{e.prior[0]:.4g}, {e.prior[1]:.4g}]  {flag}")
            if not e.identifiable:
                lines.append(f"  {'':28s} would be identified by: {e.motion}")
        return "\n".join(lines)


class Identification:
    """The likelihood of recordings under the constants of `parameters` (others from base_params)."""

    def __init__(self, recordings: list[Recording], base_params: SimParams,
                 parameters: tuple[FitParameter, ...] = DEFAULT_PARAMETERS, observation: dict | None = None,
                 progress=print):
        if not recordings:
            raise ValueError("no usable recordings to identify from")
        check_unique(parameters)
        self.recordings = recordings
        self.parameters = tuple(parameters)
        self.progress = progress or (lambda line: None)
        # the contact strokes the grasp registered (bounds' lower) are the nominal contact
        contact = np.mean([r.registered_contact for r in recordings], axis=0)
        self.base_params = replace(base_params, contact_stroke=tuple(float(c) for c in contact))
        self.base_observation = dict(observation or {})
        self.nominal = nominal_values(self.parameters, self.base_params, self.base_observation)
        bounds = [p.natural_bounds(x) for p, x in zip(self.parameters, self.nominal, strict=True)]
        self.bounds = np.asarray(bounds)
        self._z_lo = np.array([float(p.to_z(b[0])) for p, b in zip(self.parameters, bounds, strict=True)])
        self._z_width = np.array([float(p.to_z(b[1])) for p, b in zip(self.parameters, bounds, strict=True)]) \
            - self._z_lo
        self.evaluations = 0
        self._cache = None   # (unit point, residuals, Jacobian or None) of the last evaluation
        self._first = None   # (unit point, predictions, observation) of the last batch's first set
        self.n_constants = len(self.parameters)
        # The start yaw is a nuisance constant of each recording: the frames before the first command are
        # few (the reflex moves the fingers from the first tick) and the object turns while they are
        # taken, so their mean is off by ~1 deg, up to 22 deg (draw 514), and where a contact sits near an FSR's edge
        # (A1) its reading moves far beyond the ADC's noise with it. Fitted in +-START_YAW_RANGE_RAD.
        self._yaw0 = np.asarray([r.yaw0 for r in recordings], dtype=float)
        self.stages = []     # the staged start's stages, (label, constants freed), once fit has run

    # --- coordinates ------------------------------------------------------------------------------
    def to_unit(self, values) -> np.ndarray:
        t = np.array([float(p.to_z(v)) for p, v in zip(self.parameters, values, strict=True)])
        return (t - self._z_lo) / self._z_width

    def from_unit(self, u) -> np.ndarray:
        t = self._z_lo + np.asarray(u, dtype=float) * self._z_width
        return np.array([float(p.from_z(v)) for p, v in zip(self.parameters, t, strict=True)])

    def model(self, values):
        return apply(self.parameters, values, self.base_params, self.base_observation)

    # --- likelihood -------------------------------------------------------------------------------
    def residuals_batch(self, unit_sets: np.ndarray) -> np.ndarray:
        """Whitened residuals (sets, N) of the recordings under each row of unit_sets.

        A row holds the P constants and then one start yaw per recording (nuisance, start_yaw)."""
        unit_sets = np.asarray(unit_sets, dtype=float)
        models = [self.model(self.from_unit(u[:self.n_constants])) for u in unit_sets]
        predictions = simulate([m[0] for m in models], self.recordings, self.start_yaw(unit_sets))
        self.evaluations += 1
        # the first set's predictions: the noise model's replicates at the optimum reuse them
        self._first = (unit_sets[0].copy(), predictions, models[0][1])
        return np.stack([self._residuals(predictions, s, models[s][1]) for s in range(len(models))])

    def start_yaw(self, unit_sets) -> np.ndarray:
        """(sets, R) [rad] each recording's start yaw: its yaw0 +- START_YAW_RANGE_RAD (unit 0.5: yaw0)."""
        nuisance = np.asarray(unit_sets, dtype=float)[:, self.n_constants:]
        return self._yaw0[None, :] + (nuisance - 0.5) * 2.0 * START_YAW_RANGE_RAD

    def _residuals(self, predictions, s: int, observation: dict, recordings=None) -> np.ndarray:
        exponent = 1.0 / self.base_params.fsr.exponent
        ratio = np.asarray(observation["fsr_gain_ratio"], dtype=float) ** exponent
        latency = float(observation["camera_latency_s"])
        parts, rows, row, channels = [], [], 0, []
        for r, pr in zip(recordings or self.recordings, predictions, strict=True):
            first_part = len(parts)
            # one part per stream and channel: the covariance treats each part's autocorrelation
            for i in range(3):
                parts.append((pr.stroke[s, 1:, i] - r.stroke[1:, i]) / STROKE_SIGMA)
                channels.append(f"the {FINGERS[i]}'s stroke")
            predicted = pr.reading[s] * ratio   # the FSR model's reading (sensed share, hysteresis), gain ratio
            # The FSR's drift is a random walk of its log gain common to a recording: each recording and
            # finger gets its own gain factor g around 1, profiled out in closed form (the minimum over g
            # of the residuals plus its prior (g - 1) / sigma_d, sigma_d the drift's mean over the
            # recording: drift * sqrt(T / 3) through the exponent), and g's prior is one more residual.
            sigma_d = max(1e-4, exponent * self.base_params.fsr.drift_per_sqrt_s * math.sqrt(r.duration / 3.0))
            for i in range(3):
                used = r.force_sigma[:, i] > 0.0
                p, m, w = predicted[used, i], r.force[used, i], 1.0 / r.force_sigma[used, i] ** 2
                g = (float(p @ (m * w)) + sigma_d ** -2) / (float(p @ (p * w)) + sigma_d ** -2)
                parts.append((g * p - m) / r.force_sigma[used, i])
                parts.append(np.array([(g - 1.0) / sigma_d]))
                channels += [f"the {FINGERS[i]}'s force", f"the {FINGERS[i]}'s FSR drift prior"]
            when = r.camera_times - latency
            parts.append((np.interp(when, r.tick_times, pr.yaw[s]) - r.yaw) / r.yaw_sigma)
            # The height is the tracker's, relative to its reference frame: where the object stood at zero
            # slide is a constant of each recording that no sensor gives. The mean of the frames before the
            # first command (height0) is not it when the object creeps while they are taken (0.2-0.6 mm in
            # sysid draw 408, which the fit then absorbed into the unidentifiable creep constants and left
            # -log L 1185 below the truth's on this part alone). So the level is profiled out in closed
            # form, a nuisance like the start yaw: only the shape of the slide informs the constants.
            slide = np.interp(when, r.tick_times, pr.slip[s])
            level = float(np.mean(r.height + slide))
            parts.append((level - slide - r.height) / HEIGHT_SIGMA_M)
            channels += ["the yaw", "the height"]
            length = sum(len(p) for p in parts[first_part:])
            rows.append((row, row + length))
            row += length
        self.part_lengths = [len(p) for p in parts]
        self.part_channels = channels   # each part's channel (the consistency check sums a channel's parts)
        self.recording_rows = rows   # each recording's rows of the residual vector
        return np.concatenate(parts)

    def _evaluate(self, u: np.ndarray, with_jacobian: bool):
        if self._cache is not None and np.array_equal(self._cache[0], u) and (self._cache[2] is not None
                                                                               or not with_jacobian):
            return self._cache[1], self._cache[2]
        if not with_jacobian:
            r = self.residuals_batch(u[None, :])[0]
            self._cache = (u.copy(), r, None)
            return r, None
        r, jac = self._fd_jacobian(u, np.arange(self.n_constants), len(u) > self.n_constants)
        self._cache = (u.copy(), r, jac)
        return r, jac

    def _fd_jacobian(self, base, columns, start_yaws: bool, r0=None):
        """The residuals at base and their forward-difference Jacobian in the constants `columns` and, with
        start_yaws, every start yaw (columns in that order), from one replay batch (base in it unless r0, its
        residuals, is given). Each step goes inwards at the upper bound, so the perturbed set stays inside
        the prior range; the start yaws share one set, since each moves only its own recording's rows."""
        n = self.n_constants
        groups = [[j] for j in columns] + ([list(range(n, len(base)))] if start_yaws else [])
        sets = [] if r0 is not None else [base]
        for group in groups:
            shifted = base.copy()
            shifted[group] = np.where(base[group] + FD_STEP <= 1.0, base[group] + FD_STEP, base[group] - FD_STEP)
            sets.append(shifted)
        batch = self.residuals_batch(np.asarray(sets))
        if r0 is None:
            r0, batch = batch[0], batch[1:]
        shifted = np.asarray(sets[len(sets) - len(groups):])
        jac = np.zeros((len(r0), len(columns) + (len(base) - n if start_yaws else 0)))
        for c, j in enumerate(columns):
            jac[:, c] = (batch[c] - r0) / (shifted[c, j] - base[j])
        if start_yaws:
            moved = batch[-1] - r0
            for k, (a, b) in enumerate(self.recording_rows):
                jac[a:b, len(columns) + k] = moved[a:b] / (shifted[-1, n + k] - base[n + k])
        return r0, jac

    def _spread(self, u, index, points: int, seed: int, keep_u: bool = True) -> np.ndarray:
        """Candidate parameter sets: u itself (keep_u), then `points` copies of u whose columns `index` are
        spread over 5-95 % of their prior ranges by a Latin hypercube (seeded: the same candidates every fit)."""
        spread = qmc.LatinHypercube(len(index), seed=seed).random(points)
        candidates = np.repeat(np.asarray(u, dtype=float)[None, :], points + int(keep_u), axis=0)
        candidates[int(keep_u):, index] = 0.05 + 0.9 * spread
        return candidates

    # --- the fit ------------------------------------------------------------------------------------
    def fit(self, start=None, max_batches: int = 60, restarts: int = 3) -> FitResult:
        """The maximum-likelihood fit, from the best of a screening batch of starting points.

        The screening batch (one replay of max(SCREENING_STARTS, constants) + 1 parameter sets: the object file's
        constants or `start`, and points spread over the prior ranges) orders the starts by -log L. A fit
        whose -log L stays above what the sensors' noise model expects at an optimum (a local optimum, or
        data the model does not describe) starts again from the next screening point, or, when the check
        names channels, from the best of a screening batch in the constants those channels depend on most
        (_channel_restart); a run that spent
        its budget of `max_batches` goes on from where it stopped (up to FIT_CONTINUATIONS times, besides the
        `restarts` new starts); the lowest -log L is kept and the report says whether it passed that check.
        The first start is the staged one (_staged_start) from the screening's best.
        """
        started = time.monotonic()
        n = len(self.recordings)
        self.progress(f"fitting {len(self.parameters)} constants to {n} recordings "
                      f"({sum(r.duration for r in self.recordings):.0f} s of data)")
        first = np.clip(self.to_unit(self.nominal if start is None else start), 1e-3, 1 - 1e-3)
        candidates = self._spread(np.concatenate([first, np.full(n, 0.5)]), np.arange(len(first)),
                                  max(SCREENING_STARTS, len(first)), seed=0)
        screening = self.residuals_batch(candidates)
        costs = 0.5 * np.einsum("sn,sn->s", screening, screening)
        order = np.argsort(costs)
        self.progress(f"  screening {len(candidates)} starting points: -log L {costs.min():.1f} .. {costs.max():.1f}")

        def fun(u):
            r, _ = self._evaluate(u, False)
            self.progress(f"  batch {self.evaluations:3d}: -log L = {0.5 * float(r @ r):12.1f}  "
                          f"({time.monotonic() - started:5.0f} s)")
            return r

        def jac(u):
            return self._evaluate(u, True)[1]

        point = self._staged_start(candidates[order[0]])
        staged_cost = 0.5 * float(np.sum(self._evaluate(point, False)[0] ** 2))
        if staged_cost > costs[order[0]]:   # the stages made it worse (never seen): the screening's best
            point = candidates[order[0]]
        best, screened = None, list(order[1:])
        attempt, continuations = 0, 0
        while True:
            solution = least_squares(fun, point, jac=jac, bounds=(0.0, 1.0), method="trf",
                                     x_scale="jac", max_nfev=max_batches, xtol=1e-6, ftol=1e-8)
            budget_spent = solution.status == 0
            residual, jacobian = self._evaluate(solution.x, True)
            result = self._laplace(solution.x, residual, jacobian, time.monotonic() - started, solution.message)
            result.starts = attempt + 1
            if best is None or result.cost < best.cost:
                best = result
            if result.consistent and not budget_spent:
                break
            if budget_spent and continuations < FIT_CONTINUATIONS:
                # the optimiser was still going down: let it go on from there. Not a restart: a slow descent
                # (sysid draw 511: 16527, 13287, 12585, 12283 at the ends of four budgets, the noise model's
                # optimum near 11560) would otherwise spend every restart and stop short
                continuations += 1
                self.progress(f"  budget of {max_batches} batches spent at -log L {result.cost:.1f} (the noise "
                              f"model's optimum {result.expected_cost:.1f}): going on from there "
                              f"({continuations} of {FIT_CONTINUATIONS})")
                point = solution.x
                continue
            if attempt == restarts:
                how = "kept the lowest; the model may not describe these recordings"
            elif budget_spent:      # out of budget and of continuations: go on from where it stopped
                how, point = "going on from there (budget spent)", solution.x
            elif (result.inconsistent_channels and len(result.inconsistent_channels) <= CHANNEL_RESTART_CHANNELS
                  and result.cost <= CHANNEL_RESTART_COST_FACTOR * result.expected_cost):
                # converged near an optimum, wrong in a channel or two: re-spread what they are most sensitive
                # to and keep the rest (far from it, e.g. draw 5's first runs at 1000 x the expected cost, the
                # rest is wrong too and the next screening point is the better start)
                how = "starting again with the constants those channels are most sensitive to re-spread"
                point = self._channel_restart(solution.x, jacobian, result.inconsistent_channels, attempt)
            elif screened:          # converged too high in total: the next screening point
                how, point = "starting again from the next screening point", candidates[screened.pop(0)]
            else:
                how, point = "going on from there (no screening point left)", solution.x
            self.progress(f"  -log L {result.cost:.1f} is above the noise model's {result.expected_cost:.1f} "
                          f"+- {result.expected_cost_sd:.1f} at an optimum"
                          + "".join(f"; in {c}: {cost:.1f} against {mean:.1f} +- {sd:.1f}"
                                    for c, cost, mean, sd in result.inconsistent_channels)
                          + f": {how}")
            if attempt == restarts:
                break
            attempt += 1
        best.seconds = time.monotonic() - started
        best.evaluations = self.evaluations
        return best

    # --- the staged start ---------------------------------------------------------------------------
    def _staged_start(self, u0) -> np.ndarray:
        """A start that follows the model's causal order: strokes, then the yaw, then each finger's forces.

        The replay is open loop in the recorded commands, so the strokes depend on the actuator's constants
        alone, the yaw on those and the rolling kinematics (gain, arms) and the camera's latency, and each
        finger's force on everything, most of all its own contact, stiffness, gain and FSR offset. A fit of
        all constants at once from a screening point can start where the forces are millions above their
        noise (sysid draws 413 and 418: the rolling gain and the actuator's speed alone moved them by 12 and
        7 million, since a wrong yaw walks every contact across its FSR) and end in a wrong optimum there.
        So: (1) the constants the strokes depend on, fitted to the strokes; (2) with those, the ones the yaw
        depends on and the start yaws, fitted to strokes and yaw; (3) the constants only the forces depend
        on, screened by a Latin hypercube in one batch, each finger's taken from the point best in that
        finger's own channels (they barely couple). Which constant enters which channel is read from the
        Jacobian's exact zeros at u0, not from their names. The full fit starts from the result."""
        u = np.asarray(u0, dtype=float).copy()
        n = self.n_constants
        _, jacobian = self._evaluate(u, True)
        masks = self._channel_masks()

        def rows_of(*needles):
            return np.any([m for c, m in masks.items() if any(x in c for x in needles)], axis=0)

        def depends(rows):
            norms = np.linalg.norm(jacobian[rows, :n], axis=0)
            return np.flatnonzero(norms > 1e-9 * max(float(norms.max()), 1e-300))

        strokes, yaw = rows_of("stroke"), rows_of("the yaw")
        actuator = depends(strokes)
        u = self._fit_stage(u, actuator, strokes, False, "the strokes")
        kinematic = np.union1d(actuator, depends(yaw))
        u = self._fit_stage(u, kinematic, strokes | yaw, True, "the strokes and the yaw")
        # the other constants, each to the finger whose forces depend on it most; one without effect at u0
        # (a contact off its FSR's active area there leaves that FSR's offset flat: draw 418's thumb) to the
        # finger it is a constant of, and one of no finger (friction, creep) left to the full fit
        finger_rows = [rows_of(f"the {finger}'s force", f"the {finger}'s FSR drift") for finger in FINGERS]
        forces = np.any(finger_rows, axis=0)
        rest = np.setdiff1d(np.arange(n), kinematic)
        sensitivity = np.array([np.linalg.norm(jacobian[rows][:, rest], axis=0) for rows in finger_rows])
        owner = np.where(sensitivity.max(axis=0) > 0.0, np.argmax(sensitivity, axis=0), -1)
        for k, i in enumerate(rest):
            if owner[k] < 0 and self.parameters[i].index is not None:
                owner[k] = self.parameters[i].index
        groups = [(finger, rest[owner == k]) for k, finger in enumerate(FINGERS)]
        self.stages = [(label, tuple(self.parameters[i].name for i in free)) for label, free in
                       [("the strokes", actuator), ("the strokes and the yaw", kinematic)]
                       + [(f"the {finger}'s forces", constants) for finger, constants in groups]]
        return self._finger_screen(u, groups, forces)

    def _fit_stage(self, u, free, rows, start_yaws: bool, label: str) -> np.ndarray:
        """u with `free` (and, with start_yaws, the start yaws) fitted to the residual `rows` alone: the best of
        a screening batch in `free`, then least squares with a finite-difference Jacobian of those columns."""
        u = np.asarray(u, dtype=float).copy()
        n = self.n_constants
        if len(free) == 0 or not np.any(rows):
            return u
        candidates = self._spread(u, free, max(STAGE_SCREENING_POINTS, 8 * len(free)), seed=2)
        screening = self.residuals_batch(candidates)[:, rows]
        order = np.argsort(np.einsum("sn,sn->s", screening, screening))
        index = np.concatenate([free, np.arange(n, len(u))]) if start_yaws else np.asarray(free)
        last = {}

        def full(v):
            w = u.copy()
            w[index] = v
            return w

        def residual(v):
            if last.get("v") is None or not np.array_equal(last["v"], v):
                last["v"], last["r"] = v.copy(), self.residuals_batch(full(v)[None, :])[0]
            return last["r"]

        def fun(v):
            return residual(v)[rows]

        def jac(v):
            return self._fd_jacobian(full(v), free, start_yaws, r0=residual(v))[1][rows]

        # the best few screening points each a start: one start ended in a wrong optimum of the kinematics
        # (sysid draw 514's yaw stage at 89660 where the truth's strokes and yaw give about 6500)
        before = 0.5 * float(np.sum(fun(u[index]) ** 2))
        best = None
        for c in order[:STAGE_STARTS]:
            solution = least_squares(fun, candidates[c][index], jac=jac, bounds=(0.0, 1.0), method="trf",
                                     x_scale="jac", max_nfev=STAGE_BATCHES, xtol=1e-6, ftol=1e-8)
            if best is None or solution.cost < best.cost:
                best = solution
        self.progress(f"  stage, {label} ({len(free)} constants{' and the start yaws' if start_yaws else ''}): "
                      f"-log L there {before:.1f} -> {best.cost:.1f} (best of {min(STAGE_STARTS, len(order))} starts)")
        return full(best.x)

    def _finger_screen(self, u, groups, forces) -> np.ndarray:
        """u with each finger's force-only constants screened in turn (the others kept), by the forces' -log L.

        One finger at a time, and twice round, since the fingers do couple through the grip: the thumb
        opposes the other two, so its force follows theirs (sysid draw 418: the thumb's forces chosen alone
        stayed at 2.9 million)."""
        u = np.asarray(u, dtype=float).copy()
        for round_ in range(2):
            for finger, constants in groups:
                if constants.size == 0:
                    continue
                candidates = self._spread(u, constants, FINGER_SCREENING_POINTS, seed=3 + round_)
                residuals = self.residuals_batch(candidates)[:, forces]
                costs = 0.5 * np.einsum("sn,sn->s", residuals, residuals)
                u = candidates[int(np.argmin(costs))]
                names = ", ".join(self.parameters[i].name for i in constants)
                self.progress(f"  stage, the {finger}'s constants ({names}): the forces' -log L "
                              f"{costs[0]:.1f} -> {costs.min():.1f}")
        return u

    def _channel_masks(self) -> dict[str, np.ndarray]:
        """Each channel's rows of the residual vector (boolean masks; the layout of the last evaluation)."""
        total = sum(self.part_lengths)
        masks = {c: np.zeros(total, dtype=bool) for c in self._channel_names()}
        for rows, channel in self._part_slices():
            masks[channel][rows] = True
        return masks

    def _part_slices(self):
        """(slice of the residual vector, channel) of each part, in order."""
        start = 0
        for n, channel in zip(self.part_lengths, self.part_channels, strict=True):
            yield slice(start, start + n), channel
            start += n

    def _laplace(self, u, residual, jacobian, seconds, message) -> FitResult:
        floor = 1e-8   # a flat direction keeps a (huge) variance instead of being dropped by a pseudo-inverse
        plain_values, plain_vectors = np.linalg.eigh(jacobian.T @ jacobian)
        bread = (plain_vectors / np.maximum(plain_values, floor)) @ plain_vectors.T
        # (a) the sensors' noise model: the scores J^T r of recordings redrawn around the fit's prediction
        # with the noise they really carry (an FSR's drift a random walk, a held stroke's quantisation error
        # constant, the tracker's frames independent); cov(z) = A^-1 E[s s^T] A^-1, A = J^T J
        scores, replicate_costs, replicate_channels = self.noise_scores(u, jacobian)
        meat = scores.T @ scores / len(scores)
        noise_model = bread @ meat @ bread
        # how far below the truth's -log L the fit lies when that noise model holds (a check of it)
        expected_gap = 0.5 * float(np.mean(np.einsum("bi,ij,bj->b", scores, bread, scores)))
        # and what -log L at an optimum is: a replicate's at the prediction minus that gap
        expected_cost = float(np.mean(replicate_costs)) - expected_gap
        expected_cost_sd = float(np.std(replicate_costs))
        # the same check per channel: a wrong optimum can sit in one finger's forces (sysid draw 419: 2459
        # against 1784 at the truth) while the total stays inside its spread, which the drift's random walk
        # makes wide (+-209 there). The replicates' mean is the cost at the prediction, an upper bound of the
        # optimum's: the check errs towards passing.
        fit_channels = self._channel_costs(residual)
        inconsistent = []
        for k, channel in enumerate(self._channel_names()):
            mean, sd = float(np.mean(replicate_channels[:, k])), float(np.std(replicate_channels[:, k]))
            if fit_channels[k] > mean + CONSISTENT_SIGMAS * max(sd, 1.0):
                inconsistent.append((channel, float(fit_channels[k]), mean, sd))
        # (b) cluster-robust (sandwich) with each part (a stream's channel in one recording) a cluster:
        # whatever the noise model misses but is common inside a part counts once
        clusters = np.asarray([jacobian[rows].T @ residual[rows] for rows, _ in self._part_slices()])
        cluster = bread @ (clusters.T @ clusters) @ bread
        # (c) Laplace with each part's samples counted by their autocorrelation time and excess variance
        weights = np.concatenate([np.full(n, w) for n, w in zip(self.part_lengths,
                                                                  self.part_weights(residual), strict=True)])
        hessian = jacobian.T @ (jacobian * weights[:, None])
        eigenvalues, eigenvectors = np.linalg.eigh(hessian)
        weighted = (eigenvectors / np.maximum(eigenvalues, floor)) @ eigenvectors.T
        variants = {"noise_model": noise_model, "cluster": cluster, "autocorrelation": weighted,
                    "plain": bread}
        # the largest of the three on every variance: the noise model's, what it may miss (cluster), and
        # at least the white-noise Laplace one (a constant without effect keeps its flat variance)
        variance = np.maximum(np.maximum(np.diag(noise_model), np.diag(cluster)), np.diag(bread))
        sigma = np.sqrt(np.maximum(variance, 0.0))
        scale = sigma / np.sqrt(np.maximum(np.diag(noise_model), 1e-300))
        covariance = noise_model * np.outer(scale, scale)
        cov_values, cov_vectors = np.linalg.eigh(covariance)
        # directions along which one sigma spans more than FLAT_SIGMA of the prior range
        flat = [cov_vectors[:, k] for k in range(len(u)) if cov_values[k] > FLAT_SIGMA ** 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            correlation = covariance / np.outer(sigma, sigma)
        values = self.from_unit(u[:self.n_constants])
        estimates = []
        for i, p in enumerate(self.parameters):
            # an interval reaching past the prior range is shown up to the range's ends (its width says enough)
            lo_u, hi_u = max(u[i] - Z95 * sigma[i], -1.0), min(u[i] + Z95 * sigma[i], 2.0)
            interval = (self._natural(i, lo_u), self._natural(i, hi_u))
            reasons = []
            if 2 * Z95 * sigma[i] > 1.0:
                reasons.append("95 % interval wider than the prior range")
            if any(abs(v[i]) > 0.5 for v in flat):
                reasons.append("on a flat direction of the likelihood (one sigma along it > a quarter of the range)")
            if min(u[i], 1.0 - u[i]) < 1e-3:
                reasons.append("at a bound of its prior range")
            partners = [self.parameters[j].name for j in range(self.n_constants)
                        if j != i and abs(correlation[i, j]) > STRONG_CORRELATION]
            if partners:
                reasons.append(f"strongly correlated with {', '.join(partners)}")
            # a correlation alone is reported, and costs identifiability only when the interval is wide
            decisive = [r for r in reasons if not r.startswith("strongly correlated")]
            identifiable = not decisive and (not partners or 2 * Z95 * sigma[i] <= 0.5)
            estimates.append(ConstantEstimate(p.name, p.unit, float(values[i]), interval,
                                              tuple(float(b) for b in self.bounds[i]), float(sigma[i]),
                                              identifiable, reasons, motion_for(p.name)))
        params, observation = self.model(values)
        n = self.n_constants
        return FitResult(self.parameters, estimates, params, observation, covariance[:n, :n], correlation[:n, :n],
                         cov_values, 0.5 * float(residual @ residual), len(residual), len(self.recordings),
                         self.evaluations, seconds, str(message), expected_gap,
                         {name: np.sqrt(np.maximum(np.diag(c), 0.0))[:n] for name, c in variants.items()},
                         self.start_yaw(u[None, :])[0], u[n:].copy(), expected_cost, expected_cost_sd,
                         inconsistent_channels=tuple(inconsistent))

    def _channel_restart(self, u, jacobian, inconsistent, attempt: int) -> np.ndarray:
        """A start for a fit whose optimum is wrong in some channels: the constants those channels' residuals
        depend on most (Jacobian column norms over the channels' rows, the CHANNEL_RESTART_CONSTANTS largest)
        spread over their prior ranges by a Latin hypercube, the others kept; the best of one screening
        batch. A wrong optimum in one finger's forces (draw 419) sits in that finger's gain, contact and
        stiffness: a new point in all constants (the next screening point) loses what the others found."""
        names = {c[0] for c in inconsistent}
        masks = self._channel_masks()
        rows = np.any([masks[c] for c in names], axis=0)
        sensitivity = np.linalg.norm(jacobian[rows, :self.n_constants], axis=0)
        chosen = np.argsort(sensitivity)[::-1][:CHANNEL_RESTART_CONSTANTS]
        chosen = chosen[sensitivity[chosen] > 0.0]
        if chosen.size == 0:
            return np.asarray(u, dtype=float)
        candidates = self._spread(u, chosen, CHANNEL_RESTART_POINTS, seed=1 + attempt, keep_u=False)
        residuals = self.residuals_batch(candidates)
        costs = 0.5 * np.einsum("sn,sn->s", residuals, residuals)
        self.progress(f"  re-spreading {', '.join(self.parameters[i].name for i in chosen)}, the constants "
                      f"{' and '.join(sorted(names))} are most sensitive to: -log L {costs.min():.1f} at the best "
                      f"of {CHANNEL_RESTART_POINTS} points")
        return candidates[int(np.argmin(costs))]

    def _channel_names(self) -> list[str]:
        return list(dict.fromkeys(self.part_channels))

    def _channel_costs(self, residual) -> np.ndarray:
        """-log L of each channel (_channel_names' order): the sum over its parts in every recording."""
        index = {name: k for k, name in enumerate(self._channel_names())}
        out = np.zeros(len(index))
        for rows, channel in self._part_slices():
            out[index[channel]] += 0.5 * float(residual[rows] @ residual[rows])
        return out

    def noise_scores(self, u, jacobian, replicates: int = NOISE_REPLICATES, seed: int = 0):
        """Scores J^T r(u) (replicates, P), -log L (replicates,) and -log L per channel (replicates, channels)
        of the recordings redrawn at u.

        Each replicate keeps the recordings' commands and sample times and replaces what was measured by
        the prediction at u plus noise drawn as the sensors make it (noise_replicate). No replay: the
        prediction is computed once; a replicate costs one residual evaluation.
        """
        if self._first is None or not np.array_equal(self._first[0], u):
            self.residuals_batch(np.asarray(u)[None, :])
        _, predictions, observation = self._first
        chain = self.base_params.fsr
        ratio = np.asarray(observation["fsr_gain_ratio"], dtype=float) ** (1.0 / chain.exponent)
        latency = float(observation["camera_latency_s"])
        rng = np.random.default_rng(seed)
        scores, costs = np.empty((replicates, jacobian.shape[1])), np.empty(replicates)
        channels = []
        for b in range(replicates):
            redrawn = [noise_replicate(r, pr, ratio, latency, chain, rng)
                       for r, pr in zip(self.recordings, predictions, strict=True)]
            residual = self._residuals(predictions, 0, observation, redrawn)
            scores[b], costs[b] = jacobian.T @ residual, 0.5 * float(residual @ residual)
            channels.append(self._channel_costs(residual))
        return scores, costs, np.asarray(channels)

    def part_weights(self, residual) -> list[float]:
        """Each part's information share: 1 / (integrated autocorrelation time x excess variance).

        The likelihood treats samples as independent; they are not quite: a stroke held still keeps
        its quantisation error, an FSR's gain drifts as a random walk, the tracker's errors follow the
        pose. n correlated samples carry the information of n / tau independent ones, tau = 1 + 2
        sum rho_k (summed while rho_k > 0.05); a part whose residuals scatter more than their stated
        sigma (mean square > 1) is widened by that much too. The estimate is unchanged; only its
        covariance.
        """
        weights = []
        for rows, _ in self._part_slices():
            e = residual[rows]
            n = len(e)
            if n < 8:
                weights.append(1.0)
                continue
            power = float(e @ e) / n
            if power <= 0.0:
                weights.append(1.0)
                continue
            spectrum = np.fft.rfft(e, 2 * n)
            rho = np.fft.irfft(spectrum * np.conj(spectrum))[:n] / (power * n)
            tau = 1.0
            for k in range(1, n // 4):
                if rho[k] < 0.05:
                    break
                tau += 2.0 * rho[k]
            weights.append(1.0 / (tau * max(1.0, power)))
        return weights

    def _natural(self, i: int, unit_value: float) -> float:
        p = self.parameters[i]
        return float(p.from_z(self._z_lo[i] + unit_value * self._z_width[i]))


def noise_replicate(recording: Recording, prediction, ratio, latency: float, chain, rng) -> Recording:
    """The recording with its measurements redrawn around `prediction` (set 0) from the sensors' noise.

    strokes  quantised to STROKE_STEP on a grid of random phase (a held stroke keeps its error)
    forces   the prediction x gain ratio x exp(b d(t)), d the FSR's log-gain drift (a random walk,
             drift_per_sqrt_s, from 0 at the start), plus the ADC's noise and rounding (white)
    yaw      the prediction at stamp - latency plus the frame's sigma (white)
    height   the start height minus the predicted slide plus HEIGHT_SIGMA_M (white)
    """
    phase = rng.uniform(0.0, 1.0, 3)
    stroke = STROKE_STEP * (np.round(prediction.stroke[0] / STROKE_STEP + phase) - phase)
    steps = rng.normal(0.0, chain.drift_per_sqrt_s * math.sqrt(recording.tick_dt), recording.force.shape)
    steps[0] = 0.0
    adc = recording.force_sigma if recording.force_adc_sigma is None else recording.force_adc_sigma
    force = prediction.reading[0] * ratio * np.exp(np.cumsum(steps, axis=0) / chain.exponent) \
        + adc * rng.standard_normal(recording.force.shape)
    when = recording.camera_times - latency
    yaw = np.interp(when, recording.tick_times, prediction.yaw[0]) \
        + recording.yaw_sigma * rng.standard_normal(len(when))
    height = recording.height0 - np.interp(when, recording.tick_times, prediction.slip[0]) \
        + HEIGHT_SIGMA_M * rng.standard_normal(len(when))
    return replace(recording, stroke=stroke, force=force, yaw=yaw, height=height)


def rms_yaw_difference(predicted: np.ndarray, reference: np.ndarray) -> float:
    """[deg] RMS difference of two yaw trajectories [rad]."""
    return math.degrees(float(np.sqrt(np.mean((np.asarray(predicted) - np.asarray(reference)) ** 2))))
