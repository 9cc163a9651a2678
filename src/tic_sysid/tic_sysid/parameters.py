"""The constants identification fits: a declarative list, one line per constant (pure, no rclpy).

Each line names the constant, where it lives, its plausible range and the transform the optimiser
works in:

    FitParameter("friction_coefficient", "physical.friction_coefficient", (0.3, 0.7), "log")

`where` is `physical.<SimParams field>` (an element of a 3-tuple as `physical.<field>[i]`) or
`observation.<name>` (a constant of the sensors' model, not of the simulator: the camera latency).
The range is the prior range the truth may lie in: it bounds the optimiser, sets the hidden-truth
draws of the tests, and is what an interval is compared with to call a constant non-identifiable.
A constant the physics adds (issue 21's rolling hysteresis, the FSR's sensing area) is one more line.

Why these ranges (the source of each, or "assumed" with the range it could take):
  actuator_time_constant_s 0.02-0.15 s: position loop of a micro linear actuator (assumed; hand_model 0.05)
  actuator_speed_per_s 0.2-0.8 /s: full stroke in 1.25-5 s (assumed; hand_model 0.4, "order of magnitude")
  contact_stroke +-0.05 around the registered contact: the grasp registration's error (assumed)
  fsr_gain 0.8-1.25: true / calibrated gain of a part; the FSR 406 datasheet's part-to-part spread is
      +-15-25 % before calibration, so after a known-weights calibration it is the calibration's error
      (range kept wide on purpose: a drifted or re-seated sensor)
  friction_coefficient 0.3-0.7: polyester FSR face on ceramic/plastic (assumed, hand_model 0.4-0.5)
  roll_gain_rad 3-10 rad per stroke: kinematic yaw per differential stroke (assumed; hand_model 6.0)
  pad_hysteresis_loss 0.05-0.4, palm_normal_force_n 0.2-1.5 N: the rate-independent turning resistance
      of hand_model (R2) and their ranges there (filled rubbers and TPU; a fraction of one finger's force).
      palm_friction_coefficient multiplies palm_normal_force_n in (R2): only their product is identifiable,
      so the coefficient stays at the object file's value
  viscous_friction_s_per_m 5-60 s/m, viscous_saturation_m_per_s 0.003-0.03 m/s: creep law (S2), assumed
      around hand_model's 20 s/m and 0.01 m/s
  camera_latency_s 0-0.2 s: the graph's yaw is 66-146 ms old (p10-p90, rollout.GRAPH_CAMERA_LATENCY_S)
  finger_stiffness 150-400 N/m: k_i in (C2), hand_model's 250 N/m (assumed: soft enough that holding needs
      about a third of the closing span) -40 %/+60 %; a trial's hand draws it by 8 %. Its force saturation
      stays the object file's: the readings g F_sat tanh(k L_n (s - c) / F_sat) know g F_sat and k / F_sat
      only, so a saturation off by x moves the fitted gain by x and the stiffness by 1 / x (the true
      normal force differs by x; the turn's and the slide's laws alone would tell them apart)
  Not fitted, measured without effect on the excitation's -log L: the mass (no slide in these recordings)
      and the FSRs' calibration gain (only true / calibrated gain enters: fsr_gain)
  Not fitted: the object's radius (measured with a ruler; a trial's hand draws it by 3 %). It moves each
      contact's walk on its FSR (R phi / 2, C1); a 1.7 % error (randomized_params(cup, 7)) leaves the fit
      consistent but moves the offsets by 0.1 mm and the gains by 2-3 %, outside their intervals. Fitted as
      one more line (+-2 mm) the optimiser ended in a wrong optimum on that draw (docs/identification.md)
  roll_arm_index, roll_arm_middle 0.75-1.1: each finger's rolling lever in (R1) relative to the thumb's
      (docs/simulator.md: 0.8-1.0, assumed; widened by the 4 % a trial's hand draws on each arm,
      hand_model.randomized_params). The thumb's arm stays at the object file's value: (R1) has only
      G_roll a_thumb, a_index / a_thumb and a_middle / a_thumb, so roll_gain_rad is G_roll a_thumb / the
      file's a_thumb. Unfitted, 4 % arms (randomized_params(cup, 7)) left -log L at 72,000 (expected ~11,500)
  fsr_contact_offset +-6 mm around the object file's: where each contact sits on its FSR's active area
      (fsr_model A1); the sensors are glued on by hand, 2 mm one sigma (hand_model.randomized_params,
      docs/simulator.md "FSR contact offset"), so +-3 sigma. Unfitted, a 4.7 mm error of the thumb's moved
      its readings near the strip's edge so far that -log L was 23.5 million against ~11,000 expected
      (docs/identification.md "Constants identify must fit"). Identifiable only from motions that carry a
      contact to the strip's edge (the share of its force on the active area then depends on it)
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

import numpy as np

_WHERE = re.compile(r"^(physical|observation)\.([a-z_]+)(?:\[(\d)\])?$")


class Transform:
    """The optimiser's coordinate z of a constant x: log for scale constants, identity for offsets."""

    LOG = "log"
    LINEAR = "linear"


