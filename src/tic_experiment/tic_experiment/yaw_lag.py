"""How far the tracker's yaw is from the simulator's truth in recorded graph rollouts, and how the
simulator's ticks were paced (with --steps: what the hand did at each policy step).

The graph backend feeds the policy and the learner the latest tracker yaw at each step, the
in-process backend a frame rendered at the step itself. While the object turns, a yaw that arrives
late is wrong by (turn rate x age); this measures that error from a rollout's MCAP, comparing each
detected /object/state with the /sim/truth yaw interpolated at the moment the message was logged
(what the executor would have read then). Evaluation only: no controller sees the truth.

    python -m tic_experiment.yaw_lag 'results/demo-*/recordings/*.mcap'
"""

from __future__ import annotations

import argparse
import glob
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class YawErrorStats:
    n: int                      # detected tracker messages compared
    median_deg: float           # |tracker - truth| over all of them
    p90_deg: float
    n_turning: int              # those while the truth turned faster than the threshold
    turning_median_deg: float
    turning_p90_deg: float


def yaw_errors(tracker_t, tracker_yaw, truth_t, truth_yaw, truth_rate,
               turning_threshold: float = math.radians(20.0)) -> tuple[np.ndarray, np.ndarray]:
    """|tracker yaw - truth yaw at the tracker message's time| [deg] and whether the object turned then.

    Times in s on one clock (the recording's log time), yaws in rad, rate in rad/s; the truth is
    linearly interpolated (published at the tactile rate, 100 Hz). Tracker messages outside the
    truth's time span are left out (no extrapolation).
    """
    tracker_t, tracker_yaw = np.asarray(tracker_t, float), np.asarray(tracker_yaw, float)
    truth_t, truth_yaw, truth_rate = (np.asarray(a, float) for a in (truth_t, truth_yaw, truth_rate))
    if truth_t.size < 2 or np.any(np.diff(truth_t) <= 0):
        raise ValueError("need at least two truth samples with increasing times")
    inside = (tracker_t >= truth_t[0]) & (tracker_t <= truth_t[-1])
    t, yaw = tracker_t[inside], tracker_yaw[inside]
    error = np.degrees(np.abs(yaw - np.interp(t, truth_t, truth_yaw)))
    return error, np.abs(np.interp(t, truth_t, truth_rate)) > turning_threshold


def yaw_error_stats(error: np.ndarray, turning: np.ndarray) -> YawErrorStats:
    """Median and 90th percentile of the errors, all and while turning (NaN when there are none)."""
    def stats(values):
        return (float(np.median(values)), float(np.percentile(values, 90))) if values.size else (math.nan, math.nan)

    error, turning = np.asarray(error, float), np.asarray(turning, bool)
    return YawErrorStats(int(error.size), *stats(error), int(turning.sum()), *stats(error[turning]))


def tick_bursts(times, gap: float = 0.005) -> np.ndarray:
    """Sizes of the runs of samples published less than `gap` s apart (wall time): sim_hand publishes
    one sample per tick, so a late timer callback that runs k ticks at once shows as a burst of k."""
    times = np.asarray(times, float)
    if times.size == 0:
        return np.zeros(0, dtype=int)
    starts = np.r_[0, np.flatnonzero(np.diff(times) > gap) + 1, times.size]
    return np.diff(starts)


def read_recording(path: str):
    """(tracker_t, tracker_yaw) of detected /object/state, (truth_t, yaw, rate) of /sim/truth, and the
    age of every /object/state when it was logged [s]: log time minus its header stamp, i.e. the camera
    frame's stamp (sim_hand stamps a frame with the time of the state it shows)."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from tic_msgs.msg import ObjectState, SimTruth

    tracker, truth, ages = [], [], []
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/object/state", "/sim/truth"]):
            if channel.topic == "/object/state":
                state = deserialize_message(message.data, ObjectState)
                stamp = state.header.stamp
                ages.append(message.log_time * 1e-9 - (stamp.sec + 1e-9 * stamp.nanosec))
                if state.detected:   # a lost marker holds the last yaw: not a measurement
                    tracker.append((message.log_time * 1e-9, state.yaw))
            else:
                t = deserialize_message(message.data, SimTruth)
                truth.append((message.log_time * 1e-9, t.yaw, t.yaw_rate))
    tracker, truth = np.array(tracker).reshape(-1, 2), np.array(truth).reshape(-1, 3)
    # Messages logged in the same nanosecond (or out of order across topics' queues): one truth per time.
    _, first = np.unique(truth[:, 0], return_index=True)
    truth = truth[first]
    return tracker[:, 0], tracker[:, 1], truth[:, 0], truth[:, 1], truth[:, 2], np.array(ages)


def ages_at_steps(step_t, state_t, state_stamp) -> np.ndarray:
    """Age of the yaw each policy step acted on [s]: step time minus the frame stamp of the newest
    detected state logged before it (what the executor had then); NaN before the first state. All
    times on the recording's clock in s; state_t sorted."""
    step_t, state_t, state_stamp = (np.asarray(a, float) for a in (step_t, state_t, state_stamp))
    if state_t.shape != state_stamp.shape or np.any(np.diff(state_t) < 0):
        raise ValueError("state log times and stamps must be arrays of one length, log times sorted")
    newest = np.searchsorted(state_t, step_t, side="right") - 1
    ages = np.full(step_t.shape, np.nan)
    seen = newest >= 0
    ages[seen] = step_t[seen] - state_stamp[newest[seen]]
    return ages


