"""Identification from excitation rollouts recorded through the graph (docs/identification.md has the figures).

    nice -n 10 python bench/bench_sysid_graph.py --rollouts 5 --duration 8 --nominal --out runs/sysid_graph

Starts the graph on sim_hand (the object file's constants with --nominal; else randomised from
--sim-seed, as a trial's hand is: tic_experiment's start_rollout_nodes), runs `excite_graph` in it
(reflex on, every rollout recorded by the rollout executor), stops the graph, runs `identify` on the
recordings as a user would, and compares each fitted constant with the simulated hand's own (the FSR
gains as true / calibrated gain; comparable_truth). Randomised, the constants identify does not fit (mass,
radius, the force saturations, the thumb's rolling arm) stay the object file's while sim_hand's are drawn
around them, as on a real hand measured with some error. The graph's camera latency has no single
true value here (the tracker's processing behind the frame's stamp), so it is printed, not judged.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import yaml


def true_values(spec, sim_seed: int | None) -> dict:
    """{constant: sim_hand's value} for identify's constants (camera latency: none); sim_seed None: nominal."""
    from tic_hand_driver.hand_model import params_from_object, randomized_params
    from tic_sysid.parameters import DEFAULT_PARAMETERS, nominal_values

    params = params_from_object(spec) if sim_seed is None else randomized_params(spec, sim_seed)
    values = dict(zip([p.name for p in DEFAULT_PARAMETERS], nominal_values(DEFAULT_PARAMETERS, params), strict=True))
    values.update(comparable_truth(params, params_from_object(spec)))
    values.pop("camera_latency_s", None)
    return values


def comparable_truth(params, nominal) -> dict:
    """The hand `params`'s values of the combinations identify can know, with `nominal` (the object file's)
    for the constants it keeps: the FSR gain as true / calibrated gain x F_sat / the file's F_sat and the
    stiffness / that ratio (the readings know g F_sat and k / F_sat), the rolling gain G_roll a_thumb / the
    file's a_thumb and the fingers' arms relative to the thumb's (R1 knows only those; parameters.py)."""
    from tic_sysid.parameters import DEFAULT_PARAMETERS

    names = {p.name for p in DEFAULT_PARAMETERS}
    thumb = params.roll_arm[0] / nominal.roll_arm[0]
    values = {"roll_gain_rad": params.roll_gain_rad * thumb}
    for i, finger in enumerate(("thumb", "index", "middle")):
        saturation = params.force_saturation_n[i] / nominal.force_saturation_n[i]
        values[f"fsr_gain_{finger}"] = params.fsr_gain[i] / params.fsr_calibration_gain[i] * saturation
        values[f"finger_stiffness_{finger}"] = params.finger_stiffness_n_per_m[i] / saturation
        values[f"roll_arm_{finger}"] = params.roll_arm[i] / thumb
    return {name: value for name, value in values.items() if name in names}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rollouts", type=int, default=5)
    parser.add_argument("--duration", type=float, default=8.0)
    parser.add_argument("--dt", type=float, default=0.05)
    parser.add_argument("--sim-seed", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0, help="excite_graph's seed (the schedules)")
    parser.add_argument("--object", default="cup")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--skip-recording", action="store_true", help="identify the recordings already in --out")
    parser.add_argument("--nominal", action="store_true",
                        help="sim_hand with the object file's constants (randomise:=false): the constants identify "
                             "does not fit are then the simulated hand's too")
    args = parser.parse_args(argv)

    from tic_bringup.launch import Graph
    from tic_experiment.experiment import start_rollout_nodes
    from tic_objects.objects import load_object
    from tic_sysid import identify

    spec = load_object(args.object)
    record_dir = args.out / "recordings"
    started_cpu, started = time.process_time(), time.monotonic()
    if not args.skip_recording:
        with Graph(args.out / "logs", env=dict(os.environ)) as graph:
            # the executor ends a rollout at 15 mm of slide, as the in-process excite does (drop at 25 mm)
            start_rollout_nodes(graph, spec, args.sim_seed, True, record_dir, {"slip_displacement": 0.015},
                                randomise=not args.nominal)
            excite = graph.start("tic_sysid", "excite_graph", "excite_graph", {
                "object": spec.name, "rollouts": args.rollouts, "seed": args.seed, "duration": args.duration,
                "dt": args.dt, "hold_time": 1.0, "timeout": 60.0})
            code = graph.wait(excite, timeout=args.rollouts * (args.duration + 60.0) + 60.0,
                              on_line=lambda line: print("  " + line.split("]: ", 1)[-1], flush=True))
        if code != 0:
            print(f"excite_graph failed (exit {code}); logs in {args.out / 'logs'}", file=sys.stderr)
            return 1
    recorded = time.monotonic() - started
    out = args.out / f"{spec.name}_identified.yaml"
    fit_started, fit_cpu = time.monotonic(), time.process_time()
    code = identify.main(["--bags", str(record_dir), "--object", args.object, "--out", str(out)])
    if code != 0:
        return code
    report = yaml.safe_load(out.with_name(out.stem + ".identification.yaml").read_text())
    truth = true_values(spec, None if args.nominal else args.sim_seed)
    print(f"\n{report['recordings_used']} recordings used, {len(report['recordings_left_out'])} left out; "
          f"recording {recorded:.0f} s wall, fit {time.monotonic() - fit_started:.0f} s wall / "
          f"{time.process_time() - fit_cpu:.0f} s CPU (this process; {time.process_time() - started_cpu:.0f} s "
          f"in all); -log L {report['cost']:.0f}, the noise model expects {report['expected_cost']:.0f} +- "
          f"{report['expected_cost_sd']:.0f} "
          f"({'consistent' if report['consistent_with_noise_model'] else 'NOT consistent'})")
    print("| constant | sim_hand's value | identified | 95 % interval | identifiable | truth inside |\n"
          "|---|---|---|---|---|---|")
    inside = []
    for c in report["constants"]:
        true = truth.get(c["name"])
        low, high = c["interval_95"]
        hit = "" if true is None or not c["identifiable"] else ("yes" if low <= true <= high else "**no**")
        if hit:
            inside.append(hit == "yes")
        shown = "-" if true is None else f"{true:.4g}"
        print(f"| {c['name']} | {shown} | {c['value']:.4g} | {low:.4g} .. {high:.4g} | "
              f"{'yes' if c['identifiable'] else 'no'} | {hit or '-'} |")
    print(f"identifiable constants with sim_hand's value inside their interval: {sum(inside)}/{len(inside)}")
    errors = [(c["name"], (c["value"] - truth[c["name"]]) / max(1e-300, (c["interval_95"][1] - c["interval_95"][0])
                                                                  / (2 * 1.96)))
              for c in report["constants"] if c["identifiable"] and c["name"] in truth]
    print("errors / (interval / 3.92):", {n: round(float(e), 2) for n, e in errors})
    print(f"uptime: {os.getloadavg()}")
    return 0 if inside and np.all(inside) else 3


if __name__ == "__main__":
    sys.exit(main())
