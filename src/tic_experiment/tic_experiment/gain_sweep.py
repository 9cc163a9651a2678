"""Choose K the way the paper did (by trial), but against the simulator: sweep the reactive gain over
randomised cups and bottles held by a weak policy command, and print drops, slip, command jitter and
the steady pseudo-energy per gain. Pure (no ROS); needs both tic_hand_driver.hand_model and
tic_reactive, so it lives above both.

    ./tic run tic_experiment gain_sweep                     # K in 0 0.5 1 1.5 2 3 5, 12 seeds per object
    ./tic run tic_experiment gain_sweep --gains 1 2 --seeds 4 --duration 10
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

import numpy as np

from tic_objects.objects import load_object
from tic_reactive.calibration import SlipCalibration
from tic_reactive.slip_law import ControllerConfig, ReactiveController, SlipLaw


@dataclass(frozen=True)
class HoldTrial:
    dropped: bool
    slip_m: float          # [m] true slip displacement at the end
    jitter: float          # [stroke] largest per-finger std of the command over the last 2 s
    steady_energy: float   # [1] mean E_r over the last 1 s


def hold_trial(obj: str, seed: int, gain: float, duration: float = 6.0, rate_hz: float = 100.0,
               weak_overclosure: float = 0.05, calibration: SlipCalibration | None = None) -> HoldTrial:
    """reset_grasp, then hold u_p = contact + weak_overclosure with the loop on (gain > 0) or off."""
    from tic_hand_driver.hand_model import HandModel, randomized_params

    model = HandModel(randomized_params(load_object(obj), seed=seed), seed=seed)
    model.reset_grasp()
    lower, upper = model.grasp_bounds
    law = SlipLaw(gain=(gain, gain, gain), calibration=calibration or SlipCalibration.default())
    controller = ReactiveController(ControllerConfig(law=law, tactile_timeout=1.0, policy_timeout=1e9,
                                                     enabled=gain > 0))
    controller.set_bounds(lower, upper)
    controller.set_policy(model.grasp_stroke + weak_overclosure, now=0.0)
    period = 1.0 / rate_hz
    commands, energies = [], []
    for _ in range(int(round(duration * rate_hz))):
        reading = model.read_tactile()
        out = controller.step(reading.force, model.time, model.time, reading.valid)
        model.step(np.asarray(out.command), period)
        commands.append(out.command)
        energies.append(out.energy)
    commands = np.asarray(commands)
    last_2s, last_1s = int(2 * rate_hz), int(rate_hz)
    truth = model.truth
    return HoldTrial(truth.dropped, truth.slip_displacement, float(commands[-last_2s:].std(axis=0).max()),
                     float(np.nanmean(energies[-last_1s:])))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Sweep the reactive gain K against the simulated hand.")
    parser.add_argument("--gains", type=float, nargs="+", default=[0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0])
    parser.add_argument("--seeds", type=int, default=12, help="randomised trials per object")
    parser.add_argument("--duration", type=float, default=6.0, help="[s] hold time per trial")
    parser.add_argument("--calibration", default=None, help="SlipCalibration YAML (default: built-in)")
    args = parser.parse_args(argv)
    if any(g < 0 for g in args.gains) or args.seeds < 1 or args.duration <= 0:
        parser.error("gains must be >= 0, --seeds >= 1 and --duration > 0")
    try:
        calibration = SlipCalibration.load(args.calibration) if args.calibration else None
    except ValueError as error:   # CalibrationFileError: names the file and the field
        parser.error(str(error))
    print(f"weak grasp (contact + 0.05 stroke) held {args.duration:g} s, {args.seeds} seeds per object")
    print(f"{'K':>5} | {'object':7} | drops | worst slip [mm] | jitter [stroke] | steady E_r")
    for gain in args.gains:
        for obj in ("cup", "bottle"):
            trials = [hold_trial(obj, s, gain, args.duration, calibration=calibration) for s in range(args.seeds)]
            energies = [t.steady_energy for t in trials]
            print(f"{gain:5.2f} | {obj:7} | {sum(t.dropped for t in trials):5d} | "
                  f"{1e3 * max(t.slip_m for t in trials):15.3f} | {max(t.jitter for t in trials):15.4f} | "
                  f"{min(energies):.3f}-{max(energies):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
