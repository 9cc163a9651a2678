"""Excitation rollouts on the simulator, recorded to MCAP like any rollout (pure: no rclpy).

In-process, as tic_experiment.sim_env runs the graph's nodes: the simulated hand (HandModel, with its FSR
noise and drift), the reflex (tic_reactive's ReactiveController, on, with the object's slip
calibration) and the camera seen through the tracker's documented noise: each frame's yaw with a
one-sigma error yaw_std drawn in the tracker's measured range (docs/tracker.md: median errors
0.07-0.35 deg, p95 up to 1.9 deg; the frame carries its yaw_std as the tracker's does) and the height
with 0.3 mm. The camera stamps a frame `camera_latency_s` after its exposure (a USB camera's driver
stamps on arrival); the fit does not know that latency. Strokes are reported as the ADA's firmware
does, in steps of 1/80 stroke. The grasp's registered contact (the bounds' lower) differs from the
true contact by a registration error.

The files hold the rollout executor's topics (tactile, hand/state, hand/command, hand/grasp_bounds,
policy/command, reactive/state, object/state, sim/truth) and its tic_rollout / tic_rollout_end
metadata, written with tic_recording's BagWriter.

    ./tic run tic_sysid excite --object cup --rollouts 20 --seed 3 --out runs/excite
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tic_recording.topics import DEFAULT_TOPICS
from tic_sysid.excitation import ExcitationSettings, command_at, excitation_schedule

# the recorded graph's topics that the excitation rollouts write (no camera: the yaw comes as object/state)
TOPIC_TYPES = {topic: DEFAULT_TOPICS[topic] for topic in (
    "tactile", "hand/state", "hand/command", "hand/grasp_bounds", "policy/command", "reactive/state",
    "object/state", "sim/truth")}
TACTILE_RATE_HZ = 100.0
CAMERA_RATE_HZ = 30.0
YAW_STD_RANGE_DEG = (0.15, 0.5)   # tracker's per-frame one sigma, docs/tracker.md (see module docstring)
HEIGHT_STD_M = 0.0003
STROKE_STEP = 1.0 / 80.0          # ADA position resolution (docs/hardware.md: P 10..90 over the stroke)
REGISTRATION_SIGMA = 0.01         # [stroke] error of the registered contact (assumed)


@dataclass(frozen=True)
class CameraTruth:
    latency_s: float = 0.03


def _stamp(t: float) -> dict:
    ns = int(round(t * 1e9))
    return {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": ""}


class _Writer:
    def __init__(self, path: Path):
        from mcap_ros2._dynamic import serialize_dynamic

        from tic_recording.mcap_writer import BagWriter, TopicSpec, message_definition

        self._encode = {}
        for topic, type_name in TOPIC_TYPES.items():
            self._encode[topic] = serialize_dynamic(type_name, message_definition(type_name))[type_name]
        self.writer = BagWriter(path, {"/" + t: TopicSpec(ty) for t, ty in TOPIC_TYPES.items()})

    def write(self, topic: str, log_time: float, message: dict):
        self.writer.write("/" + topic, self._encode[topic](message), int(round(log_time * 1e9)))


def record_excitation(path, params, seed: int, calibration, camera: CameraTruth = CameraTruth(),
                      settings: ExcitationSettings | None = None, reflex: bool = True,
                      schedule=None, t_start: float = 100.0,
                      stop_slide_m: float = 0.015) -> dict:
    """One excitation rollout of the hand `params` (the hidden truth) recorded to `path`.

    Returns what happened: {'dropped', 'max_slide_m', 'reactions'}. `schedule` overrides the
    excitation (a list of (time, command)), e.g. a held-out policy-like rollout.
    """
    from tic_hand_driver.hand_model import HandModel
    from tic_reactive.reactive_node import DEFAULT_GAIN
    from tic_reactive.slip_law import ControllerConfig, ReactiveController, SlipLaw

    settings = settings or ExcitationSettings()
    rng = np.random.default_rng([int(seed), 0x5E1D])
    model = HandModel(params, seed=seed)
    model.reset_grasp(operator_confirmed=True)
    true_contact = model.grasp_stroke
    registered = np.clip(true_contact + np.clip(rng.normal(0.0, REGISTRATION_SIGMA, 3), -0.03, 0.03), 0.0, 1.0)
    lower, upper = registered, np.minimum(1.0, registered + params.stroke_span)
    hold = model.hold_stroke
    controller = ReactiveController(ControllerConfig(
        law=SlipLaw(gain=DEFAULT_GAIN, calibration=calibration), tactile_timeout=0.05, policy_timeout=1e9))
    controller.new_grasp(lower, upper, hold)
    controller.set_enabled(reflex)
    if schedule is None:
        schedule = excitation_schedule(seed, hold, lower, upper, settings)
    out = _Writer(Path(path))
    dt = 1.0 / TACTILE_RATE_HZ
    ticks = int(round(settings.duration_s * TACTILE_RATE_HZ))
    out.write("hand/grasp_bounds", t_start, {"header": _stamp(t_start), "lower": lower.tolist(),
                                             "upper": upper.tolist(), "hold": hold.tolist()})
    command = hold.copy()
    policy = None
    frame_every = TACTILE_RATE_HZ / CAMERA_RATE_HZ
    next_frame = 0.0
    reactions, max_slide = 0, 0.0
    for k in range(ticks + 1):
        if k:
            model.step(command, dt)
        t = t_start + k * dt
        reading = model.read_tactile()
        truth = model.truth
        out.write("tactile", t + 2e-4, {"header": _stamp(t), "force": reading.force.tolist(),
                                        "raw": [int(v) for v in reading.raw], "valid": reading.valid.tolist()})
        measured = np.round(truth.stroke / STROKE_STEP) * STROKE_STEP
        out.write("hand/state", t + 2e-4, {"header": _stamp(t), "stroke": measured.tolist(),
                                           "commanded_stroke": command.tolist(), "status": 0, "message": ""})
        out.write("sim/truth", t + 2e-4, {
            "header": _stamp(t), "yaw": truth.yaw, "yaw_rate": truth.yaw_rate,
            "slip_displacement": truth.slip_displacement, "slip_velocity": truth.slip_velocity,
            "normal_force": truth.normal_force.tolist(), "stroke": truth.stroke.tolist(),
            "dropped": truth.dropped, "object_name": params.name})
        max_slide = max(max_slide, truth.slip_displacement)
        u_p = command_at(schedule, k * dt)
        if policy is None or np.any(u_p != policy):
            policy = u_p
            controller.set_policy(u_p, now=t)
            out.write("policy/command", t + 1e-4, {"header": _stamp(t), "stroke": u_p.tolist()})
        step = controller.step(reading.force, t, t, reading.valid)
        if step.command is not None:
            command = np.asarray(step.command, dtype=float)
            out.write("hand/command", t + 5e-4, {"header": _stamp(t), "stroke": command.tolist()})
        reactions += int(step.reaction)
        out.write("reactive/state", t + 5e-4, {
            "header": _stamp(t), "alpha_slip": _finite(step.alpha_slip), "alpha_des": calibration_alpha(controller),
            "error": _finite(step.error), "energy": _finite(step.energy), "reaction": bool(step.reaction),
            "u_policy": list(step.u_policy), "u_reactive": list(step.u_reactive),
            "u": list(step.command if step.command is not None else command), "grasp_class": int(step.grasp_class),
            "active": bool(step.active), "status": int(step.status)})
        if k >= next_frame:
            next_frame += frame_every
            sigma = math.radians(rng.uniform(*YAW_STD_RANGE_DEG))
            stamp = t + camera.latency_s
            out.write("object/state", stamp + 0.03, {
                "header": _stamp(stamp), "detected": not truth.dropped,
                "yaw": truth.yaw + rng.normal(0.0, sigma), "yaw_std": sigma,
                "height": -truth.slip_displacement + rng.normal(0.0, HEIGHT_STD_M), "quality": 1.0,
                "marker_id": 10})
        if truth.dropped or truth.slip_displacement > stop_slide_m:
            break   # as the executor's slip rule ends a rollout; a creep before it is data for the fit
    out.writer.add_metadata("tic_rollout", {"experiment": "excitation", "object": params.name, "seed": seed,
                                            "reflex": reflex, "protocol": "tic_sysid.excitation"})
    out.writer.close({"dropped": bool(model.truth.dropped), "max_slide_m": max_slide, "reactions": reactions})
    return {"dropped": bool(model.truth.dropped), "max_slide_m": max_slide, "reactions": reactions}


def _finite(value) -> float:
    return float(value) if math.isfinite(value) else 0.0


def calibration_alpha(controller) -> float:
    return float(controller.config.law.alpha_des)


def draw_truth(base, parameters, seed: int):
    """Hidden constants: each fitted constant drawn uniformly in its transformed prior range.

    Returns (SimParams, observation dict, {name: value}). Contact strokes are drawn around the base's.
    """
    from tic_sysid.parameters import apply, nominal_values

    rng = np.random.default_rng([int(seed), 0x7207])
    nominal = nominal_values(parameters, base)
    values = []
    for p, x in zip(parameters, nominal, strict=True):
        lo, hi = p.natural_bounds(x)
        if p.relative_to_nominal:   # keep a margin: the fit's range is centred on the registered contact
            lo, hi = x + 0.6 * p.bounds[0], x + 0.6 * p.bounds[1]
        values.append(float(p.from_z(rng.uniform(p.to_z(lo), p.to_z(hi)))))
    params, observation = apply(parameters, values, base)
    return params.validate(), observation, dict(zip([p.name for p in parameters], values, strict=True))


def calibration_for(calibration, nominal_params, hidden_params):
    """The slip calibration of the hidden hand, as the bring-up measures it before the excitation.

    The grip an object needs is m g / mu (S1); the calibration's force scale follows it. Running
    tic_experiment's slip_calibration on every hidden hand would cost minutes per draw; this scaling is
    the first-order effect (the object file's calibration is for the nominal constants).
    """
    from dataclasses import replace

    need = hidden_params.mass_kg / hidden_params.friction_coefficient
    nominal = nominal_params.mass_kg / nominal_params.friction_coefficient
    return replace(calibration, force_scale=np.asarray(calibration.force_scale) * (need / nominal))


def true_simulator(base, observation):
    """The hand whose sensors have the drawn FSR gains (ratio of true to calibrated gain)."""
    from dataclasses import replace

    ratio = np.asarray(observation["fsr_gain_ratio"], dtype=float)
    return replace(base, fsr_gain=tuple(float(g) for g in np.asarray(base.fsr_calibration_gain) * ratio))


def main(argv=None) -> int:
    from tic_hand_driver.hand_model import params_from_object
    from tic_objects.objects import load_object
    from tic_reactive.calibration import SlipCalibration

    parser = argparse.ArgumentParser(prog="excite", description=(
        "Excitation rollouts (tic_sysid.excitation) on the in-process simulator with the reflex on, "
        "recorded to MCAP like any rollout; the input of `identify`."))
    parser.add_argument("--object", default="cup", help="object name (cup, bottle) or object file")
    parser.add_argument("--rollouts", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=12.0, help="[s] per rollout")
    parser.add_argument("--latency", type=float, default=0.03, help="[s] the simulated camera's stamping latency")
    parser.add_argument("--out", required=True, help="folder for the .mcap files (created)")
    args = parser.parse_args(argv)
    spec = load_object(args.object)
    params = params_from_object(spec)
    calibration = SlipCalibration.load(spec.slip_calibration_file)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for i in range(args.rollouts):
        path = out / f"excitation_{spec.name}_seed{args.seed}_rollout{i:02d}.mcap"
        if path.exists():
            print(f"{path} exists: left as it is", file=sys.stderr)
            continue
        result = record_excitation(path, params, args.seed * 1000 + i, calibration, CameraTruth(args.latency),
                                   ExcitationSettings(duration_s=args.duration))
        print(f"{path}: {args.duration:g} s, max slide {result['max_slide_m'] * 1000:.1f} mm, "
              f"{result['reactions']} reflex reactions{', DROPPED' if result['dropped'] else ''}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