@dataclass(frozen=True)
class FitParameter:
    name: str                       # how the report names it (unique)
    where: str                      # physical.<field>[i] or observation.<name>
    bounds: tuple[float, float]     # plausible range, natural units
    transform: str = Transform.LOG
    unit: str = ""
    relative_to_nominal: bool = False   # bounds are offsets from the nominal value (contact strokes)

    def __post_init__(self):
        if not _WHERE.match(self.where):
            raise ValueError(f"FitParameter {self.name}: where={self.where!r} must be physical.<field>[i] "
                             "or observation.<name>")
        if self.transform not in (Transform.LOG, Transform.LINEAR):
            raise ValueError(f"FitParameter {self.name}: transform {self.transform!r} is not log or linear")
        lo, hi = self.bounds
        if not lo < hi or (self.transform == Transform.LOG and not self.relative_to_nominal and lo <= 0.0):
            raise ValueError(f"FitParameter {self.name}: bounds {self.bounds} must be increasing (and > 0 for log)")

    @property
    def section(self) -> str:
        return _WHERE.match(self.where).group(1)

    @property
    def field(self) -> str:
        return _WHERE.match(self.where).group(2)

    @property
    def index(self) -> int | None:
        group = _WHERE.match(self.where).group(3)
        return None if group is None else int(group)

    def natural_bounds(self, nominal: float) -> tuple[float, float]:
        lo, hi = self.bounds
        return (nominal + lo, nominal + hi) if self.relative_to_nominal else (lo, hi)

    def to_z(self, x):
        return np.log(x) if self.transform == Transform.LOG else np.asarray(x, dtype=float)

    def from_z(self, z):
        return np.exp(z) if self.transform == Transform.LOG else np.asarray(z, dtype=float)


# The constants fitted by default. One line per constant; the order is the parameter vector's order.
DEFAULT_PARAMETERS: tuple[FitParameter, ...] = (
    FitParameter("actuator_time_constant_s", "physical.actuator_time_constant_s", (0.02, 0.15), unit="s"),
    FitParameter("actuator_speed_per_s", "physical.actuator_speed_per_s", (0.2, 0.8), unit="1/s"),
    *(FitParameter(f"contact_stroke_{f}", f"physical.contact_stroke[{i}]", (-0.05, 0.05), Transform.LINEAR,
                   relative_to_nominal=True) for i, f in enumerate(("thumb", "index", "middle"))),
    *(FitParameter(f"fsr_gain_{f}", f"observation.fsr_gain_ratio[{i}]", (0.8, 1.25))
      for i, f in enumerate(("thumb", "index", "middle"))),
    FitParameter("friction_coefficient", "physical.friction_coefficient", (0.3, 0.7)),
    FitParameter("roll_gain_rad", "physical.roll_gain_rad", (3.0, 10.0), unit="rad"),
    FitParameter("pad_hysteresis_loss", "physical.pad_hysteresis_loss", (0.05, 0.4)),
    FitParameter("palm_normal_force_n", "physical.palm_normal_force_n", (0.2, 1.5), unit="N"),
    FitParameter("viscous_friction_s_per_m", "physical.viscous_friction_s_per_m", (5.0, 60.0), unit="s/m"),
    FitParameter("viscous_saturation_m_per_s", "physical.viscous_saturation_m_per_s", (0.003, 0.03), unit="m/s"),
    FitParameter("camera_latency_s", "observation.camera_latency_s", (0.0, 0.2), Transform.LINEAR, unit="s"),
    *(FitParameter(f"finger_stiffness_{f}", f"physical.finger_stiffness_n_per_m[{i}]", (150.0, 400.0), unit="N/m")
      for i, f in enumerate(("thumb", "index", "middle"))),
    *(FitParameter(f"roll_arm_{f}", f"physical.roll_arm[{i}]", (0.75, 1.1)) for i, f in ((1, "index"), (2, "middle"))),
    *(FitParameter(f"fsr_contact_offset_{f}", f"physical.fsr_contact_offset_m[{i}]", (-0.006, 0.006),
                   Transform.LINEAR, unit="m", relative_to_nominal=True)
      for i, f in enumerate(("thumb", "index", "middle"))),
)

# The observation model's constants and their values when not fitted.
OBSERVATION_DEFAULTS = {"camera_latency_s": 0.094, "fsr_gain_ratio": (1.0, 1.0, 1.0)}


def nominal_values(parameters, params, observation=None) -> np.ndarray:
    """The natural values of `parameters` in SimParams `params` and the observation constants."""
    observation = {**OBSERVATION_DEFAULTS, **(observation or {})}
    values = []
    for p in parameters:
        value = getattr(params, p.field) if p.section == "physical" else observation[p.field]
        values.append(float(value if p.index is None else value[p.index]))
    return np.asarray(values)


def apply(parameters, values, params, observation=None):
    """(SimParams with the physical values set, observation dict with the observation values set)."""
    observation = dict({**OBSERVATION_DEFAULTS, **(observation or {})})
    physical: dict = {}
    for p, value in zip(parameters, values, strict=True):
        target = physical if p.section == "physical" else observation
        if p.index is None:
            target[p.field] = float(value)
        else:
            current = list(target.get(p.field, getattr(params, p.field) if p.section == "physical"
                                      else observation[p.field]))
            current[p.index] = float(value)
            target[p.field] = tuple(current)
    return replace(params, **physical), observation


def check_unique(parameters) -> None:
    names = [p.name for p in parameters]
    wheres = [p.where for p in parameters]
    for label, items in (("names", names), ("places", wheres)):
        twice = sorted({n for n in items if items.count(n) > 1})
        if twice:
            raise ValueError(f"fit parameters: duplicate {label} {twice}")


def log_width(lo: float, hi: float) -> float:
    return math.log(hi) - math.log(lo)
