"""The excitation protocol: finger commands that make the simulator's constants identifiable (pure).

A rollout of the protocol holds the grasp for `settle_s` (the start yaw and height), then plays
segments of random length, each a step of the command to a new point inside the grasp bounds:

  common mode  (all three fingers together): squeezes and loosens the grip. Loosening towards the
               contact, with a fast turn there, makes the contacts slide and the object creep:
               friction, turning resistance and the creep law; the reflex (on) closes the fingers
               again, so the object is not dropped.
  differential (thumb against index and middle): rolls the object; steps of several sizes and
               lengths turn it at several rates (rolling gain, turning resistance, the latency of
               the camera behind the strokes) and, when fast, make the contacts slide (friction).
  per finger   small independent steps: each finger's contact stroke and FSR gain (its force over
               stroke), the actuator lag (small steps) and speed limit (large ones).

Segments last 0.3-1.2 s: longer than the actuator's lag (50 ms) and the object's roll lag (80 ms), so
each settles, and short enough that 12 s hold a dozen. The schedule is a function of the seed: the
same rollout can be replayed on the real hand and on the simulator.

Through the graph (graph_excitation, `excite_graph`) the schedule is sampled at the rollout's control
period and sent as a tic_pilco SchedulePolicy (tic_msgs TYPE_SCHEDULE): step k's command is
command_at(schedule, k dt).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ExcitationSettings:
    duration_s: float = 12.0          # [s] one rollout
    settle_s: float = 0.6             # [s] hold at the grasp first (start yaw, height)
    segment_s: tuple[float, float] = (0.3, 1.2)   # [s] segment length range
    common_range: tuple[float, float] = (-0.22, 0.12)  # [stroke] common-mode offset from the hold
    differential: float = 0.08        # [stroke] largest thumb-against-fingers step (about 90 deg at the
                                      #   largest rolling gain of the prior range, 10 rad per stroke)
    per_finger: float = 0.05          # [stroke] largest independent step of one finger
    loosen_probability: float = 0.25  # share of segments that loosen the grip to the contact (creep)

    def __post_init__(self):
        if not (self.duration_s > self.settle_s >= 0.0):
            raise ValueError(f"ExcitationSettings: duration_s {self.duration_s} must exceed settle_s {self.settle_s}")
        lo, hi = self.segment_s
        if not 0.0 < lo <= hi:
            raise ValueError(f"ExcitationSettings.segment_s {self.segment_s} must be 0 < low <= high")


def excitation_schedule(seed: int, hold, lower, upper, settings: ExcitationSettings = ExcitationSettings()):
    """[(start time [s], command (3,))] of one rollout: the hold, then the segments, inside the bounds."""
    rng = np.random.default_rng([int(seed), 0xE1C])
    hold, lower, upper = (np.asarray(v, dtype=float) for v in (hold, lower, upper))
    schedule = [(0.0, hold.copy())]
    t = settings.settle_s
    pattern = np.array([1.0, -1.0, -1.0])
    while t < settings.duration_s:
        if rng.uniform() < settings.loosen_probability:
            # towards the contact, 0.02-0.10 stroke beyond it (the reflex decides how far it goes), with a
            # fast turn at that low grip: the contacts slide (friction, turning resistance) and, while
            # they do, the friction left for the weight shrinks (S1), so the object creeps (creep law)
            diff = rng.uniform(-settings.differential, settings.differential)
            command = lower + rng.uniform(0.02, 0.10) + diff * pattern + rng.uniform(-0.02, 0.02, 3)
        else:
            common = rng.uniform(*settings.common_range)
            diff = rng.uniform(-settings.differential, settings.differential)
            command = hold + common + diff * pattern + rng.uniform(-settings.per_finger, settings.per_finger, 3)
        schedule.append((t, np.clip(command, lower, upper)))
        t += rng.uniform(*settings.segment_s)
    return schedule


def command_at(schedule, t: float) -> np.ndarray:
    """The schedule's command at time t (piecewise constant)."""
    command = schedule[0][1]
    for start, value in schedule:
        if start > t:
            break
        command = value
    return command


def schedule_commands(schedule, dt: float, horizon: int) -> np.ndarray:
    """(horizon, 3) the schedule sampled at the control steps: row k = command_at(schedule, k dt)."""
    if not (dt > 0.0) or int(horizon) < 1:
        raise ValueError(f"schedule_commands: dt {dt} must be > 0 and horizon {horizon} >= 1")
    return np.array([command_at(schedule, k * dt) for k in range(int(horizon))])


def excitation_horizon(settings: ExcitationSettings, dt: float) -> int:
    """Control steps of one rollout of `settings.duration_s` at period dt."""
    return max(1, int(round(settings.duration_s / dt)))


def excitation_policy(seed: int, hold, lower, upper, dt: float, settings: ExcitationSettings = ExcitationSettings(),
                      state_dim: int = 4):
    """The rollout of `seed` as an open-loop SchedulePolicy for the rollout executor (inside [lower, upper])."""
    from tic_pilco.policies import SchedulePolicy

    schedule = excitation_schedule(seed, hold, lower, upper, settings)
    commands = schedule_commands(schedule, dt, excitation_horizon(settings, dt))
    return SchedulePolicy(state_dim, 3, lower, upper, commands)
