"""Slip calibration: how measured fingertip forces map to the slipping coefficient and its classes.

The paper (Falco et al. 2018, sec. IV-C, Fig. 4) computes alpha_slip = exp(-||f||^2) (eq. 6) on
forces "normalised between 0 and 1" and labels three classes from 50 random grasps:
alpha_slip in [0, 0.3) firmly held, [0.3, 0.7) slips within 10 s, [0.7, 1] falls quickly.
It does not say how the forces are normalised. This module holds that missing piece, the
per-finger force scale, together with the two class thresholds, in a small YAML file that a
calibration run (the simulator's, or one on the real hand) writes per object.

File format (YAML mapping; unknown keys are an error so that a typo is not silently ignored)::

    format_version: 1
    object_name: cup
    force_scale: [5.0, 5.0, 5.0]      # [N] per finger: f_n = f / force_scale (thumb, index, middle)
    firmly_held_below: 0.3            # [1] alpha_slip below this: firmly held
    slipped_above: 0.7                # [1] alpha_slip at or above this: slipped (falls quickly)
    source: "sim calibration, 50 samples, seed 0"
    created: "2026-12-12T09:40:00+00:00"

Why the default force scale is 5 N per finger
---------------------------------------------
Choose the scale so that the paper's "slipped" threshold (alpha = 0.7) sits at the friction limit
of the nominal object: below that grip the object cannot be held by friction at all and falls
quickly, which is exactly what the paper's top class means. With n fingers pressing equally with
force f and Coulomb friction mu, the object of mass m is held while n * mu * f >= m * g. At the
limit f* = m g / (n mu), and ||f_n||^2 = n (f*/s)^2 = -ln(0.7) gives

    s = f* * sqrt(n / -ln(0.7)) = m g / (mu * sqrt(-n ln 0.7))            (see force_scale_for)

For a 0.25 kg cup and a fingertip-on-ceramic friction of mu = 0.5 (both typical for the
paper's coffee cup and a silicone fingertip), s = 2.45 N / (0.5 * 1.034) = 4.74 N; we round to
5 N. Then the firmly-held threshold alpha = 0.3 corresponds to 3.2 N per finger (1.9 x the friction
limit, a sensible safety margin) and alpha_des = 0.25 to 3.4 N per finger, well inside the
FSR 406's 0.1 N - 100 N range. A per-object calibration replaces this default.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from tic_common.files import (
    Const,
    FileFormatError,
    ListOf,
    Number,
    Section,
    Text,
    atomic_write,
    read_document,
    validate,
)

FORMAT_VERSION = 1
N_FINGERS = 3
STANDARD_GRAVITY = 9.80665  # [m/s^2]

# The paper's thresholds (sec. IV-C, Fig. 4).
PAPER_FIRMLY_HELD_BELOW = 0.3
PAPER_SLIPPED_ABOVE = 0.7
# Nominal object behind the default force scale (see the module docstring).
DEFAULT_OBJECT_MASS_KG = 0.25
DEFAULT_FRICTION_COEFFICIENT = 0.5
DEFAULT_FORCE_SCALE_N = 5.0



class CalibrationError(ValueError):
    """A slip calibration (file or values) is invalid; the message says which field and why."""


class CalibrationFileError(CalibrationError, FileFormatError):
    """A slip calibration file is unusable; names the file and the field (tic_common.files)."""


# The file's fields (tic_common.files): adding one is one line here and one in SlipCalibration.
SCHEMA = Section({
    "format_version": Const(required=False, value=FORMAT_VERSION),
    "object_name": Text(required=False),
    "force_scale": ListOf(Number(lo=0.0, lo_open=True, unit="N"), length=N_FINGERS,
                          help="per finger: thumb, index, middle"),
    "firmly_held_below": Number(required=False, lo=0.0, hi=1.0, lo_open=True),
    "slipped_above": Number(required=False, lo=0.0, hi=1.0, lo_open=True),
    "source": Text(required=False),
    "created": Text(required=False),
})
_WHAT = "slip calibration"
_FIX = ("give an existing slip calibration file (tic_experiment slip_calibration writes one) or leave it empty for "
        "the default")


def force_scale_for(mass_kg: float, friction_coefficient: float, n_fingers: int = N_FINGERS,
                    alpha_at_friction_limit: float = PAPER_SLIPPED_ABOVE) -> float:
    """Per-finger force scale s [N] that puts alpha_slip = alpha_at_friction_limit at the grip
    where n equal fingertip forces just hold the object by Coulomb friction (module docstring)."""
    if not (mass_kg > 0 and friction_coefficient > 0 and n_fingers >= 1
            and 0.0 < alpha_at_friction_limit < 1.0):
        raise CalibrationError(
            f"force_scale_for needs mass_kg > 0, friction_coefficient > 0, n_fingers >= 1 and "
            f"0 < alpha_at_friction_limit < 1; got {mass_kg}, {friction_coefficient}, {n_fingers}, "
            f"{alpha_at_friction_limit}")
    limit_force = mass_kg * STANDARD_GRAVITY / (n_fingers * friction_coefficient)
    # n (f*/s)^2 = -ln(alpha)  =>  s = f* sqrt(n / -ln(alpha))
    return limit_force * math.sqrt(n_fingers / -math.log(alpha_at_friction_limit))


def _now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


@dataclass
class SlipCalibration:
    """Force normalisation and class thresholds for the slipping coefficient alpha_slip (eq. 6).

    force_scale [N] (3,): normalised force f_n = f / force_scale, order thumb, index, middle.
    firmly_held_below [1]: alpha_slip below this is "firmly held" (paper 0.3).
    slipped_above [1]: alpha_slip at or above this is "slipped" (paper 0.7); in between the
    object is "not firmly held" (slips slowly, within about 10 s).
    """

    force_scale: np.ndarray = field(default_factory=lambda: np.full(N_FINGERS, DEFAULT_FORCE_SCALE_N))
    firmly_held_below: float = PAPER_FIRMLY_HELD_BELOW
    slipped_above: float = PAPER_SLIPPED_ABOVE
    object_name: str = "default"
    source: str = ""
    created: str = field(default_factory=_now_iso)

    def __post_init__(self):
        scale = np.asarray(self.force_scale, dtype=float)
        if scale.ndim == 0:
            scale = np.full(N_FINGERS, float(scale))
        if scale.shape != (N_FINGERS,):
            raise CalibrationError(
                f"force_scale must have {N_FINGERS} values (thumb, index, middle) in N, got shape "
                f"{scale.shape}: {self.force_scale!r}")
        if not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise CalibrationError(
                f"force_scale must be finite and > 0 N for every finger, got {scale.tolist()}")
        self.force_scale = scale
        lo, hi = float(self.firmly_held_below), float(self.slipped_above)
        if not (0.0 < lo < hi <= 1.0):
            raise CalibrationError(
                f"thresholds must satisfy 0 < firmly_held_below < slipped_above <= 1, got "
                f"firmly_held_below={lo}, slipped_above={hi} (the paper uses 0.3 and 0.7)")
        self.firmly_held_below, self.slipped_above = lo, hi
        self.object_name = str(self.object_name)
        self.source = str(self.source)
        self.created = str(self.created)

    @classmethod
    def default(cls) -> SlipCalibration:
        """The documented defaults: the paper's thresholds 0.3 / 0.7 and 5 N per finger."""
        return cls(
            force_scale=np.full(N_FINGERS, DEFAULT_FORCE_SCALE_N),
            object_name="default",
            source=(f"documented default: paper thresholds {PAPER_FIRMLY_HELD_BELOW}/"
                    f"{PAPER_SLIPPED_ABOVE}; force scale {DEFAULT_FORCE_SCALE_N} N per finger puts "
                    f"alpha={PAPER_SLIPPED_ABOVE} at the friction limit of a "
                    f"{DEFAULT_OBJECT_MASS_KG} kg object with mu={DEFAULT_FRICTION_COEFFICIENT}"),
            created="2026-12-12T00:00:00+00:00",
        )

    def to_dict(self) -> dict:
        return {
            "format_version": FORMAT_VERSION,
            "object_name": self.object_name,
            "force_scale": [float(v) for v in self.force_scale],
            "firmly_held_below": self.firmly_held_below,
            "slipped_above": self.slipped_above,
            "source": self.source,
            "created": self.created,
        }

    @classmethod
    def from_dict(cls, data, origin: str = "<dict>") -> SlipCalibration:
        """A calibration from a mapping with the file's fields (SCHEMA); errors name origin and field."""
        values = validate(data, SCHEMA, origin, _WHAT, error=CalibrationFileError)
        values.pop("format_version", None)
        try:
            return cls(**values)
        except CalibrationError as exc:   # across fields: the thresholds' order
            raise CalibrationFileError(origin, "firmly_held_below, slipped_above", f"are inconsistent: {exc}",
                                       "fix the values", _WHAT) from None

    @classmethod
    def load(cls, path) -> SlipCalibration:
        """Read a YAML calibration file; errors (CalibrationFileError) name the file and the field."""
        return cls.from_dict(read_document(path, _WHAT, _FIX, CalibrationFileError), origin=str(path))

    def save(self, path) -> Path:
        """Write the calibration as YAML (atomically, creating parent folders); returns the path."""
        header = ("# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),\n"
                  "# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.\n")
        return atomic_write(path, header + yaml.safe_dump(self.to_dict(), sort_keys=False), _WHAT)

    def __eq__(self, other):
        if not isinstance(other, SlipCalibration):
            return NotImplemented
        return self.to_dict() == other.to_dict()
