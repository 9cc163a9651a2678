"""Tuning batches (tuning seeds only): in-process trials, one JSON line per trial ("ROW {...}") with the
final yaw, reactions, mean E_r, each rollout's detail (largest turn rate in deg/s of the
measured yaw, smallest grip, largest step change of u_p, slip; for a linear policy, per finger, the share
of steps where its pre-squash output sits on gSat's flat part, slope under a tenth of the slope at the
centre, and where its command is within 2 % of a grasp bound) and the policy optimiser's
(iterations, status, J before, J after, predicted final yaw, its predicted std) per update, then one SUMMARY line
per (object, row). What docs/experiment.md's tuning tables were measured with:

    python bench/tuning_batch.py --objects cup bottle --strategies tic --trials 10
    python bench/tuning_batch.py --objects cup --strategies tic --additions slew_limit --set angle_width=0.35
    python bench/tuning_batch.py --objects cup --trials 20 --max-policy-iter 150
    python bench/tuning_batch.py --objects cup --first 4 --trials 1 --noise-offsets 0 1 2 3 --reflex-burst 5
    python bench/tuning_batch.py --objects cup --trials 20 --camera-latency 0.07
    python bench/tuning_batch.py --objects cup --trials 12 --sim-scale roll_gain_rad=0.5

(Until session 9 the default latency was 0; it is now the graph's 94 ms, as in the experiment runner.)

Seeds: experiment.trial_seed(object, strategy, trial, --seed-base), default 5000 (cup 5000-5009,
bottle 5100-5109), disjoint from the evaluation seeds. --set overrides LearnerSettings fields (floats).
"""

from __future__ import annotations

import argparse
import json
import time
from argparse import Namespace

import numpy as np

from tic_bringup.learning import LearnerSettings
from tic_bringup.rollout import GRAPH_CAMERA_LATENCY_S, RolloutSettings


def _bursty_reflex(controller, burst: int) -> None:
    """Let the reactive controller run on every burst-th tick only (on that tick's reading) and hand
    back its last output on the ticks in between, as a sim_hand that runs `burst` ticks in one late
    timer callback makes the graph's reactive_node do."""
    step = controller.step
    held = {"tick": 0, "out": None}

    def bursty(*args, **kwargs):
        if held["out"] is None or held["tick"] % burst == 0:
            held["out"] = step(*args, **kwargs)
        held["tick"] += 1
        return held["out"]

    controller.step = bursty


def _saturation(policy, record) -> dict:
    """Where a linear policy sat on its gSat squashing in this rollout, per finger: the share of steps with
    the slope d gSat / d u~ under a tenth of its value at u~ = 0 (the search's gradient through it nearly
    gone), and with the command within 2 % of the grasp bounds. Empty for other policies."""
    from tic_pilco.policies import LinearPolicy

    if not isinstance(policy, LinearPolicy):
        return {}
    u_tilde = policy._pre_squash_point(policy._normalise(record.states[:-1, :policy.state_dim]))
    slope = (9.0 * np.cos(u_tilde) + 3.0 * np.cos(3.0 * u_tilde)) / 12.0   # 1 at u~ = 0
    lower, upper = policy.action_lower, policy.action_upper
    near = (record.actions - lower < 0.02 * (upper - lower)) | (upper - record.actions < 0.02 * (upper - lower))
    return dict(flat_share=np.round((np.abs(slope) < 0.1).mean(axis=0), 2).tolist(),
                at_bound_share=np.round(near.mean(axis=0), 2).tolist())


