"""The paper's slip calibration (Falco et al. 2018, sec. IV-C, Fig. 4) run against the simulator.

    make calibration        # both objects into src/tic_objects/config (and docs/figures); rerun after a physics change
    ./tic run tic_experiment slip_calibration --procedure static --out-dir /tmp/cal   # the supported settle

Two procedures. The paper: "we collected 50 force samples using random motor commands and deactivating
the reactive control module". `motion` takes that most literally: per sample the operator puts the
object back at the registered grasp, the hand executes a random command drawn uniformly in the grasp
bounds with nobody holding the object, and the force sample is the mean measured force over the last
sample_window_s of the motion (settle_s, the time the actuators need to cover the range), taken while
the object turns and carries its load; the label is what the object does from then on (drop time
counted from the end of the motion; a drop during the motion is SLIPPED). It is the default since the
grounded physics of issue 21 (docs/simulator.md): there its boundaries misclassify as few samples as
the static procedure's (cup 2, bottle 9 of 50, against 2 and 12), while on the simulator before it the
classes overlapped in motion (22 and 23 against 3 and 8). `static` (the procedure of issues 5-20,
below): the object supported while the hand moves and settles, released after.

Static procedure, per sample (reactive loop off: nothing corrects the command):
  1. The operator puts the object back at the registered grasp and holds it from below
     (model.step(..., supported=True)) while the hand moves to a random command drawn uniformly in
     the grasp bounds and settles (settle_s). The rolling yaw that an unequal command causes happens
     here, so the sampled forces include its effect.
  2. The force sample is the mean measured tactile force over the last sample_window_s of the settle,
     read at the tactile rate through the FSR model: what the real calibration would record.
  3. The operator lets go; the outcome over observe_s (the paper's 10 s) gives the label, from the
     simulator truth (on hardware: the tracker's vertical marker displacement):
       SLIPPED          the object dropped within quick_fall_s of the release ("quickly slips");
       NOT_FIRMLY_HELD  it slid more than creep_limit_m within observe_s ("slips within 10 s");
       FIRMLY_HELD      otherwise.

Thresholds. The three classes are ordered in force norm, so each boundary is found as the force
norm b that misclassifies the fewest samples (ties: the middle of the best interval):
b_held between firmly held and the rest, b_slip between slipped and the rest.

Force normalisation. alpha_slip = exp(-||f / s||^2) (eq. 6); the paper does not give s. One scale s
for all fingers (the sensors are already calibrated to newtons) maps both boundaries into alpha.
Only the ratio b_held / b_slip is independent of s: the paper's thresholds imply
sqrt(ln 0.3 / ln 0.7) = 1.84. We choose s so that the two boundaries land as close as possible to the
paper's 0.3 and 0.7 in the log-log coordinates where eq. (6) is a straight line,
    ln(-ln alpha) = 2 ln b - 2 ln s    =>    ln s = mean_k (ln b_k - 0.5 ln(-ln alpha_paper_k))   (L1)
so neither threshold is forced, and their distance from 0.3 / 0.7 measures how far the simulated
hand's class boundaries differ in shape from the paper's (exactly 0.3 / 0.7 iff the ratios agree).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import enum
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tic_common.files import OutputError, check_writable_dir, save_figure
from tic_hand_driver.hand_model import PRESETS, HandModel, params_from_object, randomized_params, scaled_params

PAPER_FIRMLY_HELD_BELOW = 0.3   # sec. IV-C, Fig. 4
PAPER_SLIPPED_ABOVE = 0.7


def _grasp_class():
    # The labels are the reactive package's classes (values match tic_msgs/ReactiveState CLASS_*).
    from tic_reactive.slip_law import GraspClass
    return GraspClass


@dataclass(frozen=True)
class LabelRules:
    """How a sample is taken and labelled; see the module docstring."""

    settle_s: float = 1.5          # [s] supported settle: the actuators cover the 0.5 span in 1.25 s
    sample_window_s: float = 0.1   # [s] force averaged over the end of the settle
    observe_s: float = 10.0        # [s] the paper's "slips within 10 seconds"
    quick_fall_s: float = 2.0      # [s] a drop sooner than this after release is "quickly slips"
    creep_limit_m: float = 0.001   # [m] slip beyond this within observe_s is "not firmly held"
    tactile_rate_hz: float = 100.0  # [Hz] rate of the force samples (the sim's tactile rate)


@dataclass(frozen=True)
class CalibrationSample:
    command: np.ndarray        # [1] (3,) stroke command
    force: np.ndarray          # [N] (3,) mean measured force at the end of the settle
    slip_m: float              # [m] slip displacement at the end of the observation (or at the drop)
    drop_time_s: float | None  # [s] after release, None if it did not drop
    label: object              # GraspClass
    sensor_blind: bool = False  # a pressing fingertip's contact sat beyond the edge of its FSR's active
                               #   area (the operator sees it): the reading misses most of that force (A1)

    @property
    def force_norm(self) -> float:
        return float(np.linalg.norm(self.force))


class Procedure(enum.Enum):
    MOTION = "motion"   # the paper's "random motor commands": executed with the object free, sampled in motion
    STATIC = "static"   # supported while the hand moves and settles, released after (issues 5-20)


def take_sample(model: HandModel, command, rules: LabelRules = LabelRules(),
                procedure: Procedure = Procedure.MOTION) -> CalibrationSample:
    """One sample of the procedure for one command on a model (the operator re-grasps first)."""
    model.reset_grasp(operator_confirmed=True)
    period = 1.0 / rules.tactile_rate_hz
    n_window = max(1, round(rules.sample_window_s * rules.tactile_rate_hz))
    actuation, edge = model.params.fsr.actuation_n, 0.5 * model.params.fsr_active_width_m
    forces, blind = [], False

    def sample():   # the measured force, and whether a pressing contact sits off the FSR's active area
        nonlocal blind
        forces.append(model.read_tactile().force)
        pressing = model.truth.normal_force >= actuation
        blind |= bool(np.any(pressing & (np.abs(model.fsr_contact_positions()) > edge)))

    if procedure is Procedure.MOTION:
        for _ in range(max(n_window, round(rules.settle_s * rules.tactile_rate_hz))):
            model.step(command, period)            # nobody holds the object: it turns and may slide
            if model.truth.dropped:
                break
            sample()
        if not forces:
            forces.append(model.read_tactile().force)
        forces[:] = forces[-n_window:]
        if model.truth.dropped:                    # fell during the motion: quickly slipped
            return _labelled(command, forces, model, 0.0, rules, blind)
    else:
        model.step(command, rules.settle_s - n_window * period, supported=True)
        for _ in range(n_window):
            model.step(command, period, supported=True)
            sample()
    release = model.time
    drop_time = None
    chunk = 0.1  # [s] outcome checked every 100 ms; finer than any class boundary needs
    while model.time - release < rules.observe_s - 1e-9:
        model.step(command, chunk)
        if model.truth.dropped:
            drop_time = model.time - release
            break
    return _labelled(command, forces, model, drop_time, rules, blind)


def _labelled(command, forces, model: HandModel, drop_time, rules: LabelRules, blind: bool) -> CalibrationSample:
    grasp_class = _grasp_class()
    slip = model.truth.slip_displacement
    if drop_time is not None and drop_time <= rules.quick_fall_s:
        label = grasp_class.SLIPPED
    elif slip > rules.creep_limit_m:
        label = grasp_class.NOT_FIRMLY_HELD
    else:
        label = grasp_class.FIRMLY_HELD
    return CalibrationSample(np.asarray(command, dtype=float), np.mean(forces, axis=0), float(slip),
                             drop_time, label, blind)


def collect_samples(spec, n_samples: int = 50, seed: int = 0, randomise: bool = False,
                    rules: LabelRules = LabelRules(), scales=(),
                    procedure: Procedure = Procedure.MOTION) -> list[CalibrationSample]:
    """n_samples random commands, uniform in the grasp bounds, on one (seeded) simulated hand of the object
    (a tic_objects ObjectSpec); scales: SimParams factors (hand_model.scaled_params), the hand of a
    sensitivity band's level."""
    if n_samples < 3:
        raise ValueError(f"n_samples = {n_samples}: need at least 3 (one per class), the paper used 50")
    params = scaled_params(randomized_params(spec, seed) if randomise else params_from_object(spec), scales)
    model = HandModel(params, seed=seed)
    lower, upper = model.grasp_bounds
    rng = np.random.default_rng([seed, 0xCA1])
    return [take_sample(model, rng.uniform(lower, upper), rules, procedure) for _ in range(n_samples)]


