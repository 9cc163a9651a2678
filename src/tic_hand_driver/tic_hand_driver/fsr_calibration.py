"""FSR 406 calibration: ADC counts -> newtons through a per-sensor power law in conductance.

Signal chain (wiring in docs/hardware.md): each FSR sits between the supply ``vcc`` and an analog
pin, a fixed resistor ``r_fixed_ohm`` goes from that pin to ground, and the Uno's 10-bit ADC
(reference = vcc) reads the pin.

    V      = vcc * r_fixed / (r_fixed + R_fsr)                     (1) voltage divider
    counts = adc_max * V / vcc                                     (2) ratiometric ADC
    R_fsr  = r_fixed * (vcc - V) / V = r_fixed * (adc_max - counts) / counts    from (1), (2)
    G      = 1 / R_fsr = counts / (r_fixed * (adc_max - counts))   (3) conductance [S]
    F      = a_i * G ** b_i                                        (4) per-sensor power law [N]

The FSR's conductance is close to proportional to force over its useful range (Interlink's
integration guide), so b is near 1; a and b differ from part to part, hence one pair per
sensor. Because the ADC is ratiometric, vcc cancels in (3); it is kept to report voltages.

This module has no ROS import; the driver and the simulator both use it.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field

import numpy as np
import yaml

from tic_common.files import Const, FileFormatError, Integer, ListOf, Number, Section, Text, atomic_write, load_file

N_SENSORS = 3
ADC_MAX_COUNTS = 1023          # 10-bit ADC full scale
ACTUATION_THRESHOLD_N = 0.1    # FSR 406 datasheet: no usable response below about 10 g
FORCE_LIMIT_N = 100.0          # FSR 406 datasheet: rated to about 10 kg; beyond it a reading means nothing
FORMAT_VERSION = 1

# Default a, b: a typical FSR 400-series curve, R about 6 kOhm at 1 N and 1 kOhm at 10 N, put through
# (4): b = ln(10) / ln(6) = 1.285 and a = 1 N / (1/6000 S) ** b. Only a placeholder until the
# calibration command has been run on the real sensors (docs/hardware.md).
_DEFAULT_B = math.log(10.0) / math.log(6.0)
_DEFAULT_A = 1.0 / (1.0 / 6000.0) ** _DEFAULT_B


class CalibrationError(ValueError):
    """A calibration file or a calibration data set is unusable; the message says why and what to do."""


class CalibrationFileError(CalibrationError, FileFormatError):
    """An FSR calibration file is unusable; names the file and the field (tic_common.files)."""


_POSITIVE_3 = ListOf(Number(lo=0.0, lo_open=True), length=N_SENSORS, help="one per sensor: thumb, index, middle")
# The file's fields (tic_common.files): adding one is one line here and one in FsrCalibration.
SCHEMA = Section({"fsr_calibration": Section({
    "format_version": Const(required=False, value=FORMAT_VERSION),
    "vcc": Number(lo=0.0, lo_open=True, hi=100.0, unit="V"),
    "r_fixed_ohm": Number(lo=0.0, lo_open=True, unit="Ohm"),
    "adc_max": Integer(required=False, lo=2, hi=2**24),
    "actuation_threshold_n": Number(required=False, lo=0.0, unit="N"),
    "force_limit_n": Number(required=False, lo=0.0, lo_open=True, unit="N"),
    "a": _POSITIVE_3,
    "b": _POSITIVE_3,
    "source": Text(required=False),
    "created": Text(required=False),
})})
_WHAT = "FSR calibration"
_FIX = "run fsr_calibrate to write one, or point the parameter at an existing file (empty: the typical curve)"


def counts_to_conductance(counts, r_fixed_ohm: float, adc_max: int = ADC_MAX_COUNTS) -> np.ndarray:
    """Conductance G [S] of the FSR from ADC counts, eq. (3).

    Counts are clamped into [0, adc_max - 0.5]: 0 means an open sensor (G = 0), and a reading on
    the upper rail gives the largest finite conductance instead of a division by zero.
    """
    c = np.clip(np.asarray(counts, dtype=float), 0.0, adc_max - 0.5)
    return c / (r_fixed_ohm * (adc_max - c))


def conductance_to_counts(conductance, r_fixed_ohm: float, adc_max: int = ADC_MAX_COUNTS) -> np.ndarray:
    """Inverse of eq. (3): ideal (unquantised) counts for a conductance G [S]."""
    gr = np.asarray(conductance, dtype=float) * r_fixed_ohm
    return adc_max * gr / (1.0 + gr)


class PowerLawFit:
    """Least-squares fit of F = a * G**b in log space, eq. (4), shaped like a scikit-learn estimator.

    ln F = ln a + b ln G is linear in (ln a, b). It is solved with ``numpy.linalg.lstsq`` (an
    orthogonal factorisation of the design matrix, never an inverse); a fit in log space weights
    every decade of force alike, which is what a sensor spanning 0.1 N to 100 N needs.
    """

    def __init__(self, min_force_n: float = ACTUATION_THRESHOLD_N):
        self.min_force_n = min_force_n

    def fit(self, conductance, force_n) -> PowerLawFit:
        g = np.asarray(conductance, dtype=float).ravel()
        f = np.asarray(force_n, dtype=float).ravel()
        if g.shape != f.shape:
            raise CalibrationError(f"conductance and force differ in length: {g.size} vs {f.size}")
        usable = (f >= self.min_force_n) & (g > 0.0) & np.isfinite(g) & np.isfinite(f)
        if np.unique(f[usable]).size < 2:
            raise CalibrationError(
                f"need samples at two or more distinct known forces >= {self.min_force_n} N with a "
                f"non-zero reading; got {int(usable.sum())} usable samples at forces "
                f"{sorted(set(np.round(f[usable], 4)))}. Load the sensor with at least two different weights.")
        if np.unique(g[usable]).size < 2:
            # ln G constant: the design matrix has rank 1 and lstsq returns a minimum-norm "fit" that
            # describes nothing (seen on the emulated board, whose forces do not follow the weights)
            raise CalibrationError(
                f"the reading did not change with the load: all {int(usable.sum())} usable samples at forces "
                f"{sorted({round(float(x), 4) for x in f[usable]})} N read the same (G = {g[usable][0]:.4g} S). "
                "Check that each weight sits on this sensor's pad and that the FSR is wired to its pin.")
        design = np.column_stack([np.ones(usable.sum()), np.log(g[usable])])
        coef, *_ = np.linalg.lstsq(design, np.log(f[usable]), rcond=None)
        self.a_ = float(np.exp(coef[0]))
        self.b_ = float(coef[1])
        residual = np.log(f[usable]) - design @ coef
        # log-space residual: 0.1 means readings scatter about 10 % around the fitted curve
        self.residual_log_std_ = float(np.std(residual, ddof=min(2, residual.size - 1)))
        self.n_samples_ = int(usable.sum())
        return self

    def predict(self, conductance) -> np.ndarray:
        return self.a_ * np.asarray(conductance, dtype=float) ** self.b_


@dataclass(frozen=True)
class FsrCalibration:
    """Per-sensor conversion of FSR board counts to newtons (thumb, index, middle)."""

    vcc: float = 5.0                     # [V] divider supply and ADC reference
    r_fixed_ohm: float = 10_000.0        # [Ohm] divider resistor to ground
    a: np.ndarray = field(default_factory=lambda: np.full(N_SENSORS, _DEFAULT_A))  # [N / S^b]
    b: np.ndarray = field(default_factory=lambda: np.full(N_SENSORS, _DEFAULT_B))  # [1]
    actuation_threshold_n: float = ACTUATION_THRESHOLD_N   # [N] forces below read as 0
    adc_max: int = ADC_MAX_COUNTS
    force_limit_n: float = FORCE_LIMIT_N                   # [N] conversions saturate here
    source: str = "default: typical FSR 400-series curve, not calibrated"
    created: str = ""

    def __post_init__(self):
        a = np.asarray(self.a, dtype=float).reshape(-1)
        b = np.asarray(self.b, dtype=float).reshape(-1)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        problems = []
        if a.shape != (N_SENSORS,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
            problems.append(f"a must be {N_SENSORS} positive finite numbers, got {a.tolist()}")
        if b.shape != (N_SENSORS,) or not np.all(np.isfinite(b)) or np.any(b <= 0):
            problems.append(f"b must be {N_SENSORS} positive finite numbers, got {b.tolist()}")
        if not (math.isfinite(self.vcc) and self.vcc > 0):
            problems.append(f"vcc must be a positive voltage, got {self.vcc}")
        if not (math.isfinite(self.r_fixed_ohm) and self.r_fixed_ohm > 0):
            problems.append(f"r_fixed_ohm must be a positive resistance, got {self.r_fixed_ohm}")
        if not (math.isfinite(self.actuation_threshold_n) and self.actuation_threshold_n >= 0):
            problems.append(f"actuation_threshold_n must be >= 0 N, got {self.actuation_threshold_n}")
        if not (math.isfinite(self.force_limit_n) and self.force_limit_n > self.actuation_threshold_n):
            problems.append(f"force_limit_n must exceed the actuation threshold, got {self.force_limit_n}")
        if int(self.adc_max) < 2:
            problems.append(f"adc_max must be the ADC full scale (1023 for 10 bits), got {self.adc_max}")
        if problems:
            raise CalibrationError("invalid FSR calibration: " + "; ".join(problems))

    # -- conversion ----------------------------------------------------------------------------
    @classmethod
    def default(cls) -> FsrCalibration:
        return cls()

    def conductance(self, counts) -> np.ndarray:
        """Eq. (3) with this calibration's divider."""
        return counts_to_conductance(counts, self.r_fixed_ohm, self.adc_max)

    def counts_to_newtons(self, counts) -> np.ndarray:
        """Forces [N] for counts of the three sensors (any leading shape, last axis 3).

        0 below the actuation threshold; never NaN: NaN counts read as 0 (open sensor), and
        readings near the rail saturate at ``force_limit_n`` (the sensor's rated range).
        """
        c = np.nan_to_num(np.asarray(counts, dtype=float), nan=0.0)
        force = np.minimum(self.a * self.conductance(c) ** self.b, self.force_limit_n)   # eq. (4)
        return np.where(force >= self.actuation_threshold_n, force, 0.0)

    def newtons_to_counts(self, force_n) -> np.ndarray:
        """Ideal (unquantised, noise-free) counts for forces [N]: inverse of (4) then of (3)."""
        f = np.clip(np.asarray(force_n, dtype=float), 0.0, None)
        g = (f / self.a) ** (1.0 / self.b)
        return conductance_to_counts(g, self.r_fixed_ohm, self.adc_max)

    def volts(self, counts) -> np.ndarray:
        """Pin voltage [V] for counts, eq. (2)."""
        return np.asarray(counts, dtype=float) * self.vcc / self.adc_max

    # -- fitting ----------------------------------------------------------------------------------
    @classmethod
    def fit(cls, counts, newtons, vcc: float = 5.0, r_fixed_ohm: float = 10_000.0,
            adc_max: int = ADC_MAX_COUNTS, actuation_threshold_n: float = ACTUATION_THRESHOLD_N,
            force_limit_n: float = FORCE_LIMIT_N, source: str = "") -> FsrCalibration:
        """Fit a_i, b_i of eq. (4) for each sensor from readings under known loads.

        counts: (n, 3) ADC readings; newtons: (n,) known force applied to all three sensors, or
        (n, 3) the force on each sensor (0 for unloaded ones). Samples under the actuation
        threshold or on the ADC rails carry no information on (4) and are left out.
        """
        c = np.asarray(counts, dtype=float)
        f = np.asarray(newtons, dtype=float)
        if c.ndim != 2 or c.shape[1] != N_SENSORS:
            raise CalibrationError(f"counts must have shape (n, {N_SENSORS}), got {c.shape}")
        if f.ndim == 1:
            f = np.repeat(f[:, None], N_SENSORS, axis=1)
        if f.shape != c.shape:
            raise CalibrationError(f"newtons must have shape ({c.shape[0]},) or {c.shape}, got {f.shape}")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(f))):
            raise CalibrationError("counts and newtons must be finite numbers; remove the NaN/inf rows")
        if np.any(f < 0):
            raise CalibrationError("known forces must be >= 0 N (a weight's force is mass * 9.81)")
        a, b, notes = [], [], []
        for i in range(N_SENSORS):
            on_scale = (c[:, i] > 0) & (c[:, i] < adc_max)
            g = counts_to_conductance(c[on_scale, i], r_fixed_ohm, adc_max)
            try:
                est = PowerLawFit(actuation_threshold_n).fit(g, f[on_scale, i])
            except CalibrationError as exc:
                raise CalibrationError(f"sensor {i}: {exc}") from None
            a.append(est.a_)
            b.append(est.b_)
            notes.append(f"s{i}: n={est.n_samples_}, log-residual {est.residual_log_std_:.3f}")
        return cls(vcc=vcc, r_fixed_ohm=r_fixed_ohm, a=np.array(a), b=np.array(b),
                   actuation_threshold_n=actuation_threshold_n, adc_max=int(adc_max),
                   force_limit_n=force_limit_n,
                   source=(source + "; " if source else "") + "power-law fit (" + ", ".join(notes) + ")",
                   created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))

    # -- YAML -----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "format_version": FORMAT_VERSION,
            "vcc": float(self.vcc),
            "r_fixed_ohm": float(self.r_fixed_ohm),
            "adc_max": int(self.adc_max),
            "actuation_threshold_n": float(self.actuation_threshold_n),
            "force_limit_n": float(self.force_limit_n),
            "a": [float(x) for x in self.a],
            "b": [float(x) for x in self.b],
            "source": self.source,
            "created": self.created,
        }

    def to_yaml(self, path) -> None:
        """Write the calibration atomically: a reader never sees half a file, a failed write leaves none."""
        text = "# FSR 406 calibration: F_i = a_i * G^b_i, G from counts via the divider (fsr_calibration.py)\n"
        text += yaml.safe_dump({"fsr_calibration": self.to_dict()}, sort_keys=False)
        atomic_write(path, text, _WHAT)

    @classmethod
    def from_yaml(cls, path) -> FsrCalibration:
        """Read a calibration file; every field checked (SCHEMA), errors (CalibrationFileError) name the
        file and the field."""
        values = load_file(path, SCHEMA, _WHAT, _FIX, error=CalibrationFileError)["fsr_calibration"]
        values.pop("format_version", None)
        try:
            return cls(**values)
        except CalibrationError as exc:   # across fields: force_limit_n above the actuation threshold
            raise CalibrationFileError(path, "fsr_calibration", f"is inconsistent: {exc}", "fix the values",
                                       _WHAT) from None
