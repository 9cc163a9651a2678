"""Which constant identify does not fit spoils its likelihood on a trial's randomised hand (docs/identification.md).

    nice -n 10 python bench/sysid_unfitted_constants.py --sim-seed 7 --out /tmp/unfitted_s7

Records `--rollouts` in-process excitation rollouts (tic_sysid.synthetic.record_excitation, reflex on)
from the hidden hand hand_model.randomized_params(object, sim_seed), then evaluates identify's -log L
(fit.Identification's residuals) with every fitted constant at the hidden hand's value and the camera
latency at the recorder's, first with every other constant the hidden hand's, then with one of them at
a time set to the object file's value (the rest the hidden hand's). The fitted set is the one before
issue 22's randomised-hand fix (DEFAULT_PARAMETERS without the FSR contact offsets, rolling arms and
finger stiffness) unless --current. Prints -log L and its share per stream: strokes, forces, the drift
gains' prior (gprior), yaw, height. --bags evaluates recordings made elsewhere (the graph's) instead;
their start yaw is then each recording's first frames' mean, and the latency --latency. --fit then runs
identify's fit (today's constants, the object file's values for the rest) on the recordings and prints
each constant against the hidden hand's (bench_sysid_graph.comparable_truth's combinations); --keep-true
FIELD ... gives that fit the hidden hand's value of those SimParams fields instead of the object file's.
"""

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

UNFITTED = ("mass_kg", "radius_m", "finger_stiffness_n_per_m", "force_saturation_n", "roll_arm",
            "fsr_contact_offset_m", "fsr_calibration_gain")
ADDED = ("fsr_contact_offset", "roll_arm", "finger_stiffness")   # the fix's new lines in parameters.py


def main(argv=None) -> int:
    from tic_hand_driver.hand_model import params_from_object, randomized_params
    from tic_objects.objects import load_object
    from tic_reactive.calibration import SlipCalibration
    from tic_sysid.excitation import ExcitationSettings
    from tic_sysid.fit import START_YAW_RANGE_RAD, Identification
    from tic_sysid.parameters import DEFAULT_PARAMETERS, nominal_values
    from tic_sysid.recordings import load_recordings
    from tic_sysid.synthetic import CameraTruth, calibration_for, record_excitation

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--object", default="cup")
    parser.add_argument("--sim-seed", type=int, default=7)
    parser.add_argument("--rollouts", type=int, default=5)
    parser.add_argument("--duration", type=float, default=8.0)
    parser.add_argument("--latency", type=float, default=0.03, help="[s] the camera's stamping latency")
    parser.add_argument("--out", type=Path, help="folder for the in-process recordings")
    parser.add_argument("--bags", type=Path, help="evaluate these recordings instead (a folder of .mcap)")
    parser.add_argument("--current", action="store_true", help="today's fitted set, not the one before the fix")
    parser.add_argument("--fit", action="store_true", help="then fit today's constants and compare with the truth")
    parser.add_argument("--keep-true", nargs="*", default=[], metavar="FIELD",
                        help="SimParams fields the fit takes from the hidden hand (e.g. radius_m)")
    args = parser.parse_args(argv)
    spec = load_object(args.object)
    base = params_from_object(spec)
    hidden = randomized_params(spec, args.sim_seed)
    folder = args.bags
    if folder is None:
        folder = args.out
        folder.mkdir(parents=True, exist_ok=True)
        calibration = calibration_for(SlipCalibration.load(spec.slip_calibration_file), base, hidden)
        for i in range(args.rollouts):
            path = folder / f"excite{i:02d}.mcap"
            if not path.exists():
                record_excitation(path, hidden, args.sim_seed * 1000 + i, calibration, CameraTruth(args.latency),
                                  ExcitationSettings(duration_s=args.duration))
    recordings, _ = load_recordings(sorted(folder.glob("*.mcap")), base.drop_distance_m, report=print)
    parameters = DEFAULT_PARAMETERS if args.current else tuple(
        p for p in DEFAULT_PARAMETERS if not p.name.startswith(ADDED))
    names = [p.name for p in parameters]
    truth = dict(zip(names, nominal_values(parameters, hidden), strict=True))
    for i, finger in enumerate(("thumb", "index", "middle")):
        truth[f"fsr_gain_{finger}"] = hidden.fsr_gain[i] / hidden.fsr_calibration_gain[i]
    truth["camera_latency_s"] = args.latency
    print(f"{len(recordings)} recordings; {len(parameters)} fitted constants at the hidden hand's values")
    for name in UNFITTED:
        print(f"  {name:26s} object file {getattr(base, name)}  hidden hand {getattr(hidden, name)}")

    def evaluate(params, label):
        identification = Identification(recordings, params, parameters, progress=None)
        unit = identification.to_unit([truth[n] for n in names])
        start = np.full(len(recordings), 0.5)   # each recording's yaw0
        if args.bags is None:                   # in-process: the true start yaw is 0 (reset_grasp)
            start = 0.5 - np.asarray([r.yaw0 for r in recordings]) / (2.0 * START_YAW_RANGE_RAD)
        residual = identification.residuals_batch(np.concatenate([unit, start])[None, :])[0]
        kinds = (["strokes"] * 3 + ["forces", "gprior"] * 3 + ["yaw", "height"]) * len(recordings)
        shares, row = {}, 0
        for kind, n in zip(kinds, identification.part_lengths, strict=True):
            shares[kind] = shares.get(kind, 0.0) + 0.5 * float(residual[row:row + n] @ residual[row:row + n])
            row += n
        print(f"| {label} | {0.5 * float(residual @ residual):.0f} | "
              + " | ".join(f"{shares[k]:.0f}" for k in ("strokes", "forces", "gprior", "yaw", "height")) + " |",
              flush=True)

    print("| unfitted constants | -log L | strokes | forces | gprior | yaw | height |\n|---|---|---|---|---|---|---|")
    evaluate(hidden, "all the hidden hand's")
    for name in UNFITTED:
        evaluate(replace(hidden, **{name: getattr(base, name)}), f"{name} the object file's")
    evaluate(replace(hidden, **{n: getattr(base, n) for n in UNFITTED}), "all the object file's")
    if args.fit:
        import sys

        sys.path.insert(0, str(Path(__file__).parent))
        from bench_sysid_graph import true_values

        truth = dict(true_values(spec, args.sim_seed), camera_latency_s=args.latency)
        known = replace(base, **{name: getattr(hidden, name) for name in args.keep_true})
        result = Identification(recordings, known, progress=None).fit()
        print(result.summary())
        inside = []
        print("| constant | hidden hand | identified | 95 % interval | identifiable | truth inside |\n"
              "|---|---|---|---|---|---|")
        for e in result.estimates:
            hit = e.contains(truth[e.name]) if e.identifiable else None
            if hit is not None:
                inside.append(hit)
            print(f"| {e.name} | {truth[e.name]:.4g} | {e.value:.4g} | {e.interval[0]:.4g} .. {e.interval[1]:.4g} | "
                  f"{'yes' if e.identifiable else 'no'} | {'-' if hit is None else 'yes' if hit else '**no**'} |")
        print(f"-log L {result.cost:.0f}, the noise model expects {result.expected_cost:.0f} +- "
              f"{result.expected_cost_sd:.0f} ({'consistent' if result.consistent else 'NOT consistent'}); "
              f"{sum(inside)}/{len(inside)} identifiable constants hold the truth; {result.seconds:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