def best_boundary(values: np.ndarray, is_low_class: np.ndarray) -> tuple[float, int]:
    """Threshold b with the fewest errors for the rule "low class iff value < b"; (b, errors).

    Candidates are the midpoints between consecutive sorted values (and just outside both ends);
    among equally good candidates the middle one is returned, so the boundary sits centrally in
    the gap between the classes.
    """
    order = np.argsort(values)
    v = values[order]
    low = is_low_class[order].astype(int)
    edges = np.concatenate([[v[0] - 1e-6], 0.5 * (v[1:] + v[:-1]), [v[-1] + 1e-6]])
    # errors(k) for b = edges[k]: samples 0..k-1 are called low, k.. are called high.
    low_before = np.concatenate([[0], np.cumsum(low)])
    high_before = np.arange(len(v) + 1) - low_before
    errors = high_before + (low.sum() - low_before)
    best = np.flatnonzero(errors == errors.min())
    k = best[len(best) // 2]
    return float(edges[k]), int(errors[k])


@dataclass(frozen=True)
class ThresholdFit:
    held_boundary_n: float       # [N] force norm above which samples are firmly held
    slip_boundary_n: float       # [N] force norm below which samples slipped (quickly)
    held_errors: int
    slip_errors: int
    force_scale_n: float         # [N] s of (L1), same for every finger
    firmly_held_below: float     # [1] alpha at held_boundary_n
    slipped_above: float         # [1] alpha at slip_boundary_n
    counts: dict                 # class name -> number of samples
    unread: int = 0              # samples left out: a pressing contact sat beyond its FSR's active area
                                 #   (fsr_model A1): no force sample to label

    @property
    def boundary_ratio(self) -> float:
        return self.held_boundary_n / self.slip_boundary_n

    @staticmethod
    def paper_boundary_ratio() -> float:
        return math.sqrt(math.log(PAPER_FIRMLY_HELD_BELOW) / math.log(PAPER_SLIPPED_ABOVE))


def fit_thresholds(samples: list[CalibrationSample]) -> ThresholdFit:
    grasp_class = _grasp_class()
    # A random command can turn the object so far that a contact walks off its FSR's active area: that
    # finger reads little or nothing however firmly it presses, and the sample says nothing about the
    # force a grip needs. (An open finger that reads 0 N because it does not press is a sample like any other.)
    readable = [s for s in samples if not s.sensor_blind]
    unread = len(samples) - len(readable)
    samples = readable
    norms = np.array([s.force_norm for s in samples])
    labels = np.array([s.label for s in samples])
    counts = {c.name: int(np.sum(labels == c)) for c in grasp_class}
    missing = [name for name, n in counts.items() if n == 0]
    if missing and unread and not samples:
        raise ValueError(f"all {unread} calibration samples were left out: in every one a pressing contact sat "
                         "beyond its FSR's active area (fsr_active_width_m), so no sample measures the grip; "
                         "the sensors must cover where the fingers press (more samples cannot help)")
    if missing:
        blind_note = (f"; {unread} of {unread + len(samples)} samples were left out because a pressing contact "
                      "sat beyond its FSR's active area (fsr_active_width_m: the sensor does not see that grip)"
                      if unread else "")
        raise ValueError(f"no calibration sample was labelled {missing}: the boundaries cannot be "
                         f"placed; take more samples or another seed (counts: {counts}{blind_note})")
    held_b, held_err = best_boundary(norms, labels != grasp_class.FIRMLY_HELD)
    slip_b, slip_err = best_boundary(norms, labels == grasp_class.SLIPPED)
    if not 0.0 < slip_b < held_b:
        raise ValueError(f"class boundaries out of order (slip {slip_b:.3f} N, held {held_b:.3f} N): "
                         "the samples do not separate by force norm; check the labels")
    paper = np.array([PAPER_FIRMLY_HELD_BELOW, PAPER_SLIPPED_ABOVE])
    boundaries = np.array([held_b, slip_b])
    log_scale = np.mean(np.log(boundaries) - 0.5 * np.log(-np.log(paper)))       # (L1)
    scale = float(np.exp(log_scale))
    alpha = np.exp(-(boundaries / scale) ** 2)                                  # eq. (6)
    return ThresholdFit(held_b, slip_b, held_err, slip_err, scale, float(alpha[0]), float(alpha[1]),
                        counts, unread)


def to_slip_calibration(fit: ThresholdFit, object_name: str, source: str):
    from tic_reactive.calibration import SlipCalibration
    return SlipCalibration(force_scale=np.full(3, fit.force_scale_n), firmly_held_below=fit.firmly_held_below,
                           slipped_above=fit.slipped_above, object_name=object_name, source=source,
                           created=_dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat())


def plot_samples(samples: list[CalibrationSample], fit: ThresholdFit, path, title: str) -> Path:
    """Fig. 4 of the paper: alpha_slip against the measured force norm, coloured by class."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grasp_class = _grasp_class()
    colours = {grasp_class.FIRMLY_HELD: "tab:green", grasp_class.NOT_FIRMLY_HELD: "tab:orange",
               grasp_class.SLIPPED: "tab:red"}
    norms = np.array([s.force_norm for s in samples])
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    grid = np.linspace(0.0, max(norms.max(), fit.held_boundary_n) * 1.1, 200)
    ax.plot(grid, np.exp(-(grid / fit.force_scale_n) ** 2), color="0.6", lw=1,
            label=f"alpha = exp(-(|f|/{fit.force_scale_n:.2f} N)^2)")
    for cls, colour in colours.items():
        pick = [s for s in samples if s.label == cls]
        if pick:
            n = np.array([s.force_norm for s in pick])
            ax.scatter(n, np.exp(-(n / fit.force_scale_n) ** 2), c=colour, s=22, zorder=3,
                       label=f"{cls.name.lower().replace('_', ' ')} ({len(pick)})")
    for value, text in ((fit.firmly_held_below, "firmly held below"), (fit.slipped_above, "slipped above")):
        ax.axhline(value, color="k", ls="--", lw=0.8)
        ax.text(grid[-1], value, f" {text} {value:.2f}", va="bottom", ha="right", fontsize=8)
    for value in (PAPER_FIRMLY_HELD_BELOW, PAPER_SLIPPED_ABOVE):
        ax.axhline(value, color="tab:blue", ls=":", lw=0.8)
    ax.set_xlabel("measured force norm ||f|| [N]")
    ax.set_ylabel("slipping coefficient alpha_slip [1]")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title + " (dotted: paper 0.3 / 0.7)", fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    try:
        return save_figure(fig, path, "slip calibration plot")
    finally:
        plt.close(fig)


def report_line(object_name: str, fit: ThresholdFit) -> str:
    return (f"{object_name}: firmly_held_below = {fit.firmly_held_below:.3f} (paper 0.3), "
            f"slipped_above = {fit.slipped_above:.3f} (paper 0.7), force_scale = {fit.force_scale_n:.3f} N; "
            f"boundaries |f| = {fit.held_boundary_n:.2f} N / {fit.slip_boundary_n:.2f} N "
            f"(ratio {fit.boundary_ratio:.2f}, paper's thresholds imply {fit.paper_boundary_ratio():.2f}); "
            f"misclassified {fit.held_errors} + {fit.slip_errors}; classes {fit.counts}; "
            f"{fit.unread} samples left out (a pressing contact beyond its FSR's edge)")


def default_calibration_dir() -> Path:
    """tic_objects/config of this source tree: the object files name their calibration next to them."""
    from tic_objects.objects import config_dir

    return config_dir()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="slip_calibration",
        description="Paper Fig. 4 slip calibration on the simulated hand: random commands with the "
                    "reactive loop off, labelled from the simulator truth; writes the thresholds and "
                    "force normalisation (SlipCalibration YAML) and a PNG scatter.")
    parser.add_argument("--object", choices=sorted(PRESETS) + ["all"], default="all")
    parser.add_argument("--samples", type=int, default=50, help="random commands per object (paper: 50)")
    parser.add_argument("--procedure", choices=[p.value for p in Procedure], default=Procedure.MOTION.value,
                        help="motion (default): the paper's random motor commands executed with the object free, "
                             "the force sampled in the motion; static: supported settle, then release")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--randomise", action="store_true",
                        help="draw the object/sensor parameters from the seed instead of the nominal preset")
    parser.add_argument("--out-dir", type=Path, default=None,
                        help="where slip_calibration_<object>.yaml goes (default: src/tic_objects/config, "
                             "next to the object files)")
    parser.add_argument("--plot-dir", type=Path, default=None,
                        help="where slip_calibration_<object>.png goes (default: the --out-dir)")
    parser.add_argument("--recordings", nargs="+", type=Path, default=None, metavar="MCAP",
                        help="the rig's samples instead of the simulator: recordings of `slip_samples` (files or "
                             "their folder), labelled from the tracker's height (slip_calibration_rig); needs --object")
    args = parser.parse_args(argv)
    out_dir = args.out_dir or default_calibration_dir()
    plot_dir = args.plot_dir or out_dir
    objects = sorted(PRESETS) if args.object == "all" else [args.object]
    if args.recordings is not None and args.object == "all":
        parser.error("--recordings are of one object: give --object")
    try:   # both folders proved writable before the simulation runs
        check_writable_dir(out_dir, "--out-dir")
        check_writable_dir(plot_dir, "--plot-dir")
    except OutputError as error:
        print(f"slip_calibration: {error}", file=sys.stderr)
        return 2
    if args.recordings is not None:
        return _from_recordings(args.recordings, args.object, out_dir, plot_dir)
    for name in objects:
        try:
            from tic_objects.objects import load_object

            samples = collect_samples(load_object(name), args.samples, args.seed, args.randomise,
                                      procedure=Procedure(args.procedure))
            fit = fit_thresholds(samples)
        except ValueError as exc:
            print(f"slip_calibration: {name}: {exc}", file=sys.stderr)
            return 2
        kind = "randomised" if args.randomise else "nominal"
        source = (f"sim calibration ({args.procedure} procedure), {args.samples} samples, seed {args.seed}, "
                  f"{kind} {name} preset")
        if _write(fit, samples, name, source, out_dir, plot_dir):
            return 2
    return 0


def _write(fit, samples, name: str, source: str, out_dir: Path, plot_dir: Path) -> int:
    """The calibration YAML and Fig. 4's plot, and the report line; 2 (said) when they cannot be written."""
    try:
        yaml_path = to_slip_calibration(fit, name, source).save(out_dir / f"slip_calibration_{name}.yaml")
        png_path = plot_samples(samples, fit, plot_dir / f"slip_calibration_{name}.png", f"{name}: {source}")
    except OutputError as error:
        print(f"slip_calibration: {name}: {error}", file=sys.stderr)
        return 2
    print(report_line(name, fit))
    print(f"  wrote {yaml_path} and {png_path}")
    return 0


def _from_recordings(items, name: str, out_dir: Path, plot_dir: Path) -> int:
    """The rig's calibration: slip_samples' recordings labelled by the tracker, fitted as above."""
    from tic_experiment.slip_calibration_rig import label_recordings
    from tic_objects.objects import load_object

    paths = []
    for item in items:
        found = sorted(item.glob("*.mcap")) if item.is_dir() else [item]
        if item.is_dir() and not found:
            print(f"slip_calibration: {item}: a folder without .mcap files", file=sys.stderr)
            return 2
        paths += found
    params = params_from_object(load_object(name))   # the radius and the FSRs' strips of the object file
    samples, rejected = label_recordings(paths, params,
                                         report=lambda line: print(f"slip_calibration: {line}", file=sys.stderr))
    if not samples:
        print(f"slip_calibration: none of the {len(paths)} recordings is a usable sample", file=sys.stderr)
        return 2
    try:
        fit = fit_thresholds(samples)
    except ValueError as exc:
        print(f"slip_calibration: {name}: {exc}", file=sys.stderr)
        return 2
    source = (f"rig calibration (motion procedure, labels from the tracker's height), {len(samples)} samples "
              f"from {len(paths)} recordings ({len(rejected)} left out)")
    return _write(fit, samples, name, source, out_dir, plot_dir)


if __name__ == "__main__":
    sys.exit(main())
