"""`identify`: recorded rollouts in, an object file of the identified simulator out.

    ./tic run tic_sysid identify --bags runs/excite --object cup --out runs/cup_identified.yaml

Reads every .mcap named (folders: their *.mcap), leaves out each recording that cannot be used with a
line naming the file and why, fits the constants of tic_sysid.parameters.DEFAULT_PARAMETERS by
maximum likelihood (tic_sysid.fit), prints each with its 95 % interval and whether the data identify
it (and if not, which motion would), and writes:

  <out>                   an object file of the same schema as the input (tic_objects.objects): its
                          physical section with the identified constants (the non-identifiable ones
                          keep the input's value), task, markers and camera unchanged, the slip
                          calibration path pointing at the input's calibration file
  <out stem>.identification.yaml  every constant: value, interval, prior range, identifiable, reasons
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import yaml


def write_object_file(result, object_path: Path, out: Path) -> None:
    """The input object file with the identified constants in its physical section."""
    data = yaml.safe_load(Path(object_path).read_text())
    physical = dict(data.get("physical") or {})
    params = result.params
    for estimate, parameter in zip(result.estimates, result.parameters, strict=True):
        if not estimate.identifiable:
            continue
        if parameter.section == "physical":
            value = getattr(params, parameter.field)
            physical[parameter.field] = [round(float(v), 6) for v in value] if isinstance(value, tuple) \
                else round(float(value), 6)
        elif parameter.field == "fsr_gain_ratio":
            # the FSRs' true gain relative to their calibration: the simulator's fsr_gain with a calibration of 1
            gains = list(physical.get("fsr_gain", [1.0, 1.0, 1.0]))
            gains[parameter.index] = round(float(result.observation["fsr_gain_ratio"][parameter.index]), 6)
            physical["fsr_gain"] = gains
    data["physical"] = physical
    data["description"] = (f"{data.get('description', '')} (identified by tic_sysid from "
                           f"{result.n_recordings} recordings)")
    calibration = (Path(object_path).parent / data["slip_calibration_file"]).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    data["slip_calibration_file"] = os.path.relpath(calibration, out.parent.resolve())
    header = ("# Identified by `tic_sysid identify` (maximum likelihood, Laplace 95 % intervals in "
              f"{out.stem}.identification.yaml).\n# Constants the data did not identify keep the input's value.\n")
    out.write_text(header + yaml.safe_dump(data, sort_keys=False))


def identification_report(result, rejected) -> dict:
    return {
        "recordings_used": result.n_recordings,
        "recordings_left_out": [{"file": str(p), "reason": reason} for p, reason in rejected],
        "cost": float(result.cost), "residuals": result.n_residuals, "seconds": round(result.seconds, 1),
        "optimiser": result.message, "optimiser_runs": int(result.starts),
        # the noise model's check: -log L an optimum should have, and whether this fit's is within it
        "expected_cost": float(result.expected_cost), "expected_cost_sd": float(result.expected_cost_sd),
        "consistent_with_noise_model": bool(result.consistent),
        "inconsistent_channels": [{"channel": c, "cost": float(cost), "replicates_mean": float(mean),
                                   "replicates_sd": float(sd)} for c, cost, mean, sd in result.inconsistent_channels],
        "start_yaw_rad": [float(v) for v in result.start_yaw],
        "camera_latency_s": float(result.observation["camera_latency_s"]),
        "constants": [{"name": e.name, "unit": e.unit, "value": float(e.value),
                       "interval_95": [float(v) for v in e.interval], "prior_range": [float(v) for v in e.prior],
                       "identifiable": bool(e.identifiable), "reasons": list(e.reasons),
                       **({"would_be_identified_by": e.motion} if not e.identifiable else {})}
                      for e in result.estimates],
    }


def main(argv=None) -> int:
    from tic_hand_driver.hand_model import params_from_object
    from tic_objects.objects import load_object
    from tic_sysid.fit import Identification
    from tic_sysid.recordings import bag_paths, load_recordings

    parser = argparse.ArgumentParser(prog="identify", description=__doc__.split("\n\n")[0])
    parser.add_argument("--bags", nargs="+", required=True, help=".mcap files or folders of them")
    parser.add_argument("--object", required=True, help="object file (or name: cup, bottle) the rollouts used")
    parser.add_argument("--out", required=True, help="object file to write (.yaml)")
    parser.add_argument("--max-batches", type=int, default=60, help="optimiser budget (replays of every recording)")
    args = parser.parse_args(argv)
    if not args.out.endswith(".yaml"):
        parser.error(f"--out {args.out}: the object file must end in .yaml")
    try:
        spec = load_object(args.object)
        paths = bag_paths(args.bags)
    except ValueError as exc:
        print(f"identify: {exc}", file=sys.stderr)
        return 2
    base = params_from_object(spec)
    recordings, rejected = load_recordings(paths, base.drop_distance_m,
                                           report=lambda line: print(line, file=sys.stderr, flush=True))
    other = [r for r in recordings if r.object_name and r.object_name != spec.name]
    for r in other:
        print(f"left out: {r.path}: recorded with object {r.object_name!r}, not {spec.name!r}", file=sys.stderr)
        rejected.append((r.path, f"recorded with object {r.object_name!r}, not {spec.name!r}"))
    recordings = [r for r in recordings if r not in other]
    if not recordings:
        print(f"identify: none of the {len(paths)} recordings can be used (reasons above)", file=sys.stderr)
        return 2
    print(f"{len(recordings)} of {len(paths)} recordings used", flush=True)
    result = Identification(recordings, base, progress=lambda line: print(line, flush=True)).fit(
        max_batches=args.max_batches)
    print(result.summary())
    out = Path(args.out)
    write_object_file(result, spec.path, out)
    report = out.with_name(out.stem + ".identification.yaml")
    report.write_text(yaml.safe_dump(identification_report(result, rejected), sort_keys=False))
    print(f"wrote {out} (object file) and {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
