"""Replay recorded commands through the simulator's equations for many parameter sets at once.

hand_model.HandModel steps one hand with plain floats (its hot path is scalar on purpose). A fit
evaluates the same recordings under many parameter sets (a finite-difference Jacobian is one set per
constant), so this module integrates hand_model's equations (A1), (C1), (C2), (R1), (R2), (S1), (S2)
on arrays of shape (sets, recordings): one Python loop over physics steps serves every set and every
recording. It follows HandModel._integrate line by line; test_replay_matches_hand_model checks it
against HandModel.step itself (the oracle) on random constants, so a change of the physics there
that is not made here fails that test.

Differences from HandModel, on purpose: the kinematic yaw (R1) is measured from the recorded hold
stroke (HandModel: contact + hold_margin, the same value when the contact is the true one), and the
start state is the recording's: the strokes its start_stroke (the hold when the firmware's rounded
report agrees with it), the yaw `start_yaw` (the fit's nuisance per recording; default the first
frames' mean), the height from the first frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tic_hand_driver.fsr_model import hysteresis_width
from tic_hand_driver.hand_model import CONTACT_WALK_SIGN, SimParams


@dataclass
class Prediction:
    """Simulated trajectories of one recording under each parameter set (axis 0: sets)."""

    stroke: np.ndarray      # (S, T+1, 3) at the ticks
    normal: np.ndarray      # (S, T+1, 3) [N] true normal forces at the ticks
    reading: np.ndarray     # (S, T+1, 3) [N] the FSRs' calibrated readings at a gain ratio of 1 (no noise, drift)
    yaw: np.ndarray         # (S, T+1) [rad]
    slip: np.ndarray        # (S, T+1) [m] downward slide since the recording began
    dropped: np.ndarray     # (S,) bool


def _column(params_list, name, index=None):
    values = [getattr(p, name) if index is None else getattr(p, name)[index] for p in params_list]
    return np.asarray(values, dtype=float)[:, None]


def simulate(params_list: list[SimParams], recordings, start_yaw=None) -> list[Prediction]:
    """Every recording replayed under every SimParams of params_list (one batch, vectorised).

    start_yaw: (sets, recordings) [rad] the start yaw of each replay (None: each recording's yaw0).
    """
    sets, n_rec = len(params_list), len(recordings)
    base = params_list[0]
    rate = base.physics_rate_hz
    if any(p.physics_rate_hz != rate for p in params_list):
        raise ValueError("every parameter set must share physics_rate_hz")
    dt = 1.0 / rate
    sub = {round(r.tick_dt * rate) for r in recordings}
    if len(sub) != 1 or min(sub) < 1:
        raise ValueError(f"recordings have different tactile periods ({sorted(r.tick_dt for r in recordings)} s); "
                         "identify them in separate runs")
    n_sub = sub.pop()
    horizon = max(r.n_ticks for r in recordings)
    commands = np.empty((horizon, n_rec, 3))
    for j, r in enumerate(recordings):
        commands[: r.n_ticks, j] = np.clip(r.commands, 0.0, 1.0)
        commands[r.n_ticks:, j] = commands[max(r.n_ticks - 1, 0), j]
    hold = np.stack([r.hold for r in recordings])          # (R, 3)

    col = lambda name, i=None: _column(params_list, name, i)  # noqa: E731  (S, 1)
    # per finger: arrays (3, S, 1) against states (3, S, R), so one numpy call serves all three fingers
    fingers = lambda name: np.stack([col(name, i) if isinstance(getattr(base, name), tuple)  # noqa: E731
                                     else col(name) for i in range(3)])
    c, fs = fingers("contact_stroke"), fingers("force_saturation_n")
    k_over_fs = fingers("finger_stiffness_n_per_m") / fs
    # (R1) with the signs folded in: thumb +a_t, index and middle -a/2
    arm = fingers("roll_arm") * np.array([1.0, -0.5, -0.5])[:, None, None]
    tau_act, v_max = col("actuator_time_constant_s"), col("actuator_speed_per_s")
    ln, rho, radius = col("normal_travel_m"), col("pad_radius_m"), col("radius_m")
    g_roll, yaw_max, tau_roll = col("roll_gain_rad"), col("yaw_limit_rad"), col("roll_time_constant_s")
    w_eps = col("drag_smoothing_rad_per_s")
    palm_torque = col("palm_friction_coefficient") * col("palm_normal_force_n") * col("radius_m")   # (R2)
    roll_coeff = 0.1875 * col("pad_hysteresis_loss") * col("contact_radius_m") / col("contact_radius_ref_force_n") \
        ** (1.0 / 3.0)
    # the FSR reading (fsr_model A1, H1): where each contact sits on its strip, and the sensor's play
    a_ref, n_ref = fingers("contact_radius_m"), fingers("contact_radius_ref_force_n")
    half_width = 0.5 * fingers("fsr_active_width_m")
    fsr_offset = np.stack([np.asarray([p.fsr_contact_offset_m[i] for p in params_list])[:, None]
                           for i in range(3)])
    walk_sign = np.asarray(CONTACT_WALK_SIGN)[:, None, None]
    play = np.asarray([hysteresis_width(p.fsr) for p in params_list])[None, :, None]
    actuation = np.asarray([p.fsr.actuation_n for p in params_list])[None, :, None]
    f_ref = np.asarray([p.fsr.f_ref_n for p in params_list])[None, :, None]
    mu, mass, grav = col("friction_coefficient"), col("mass_kg"), col("gravity_m_per_s2")
    visc, v_sat, drop = col("viscous_friction_s_per_m"), col("viscous_saturation_m_per_s"), col("drop_distance_m")
    weight = mass * grav
    mu2, mu_radius = mu * mu, mu * radius
    inv_tau_act, inv_tau_roll, inv_w_eps, inv_rho2 = 1.0 / tau_act, 1.0 / tau_roll, 1.0 / w_eps, 0.5 / rho
    half_radius, inv_radius, inv_v_sat = 0.5 * radius, 1.0 / radius, 1.0 / v_sat
    dt_over_mass = dt / mass
    ln_s = ln[None]

    shape = (sets, n_rec)
    start = [r.stroke[0] if r.start_stroke is None else r.start_stroke for r in recordings]
    s = np.broadcast_to(np.stack(start).T[:, None, :], (3,) + shape).copy()
    if start_yaw is None:
        start_yaw = np.asarray([r.yaw0 for r in recordings])[None, :]
    yaw = np.broadcast_to(np.asarray(start_yaw, dtype=float), shape).copy()
    # phi_off: the yaw at the hold stroke (R1), with the object settled at the start strokes. A rollout
    # through the graph can begin with the fingers off the hold (the reflex squeezes from the grasp on,
    # before the recorder's first sample); then phi_off is the start yaw less the start strokes' roll,
    # not the start yaw itself (a constant 2 deg of yaw off in graph recordings with a 0.06-stroke squeeze).
    offset = yaw - g_roll * (arm * (s - hold.T[:, None, :])).sum(axis=0)
    slip = np.zeros(shape)
    v = np.zeros(shape)
    alive = np.ones(shape, dtype=bool)
    alive_f = np.ones(shape)

    out_stroke = np.empty((horizon + 1, 3) + shape)
    out_normal = np.empty((horizon + 1, 3) + shape)
    out_yaw = np.empty((horizon + 1,) + shape)
    out_slip = np.empty((horizon + 1,) + shape)

    def contact_forces():
        arc = half_radius * yaw
        delta = ln_s * (s - c) - arc * arc * inv_rho2                              # (C1)
        # (C2); tanh(0) = 0 covers delta <= 0 (no contact)
        return fs * np.tanh(k_over_fs * np.maximum(delta, 0.0)) * alive_f

    memory = np.full((3,) + shape, np.nan)   # the play operator's state; NaN = open FSR (fresh load next)
    out_reading = np.empty((horizon + 1, 3) + shape)

    def reading():
        """The calibrated reading per unit gain ratio: F_ref exp(memory) (A1, H1, P1 inverted)."""
        nonlocal memory
        position = fsr_offset + walk_sign * (half_radius * yaw)
        a = a_ref * np.cbrt(np.maximum(n, 0.0) / n_ref)
        safe = np.maximum(a, 1e-300)
        upper = np.clip((half_width - position) / safe, -1.0, 1.0)
        lower = np.clip((-half_width - position) / safe, -1.0, 1.0)
        share = 0.25 * (3.0 * (upper - lower) - (upper ** 3 - lower ** 3))
        share = np.where(a > 0.0, share, (np.abs(position) <= half_width).astype(float))
        force = n * share
        on = force >= actuation
        log_force = np.log(np.maximum(force, 1e-300) / f_ref)
        fresh = np.where(np.isnan(memory), log_force, memory)
        memory = np.where(on, np.minimum(np.maximum(fresh, log_force), log_force + play), np.nan)
        return np.where(on, f_ref * np.exp(np.where(on, memory, 0.0)), 0.0)

    n = contact_forces()
    out_stroke[0], out_normal[0] = s, n
    out_yaw[0], out_slip[0] = yaw, slip
    out_reading[0] = reading()
    for tick in range(horizon):
        u = commands[tick].T[:, None, :]                                             # (3, 1, R)
        hold_term = hold.T[:, None, :]
        for _ in range(n_sub):
            s = s + dt * np.minimum(np.maximum((u - s) * inv_tau_act, -v_max), v_max)   # (A1)
            n = contact_forces()
            total = n.sum(axis=0)
            target = g_roll * (arm * (s - hold_term)).sum(axis=0) + offset          # (R1)
            target = np.minimum(np.maximum(target, -yaw_max), yaw_max)
            w = (target - yaw) * inv_tau_roll                                        # (R2)
            resistance = palm_torque + roll_coeff * (n * np.cbrt(n)).sum(axis=0)        # N^(4/3)
            need = resistance * np.tanh(w * inv_w_eps)
            capacity = mu_radius * total
            sliding = np.abs(need) > capacity
            if sliding.any():
                # the rate at which the smoothed Coulomb resistance equals the capacity
                w_allowed = w_eps * np.arctanh(np.minimum(capacity / resistance, 1.0 - 1e-16))
                w_new = np.where(w > 0.0, w_allowed, -w_allowed)
                offset = np.where(sliding & alive, offset - (w - w_new) * dt, offset)
                w = np.where(sliding, w_new, w)
                tangential = np.where(sliding, capacity, np.abs(need)) * inv_radius
            else:
                tangential = np.abs(need) * inv_radius
            yaw = yaw + w * dt * alive_f
            ratio = tangential / np.maximum(total, 1e-300)                           # (S1)
            vertical = total * np.sqrt(np.maximum(0.0, mu2 - ratio * ratio))
            stick = (v <= 0.0) & (weight <= vertical)                                # (S2)
            if stick.all():
                continue
            damping = visc * total / (1.0 + v * inv_v_sat)
            v_next = np.maximum(0.0, (v + dt * grav - vertical * dt_over_mass) / (1.0 + damping * dt_over_mass))
            moving = alive & ~stick
            slip = np.where(moving, slip + v_next * dt, slip)
            v = np.where(moving, v_next, 0.0)
            fell = moving & (slip >= drop)
            if fell.any():
                alive = alive & ~fell
                alive_f = alive.astype(float)
                v = np.where(fell, 0.0, v)
                n = n * alive_f   # the object has left the fingers: no force from this step on
        out_stroke[tick + 1], out_normal[tick + 1] = s, n   # the forces of the tick's last step (HandModel's _normal)
        out_yaw[tick + 1], out_slip[tick + 1] = yaw, slip
        out_reading[tick + 1] = reading()

    predictions = []
    for j, r in enumerate(recordings):
        end = r.n_ticks + 1
        predictions.append(Prediction(
            stroke=np.moveaxis(out_stroke[:end, :, :, j], 2, 0),
            normal=np.moveaxis(out_normal[:end, :, :, j], 2, 0),
            reading=np.moveaxis(out_reading[:end, :, :, j], 2, 0),
            yaw=out_yaw[:end, :, j].T.copy(), slip=out_slip[:end, :, j].T.copy(), dropped=~alive[:, j]))
    return predictions
