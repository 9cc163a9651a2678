"""Hidden-truth validation: record from a simulator with drawn constants, identify, compare (pure).

One draw: constants drawn inside their prior ranges (synthetic.draw_truth), `rollouts` excitation
rollouts recorded from that hidden simulator (sensor noise, FSR drift, camera latency, stroke
quantisation, registration error), the identification run on the files as a user would, then

  coverage   for each constant reported identifiable: is the truth inside its 95 % interval?
  prediction held-out rollouts (a turn to the goal and back, commands the fit never saw) replayed
             through the identified and the true simulator: RMS yaw difference [deg] and the
             difference of their largest slide [mm]
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tic_sysid.excitation import ExcitationSettings
from tic_sysid.parameters import DEFAULT_PARAMETERS


@dataclass
class DrawResult:
    seed: int
    truth: dict
    estimates: list
    covered: dict            # name -> bool, identifiable constants only
    non_identifiable: list
    yaw_rms_deg: list        # per held-out rollout
    slide_difference_mm: list
    fit_seconds: float
    left_out: int
    cost_gap: float = float("nan")       # -log L at the truth minus at the fit
    expected_gap: float = float("nan")   # what the noise model expects of it
    covered_by_variant: dict = None      # covariance variant -> {name: truth inside its 95 % interval}
    errors_in_sigma: dict = None         # name -> (estimate - truth) / sigma, in the fit's coordinates
    consistent: bool = True              # the tool's own check (FitResult.consistent): False is a flagged fit


def held_out_schedule(hold, lower, upper, seed: int, duration: float):
    """A policy-like rollout: a differential ramp towards a turn, a hold, a squeeze, a return."""
    rng = np.random.default_rng([seed, 0x40D])
    pattern = np.array([1.0, -1.0, -1.0])
    turn = rng.uniform(0.04, 0.08) * rng.choice([-1.0, 1.0])
    schedule = [(0.0, hold)]
    steps = 8
    for i in range(1, steps + 1):
        schedule.append((0.5 + 0.25 * i, np.clip(hold + turn * i / steps * pattern, lower, upper)))
    schedule.append((duration * 0.6, np.clip(hold + turn * pattern - 0.08, lower, upper)))
    schedule.append((duration * 0.8, np.clip(hold, lower, upper)))
    return schedule


def run_draw(seed: int, workdir: Path, object_name: str = "cup", rollouts: int = 6, duration: float = 10.0,
             held_out: int = 2, progress=None) -> DrawResult:
    from tic_hand_driver.hand_model import params_from_object
    from tic_objects.objects import load_object
    from tic_reactive.calibration import SlipCalibration
    from tic_sysid.fit import START_YAW_RANGE_RAD, Identification, rms_yaw_difference
    from tic_sysid.recordings import load_recording, load_recordings
    from tic_sysid.replay import simulate
    from tic_sysid.synthetic import CameraTruth, calibration_for, draw_truth, record_excitation, true_simulator

    spec = load_object(object_name)
    base = params_from_object(spec)
    truth_params, observation, truth = draw_truth(base, DEFAULT_PARAMETERS, seed)
    calibration = calibration_for(SlipCalibration.load(spec.slip_calibration_file), base, truth_params)
    hidden = true_simulator(truth_params, observation)
    camera = CameraTruth(observation["camera_latency_s"])
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    settings = ExcitationSettings(duration_s=duration)
    for i in range(rollouts):
        record_excitation(workdir / f"draw{seed}_excite{i:02d}.mcap", hidden, seed * 1000 + i, calibration, camera,
                          settings)
    recordings, rejected = load_recordings(sorted(workdir.glob(f"draw{seed}_excite*.mcap")), base.drop_distance_m,
                                           report=progress or (lambda line: None))
    started = time.monotonic()
    identification = Identification(recordings, base, progress=progress)
    result = identification.fit()
    seconds = time.monotonic() - started
    covered = {e.name: e.contains(truth[e.name]) for e in result.estimates if e.identifiable}
    # the likelihood's check: how far below the truth the fit lies, against what the noise model expects
    truth_unit = identification.to_unit([truth[p.name] for p in identification.parameters])
    # the true start yaw is 0 (reset_grasp with the operator's confirmation), in the nuisance's coordinates
    true_start = 0.5 - np.asarray([r.yaw0 for r in recordings]) / (2.0 * START_YAW_RANGE_RAD)
    truth_residual = identification.residuals_batch(np.concatenate([truth_unit, true_start])[None, :])[0]
    cost_gap = 0.5 * float(truth_residual @ truth_residual) - result.cost
    fit_unit = identification.to_unit([e.value for e in result.estimates])
    errors = {e.name: float((fit_unit[i] - truth_unit[i]) / max(e.sigma_z, 1e-300))
              for i, e in enumerate(result.estimates)}
    by_variant = {name: {e.name: bool(abs(fit_unit[i] - truth_unit[i]) <= 1.959964 * sig[i])
                         for i, e in enumerate(result.estimates) if e.identifiable}
                  for name, sig in result.sigma_variants.items()}
    # held-out: recorded from the hidden simulator, replayed through the true and the identified one
    yaw_rms, slide = [], []
    for j in range(held_out):
        path = workdir / f"draw{seed}_heldout{j}.mcap"
        from tic_hand_driver.hand_model import HandModel

        probe = HandModel(hidden, seed=seed * 1000 + 500 + j)
        probe.reset_grasp(operator_confirmed=True)
        lower, upper = probe.grasp_bounds
        schedule = held_out_schedule(probe.hold_stroke, lower, upper, seed * 10 + j, duration)
        record_excitation(path, hidden, seed * 1000 + 500 + j, calibration, camera, settings, schedule=schedule)
        try:
            recording = load_recording(path, base.drop_distance_m)
        except ValueError:
            continue
        # the true simulator: the hidden constants, contact and all; the identified one: the fit's
        true_run = simulate([replace(truth_params)], [recording])[0]
        fitted_run = simulate([result.params], [recording])[0]
        yaw_rms.append(rms_yaw_difference(fitted_run.yaw[0], true_run.yaw[0]))
        slide.append(1000.0 * abs(float(fitted_run.slip[0].max()) - float(true_run.slip[0].max())))
    return DrawResult(seed, truth, result.estimates, covered,
                      [e.name for e in result.estimates if not e.identifiable], yaw_rms, slide, seconds, len(rejected),
                      cost_gap, result.expected_gap, by_variant, errors, bool(result.consistent))


def coverage_table(draws: list[DrawResult]) -> list[tuple[str, int, int]]:
    """(constant, draws in which it was identifiable, of those with the truth inside the interval)."""
    rows = []
    for p in DEFAULT_PARAMETERS:
        flags = [d.covered[p.name] for d in draws if p.name in d.covered]
        rows.append((p.name, len(flags), int(sum(flags))))
    return rows


def finite_or_nan(values) -> float:
    values = [v for v in values if math.isfinite(v)]
    return float(np.median(values)) if values else float("nan")