def _override(text: str) -> tuple[str, object]:
    """--set name=value: a number where it reads as one, else the string (policy_kind=rbf)."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise SystemExit(f"--set {text!r}: expected name=value (a LearnerSettings field)")
    try:
        return name, float(value)
    except ValueError:
        return name, value


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=["cup"])
    p.add_argument("--strategies", nargs="+", default=["tic"])
    p.add_argument("--additions", nargs="*", default=[])
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--seed-base", type=int, default=5000)
    p.add_argument("--max-rollouts", type=int, default=11)
    p.add_argument("--max-policy-iter", type=int, default=LearnerSettings.max_policy_iter)
    p.add_argument("--dt", type=float, default=RolloutSettings.dt,
                   help="[s] the learner's time step (RolloutSettings.dt)")
    p.add_argument("--horizon", type=int, default=RolloutSettings.horizon,
                   help="steps a rollout (RolloutSettings.horizon); keep dt * horizon at the default 4 s to compare")
    p.add_argument("--set", nargs="*", default=[], help="LearnerSettings overrides name=value")
    p.add_argument("--out", default=None, help="JSON file for all rows")
    p.add_argument("--reflex-burst", type=int, default=1,
                   help="step the reflex once per N simulator ticks and hold its command in between, as when the "
                        "graph's sim_hand runs N ticks in one late timer callback (1 = every tick, the default)")
    p.add_argument("--camera-latency", type=float, default=GRAPH_CAMERA_LATENCY_S,
                   help="[s] age of the yaw at each step (InProcessConfig.camera_latency; default the graph's "
                        f"measured median, {GRAPH_CAMERA_LATENCY_S} s, as the experiment runner's; 0 = none)")
    p.add_argument("--noise-offsets", type=int, nargs="*", default=[0],
                   help="run each trial again with the simulator's and camera's noise drawn from seed + offset "
                        "(the same hand, object and random first actions): how much an outcome owes to the noise")
    p.add_argument("--sim-scale", nargs="*", default=[], metavar="FIELD=FACTOR",
                   help="SimParams fields scaled after each trial's randomisation, as the band's levels do "
                        "(the object file's slip calibration is kept, not taken again as the band does)")
    a = p.parse_args(argv)
    from tic_bringup import learning
    from tic_bringup.rollout import Strategy
    from tic_experiment.experiment import trial_seed
    from tic_experiment.sim_env import run_inprocess_trial

    updates = []
    original = learning.TicLearner.update

    def update(self, records, bounds):   # record what the optimiser did in each update
        policy = original(self, records, bounds)
        r = self.last_report
        updates.append(None if r is None else (
            r.optimisation.n_iterations, r.optimisation.status.name, round(r.optimisation.J_initial, 3),
            round(r.optimisation.J, 3), round(float(np.degrees(r.prediction.means[-1][0])), 1),
            round(float(np.degrees(np.sqrt(r.prediction.covs[-1][0, 0]))), 1)))
        return policy

    learning.TicLearner.update = update

    from tic_experiment import sim_env
    details = []
    run_rollout = sim_env.InProcessHandEnv.run_rollout

    def rollout(self, policy, request):   # what each rollout looked like (why learned policies slip)
        record, outcome = run_rollout(self, policy, request)
        if record.length > 0:
            yaw = np.degrees(record.states[:, 0])
            grip = record.states[:, 1:4].sum(axis=1)
            details.append(_saturation(policy, record) | dict(
                outcome=outcome.name, yaw0=round(float(yaw[0]), 1), policy_end=round(float(yaw[-1]), 1),
                steps=int(record.length), rate=round(float(np.max(np.abs(np.diff(yaw)))) / record.dt, 1),
                grip_min=round(float(grip[1:].min()), 2), grip0=round(float(grip[0]), 2),
                du=round(float(np.max(np.abs(np.diff(record.actions, axis=0)))) if record.length > 1 else 0.0, 3),
                ermax=round(float(np.nanmax(record.reactive_energy[1:])), 3),
                slip_mm=round(1000.0 * record.slip_displacement, 2)))
        return record, outcome

    sim_env.InProcessHandEnv.run_rollout = rollout
    noise = {"offset": 0}
    env_init = sim_env.InProcessHandEnv.__init__

    def init(self, object_name, seed, config=None, calibration=None):   # other noise, same hand and object
        env_init(self, object_name, seed, config, calibration)
        if a.reflex_burst > 1:
            _bursty_reflex(self.controller, a.reflex_burst)
        if noise["offset"]:
            from tic_hand_driver.hand_model import HandModel
            from tic_hand_driver.sim_camera import camera_rng
            self.model = HandModel(self.params, seed=seed + noise["offset"])
            self._rng = camera_rng(seed + noise["offset"])

    sim_env.InProcessHandEnv.__init__ = init
    args = Namespace(dt=a.dt, horizon=a.horizon, hold_time=RolloutSettings.hold_time, max_rollouts=a.max_rollouts,
                     max_policy_iter=a.max_policy_iter, additions=tuple(a.additions), camera_latency=a.camera_latency,
                     learner_overrides=dict(_override(x) for x in a.set),
                     sim_scales={k: float(v) for k, v in (x.split("=") for x in a.sim_scale)})
    rows = []
    for obj in a.objects:
        for name in a.strategies:
            for trial, offset in ((t, o) for t in range(a.first, a.first + a.trials) for o in a.noise_offsets):
                seed = trial_seed(obj, Strategy(name), trial, a.seed_base)
                noise["offset"] = offset
                started = time.monotonic()
                updates.clear()
                details.clear()
                r = run_inprocess_trial(args, obj, Strategy(name), trial, seed)
                row = dict(object=obj, strategy=name, additions=a.additions, trial=trial, seed=seed,
                           noise_offset=offset, status=r.status, n=len(r.rollouts),
                           secs=round(time.monotonic() - started, 1),
                           yaws=[round(x.final_yaw_deg, 1) for x in r.rollouts],
                           reactions=[x.reactions for x in r.rollouts], opt=list(updates),
                           er=[round(x.mean_reactive_energy, 3) for x in r.rollouts],
                           ermax=[round(x.max_reactive_energy, 3) for x in r.rollouts],
                           costs=[round(x.cost, 3) for x in r.rollouts], detail=list(details))
                print("ROW " + json.dumps(row), flush=True)
                rows.append(row)
    for obj in a.objects:
        for name in a.strategies:
            status = [r["status"] for r in rows if r["object"] == obj and r["strategy"] == name]
            secs = [r["secs"] for r in rows if r["object"] == obj and r["strategy"] == name]
            print(f"SUMMARY {obj} {'+'.join([name, *a.additions])} {a.set}: learned {status.count('learned')}/"
                  f"{len(status)} slipped {status.count('slipped')} not {status.count('not learned')} "
                  f"seconds per trial median {np.median(secs):.0f} (noise offsets {a.noise_offsets})")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