def policy_steps(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(log time [s], u_p) of each policy step in a recording: a change of /policy/command (the executor
    re-publishes the same command at 50 Hz, so a new value marks a step)."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from tic_msgs.msg import PolicyCommand

    commands = []
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/policy/command"]):
            commands.append([message.log_time * 1e-9, *deserialize_message(message.data, PolicyCommand).stroke])
    commands = np.array(commands).reshape(-1, 4)
    if not len(commands):
        return np.zeros(0), np.zeros((0, 3))
    new = np.r_[True, np.any(np.abs(np.diff(commands[:, 1:], axis=0)) > 1e-12, axis=1)]
    return commands[new, 0], commands[new, 1:]


def detected_state_stamps(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(log time, header stamp) [s] of every detected /object/state, in log order."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from tic_msgs.msg import ObjectState

    rows = []
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/object/state"], log_time_order=True):
            state = deserialize_message(message.data, ObjectState)
            if state.detected:
                rows.append((message.log_time * 1e-9, state.header.stamp.sec + 1e-9 * state.header.stamp.nanosec))
    rows = np.array(rows).reshape(-1, 2)
    return rows[:, 0], rows[:, 1]


def print_steps(path: str) -> None:
    """Per policy step: time, u_p, and the truth (yaw, summed normal force, strokes) then."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    from tic_msgs.msg import SimTruth

    truth = []
    with open(path, "rb") as f:
        for _, _, message in make_reader(f).iter_messages(topics=["/sim/truth"]):
            t = deserialize_message(message.data, SimTruth)
            truth.append([message.log_time * 1e-9, t.yaw, float(np.sum(t.normal_force)), *t.stroke])
    truth = np.array(truth).reshape(-1, 6)
    step_t, step_u = policy_steps(path)
    if not len(step_t) or not len(truth):
        return
    for when, u_p in zip(step_t, step_u, strict=True):
        i = min(int(np.searchsorted(truth[:, 0], when)), len(truth) - 1)
        print(f"  t {when - step_t[0]:5.2f} s  u_p {np.round(u_p, 3)}"
              f"  yaw {math.degrees(truth[i, 1]):6.1f} deg  sum f {truth[i, 2]:5.2f} N"
              f"  strokes {np.round(truth[i, 3:], 3)}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("patterns", nargs="+", help="MCAP files or glob patterns (quote them)")
    p.add_argument("--turning-deg-s", type=float, default=20.0)
    p.add_argument("--steps", action="store_true",
                   help="also print, per recording, each policy step (a change of policy/command): the commanded "
                        "u_p, the true yaw, summed normal force and strokes then (compare with an in-process record)")
    a = p.parse_args(argv)
    errors, turning, ages, step_ages, rollouts = [], [], [], [], 0
    for pattern in a.patterns:
        for path in sorted(glob.glob(pattern)) or [pattern]:
            tracker_t, tracker_yaw, truth_t, truth_yaw, truth_rate, state_age = read_recording(path)
            if truth_t.size < 2:
                continue
            # One rollout at a time: the truth is interpolated within its own recording only.
            e, moving = yaw_errors(tracker_t, tracker_yaw, truth_t, truth_yaw, truth_rate,
                                   math.radians(a.turning_deg_s))
            errors.append(e)
            turning.append(moving)
            rollouts += 1
            ages.append(state_age)
            step_ages.append(ages_at_steps(policy_steps(path)[0], *detected_state_stamps(path)))
            gaps, bursts = np.diff(truth_t), tick_bursts(truth_t)
            print(f"{path}: sim/truth {truth_t.size} samples in {truth_t[-1] - truth_t[0]:.2f} s of wall time; "
                  f"gap between samples p99 {1000 * np.percentile(gaps, 99):.0f} ms, max {1000 * gaps.max():.0f} ms; "
                  f"ticks per burst median {np.median(bursts):g}, p90 {np.percentile(bursts, 90):g}, "
                  f"max {bursts.max()}")
            if a.steps:
                print_steps(path)
    if not rollouts:
        p.error("no recording with /sim/truth found")
    s = yaw_error_stats(np.concatenate(errors), np.concatenate(turning))
    print(f"{rollouts} rollouts, {s.n} detected tracker messages: |tracker - truth| median {s.median_deg:.2f} deg, "
          f"p90 {s.p90_deg:.2f} deg; while turning faster than {a.turning_deg_s:g} deg/s ({s.n_turning} "
          f"messages): median {s.turning_median_deg:.2f} deg, p90 {s.turning_p90_deg:.2f} deg")
    age = 1000 * np.concatenate(ages)
    if age.size:
        print(f"object/state age when logged (log time - frame stamp): median {np.median(age):.0f} ms, "
              f"p90 {np.percentile(age, 90):.0f} ms")
    at_steps = 1000 * np.concatenate(step_ages)
    at_steps = at_steps[np.isfinite(at_steps)]
    if at_steps.size:
        # what the in-process backend's camera_latency stands for (tic_experiment.sim_env.InProcessConfig)
        print(f"yaw age at the {at_steps.size} policy steps (step time - stamp of the newest detected frame): "
              f"median {np.median(at_steps):.0f} ms, p10 {np.percentile(at_steps, 10):.0f} ms, "
              f"p90 {np.percentile(at_steps, 90):.0f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
