"""A recorded rollout as the identification sees it: the commands to replay and what was measured.

Read from one MCAP file (tic_recording.bag_reader, no rclpy):

  tactile          the tick grid (the hand's clock: sim_hand steps its physics by one tick per sample)
                   and the measured forces [N] with their raw ADC counts (for each sample's noise)
  hand/command     u = u_p + u_r, what the actuators were told (the reflex's part included, so the
                   reflex itself need not be simulated); replayed: the tick ending at t_k+1 holds the
                   last command logged before it, as sim_hand's tick does
  hand/state       measured strokes
  object/state     the tracker's yaw (with its own yaw_std) and height (the slide), at their header
                   stamps (the image's stamp, docs/tracker.md). A camera stamps a frame when its
                   driver receives it, some time after the exposure: that latency is a constant of
                   the observation model (the frame shows the object at stamp - latency)
  hand/grasp_bounds (optional) the registered contact (lower) and hold strokes

A recording that cannot be used raises RecordingRejected naming the file and why: a topic missing or
empty, a truncated file, no marker detection, an object that was dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tic_hand_driver.fsr_model import ADC_FULL_SCALE, FsrChainParams

REQUIRED_TOPICS = ("tactile", "hand/command", "hand/state", "object/state")

# [m] one-sigma noise of the tracker's height: docs/tracker.md, height error 95th percentile 0.28-0.62 mm
# on the simulator's camera (sigma ~ p95 / 1.96)
HEIGHT_SIGMA_M = 0.0003
# [rad] floor added (in quadrature) to each frame's yaw_std: the tracker's tilt bias of 0.5-0.7 deg
# under 20-35 deg of tilt does not average out (docs/tracker.md); 0.2 deg at an untilted camera
YAW_SIGMA_FLOOR_RAD = np.radians(0.2)
# [1] one-sigma of a measured stroke: the ADA reports positions as Artichoke P in 0-100 over its
# open..closed span of 80 P (docs/hardware.md), a quantisation of 1/80 stroke, sigma = 1/80/sqrt(12)
STROKE_STEP = 1.0 / 80.0
STROKE_SIGMA = STROKE_STEP / np.sqrt(12.0)
# [N] forces below this are at the FSR's actuation threshold (0.1 N, open below): not used
FORCE_MIN_N = 0.15
# a slide beyond this share of drop_distance is a rollout that dropped the object (or nearly did)
DROP_SHARE = 0.8


class RecordingRejected(ValueError):
    """A recording the identification cannot use; the message names the file and the reason."""


@dataclass
class Recording:
    path: Path
    tick_dt: float                 # [s] tactile period
    tick_times: np.ndarray         # [s] (T+1,) tick k's time, relative to the first tick
    commands: np.ndarray           # (T, 3) stroke held during tick interval k -> k+1
    stroke: np.ndarray             # (T+1, 3) measured strokes at the ticks
    force: np.ndarray              # (T+1, 3) [N] measured forces at the ticks
    force_sigma: np.ndarray        # (T+1, 3) [N] one sigma of each measured force (0 = not used)
    camera_times: np.ndarray       # [s] (M,) stamps of detections, relative to the first tick
    yaw: np.ndarray                # (M,) [rad]
    yaw_sigma: np.ndarray          # (M,) [rad]
    height: np.ndarray             # (M,) [m]
    hold: np.ndarray               # (3,) hold stroke (yaw 0 of the kinematic roll, R1)
    registered_contact: np.ndarray  # (3,) contact strokes registered at the grasp (bounds lower)
    yaw0: float                    # [rad] yaw at the start (mean of the frames before the first motion)
    height0: float                 # [m]
    object_name: str = ""
    force_adc_sigma: np.ndarray | None = None  # (T+1, 3) [N] the ADC's part of force_sigma alone (no drift)
    start_stroke: np.ndarray | None = None     # (3,) the replay's start strokes (None: stroke[0])

    @property
    def duration(self) -> float:
        return float(self.tick_times[-1])

    @property
    def n_ticks(self) -> int:
        return len(self.commands)


def force_sigma(force: np.ndarray, raw: np.ndarray, times: np.ndarray, chain: FsrChainParams) -> np.ndarray:
    """[N] one sigma of each calibrated force: ADC noise and rounding through the calibration's slope,
    and the FSR's gain drift (a random walk of the log gain, drift_per_sqrt_s, since the recording began).

    F = a G**b and G = c / (R_fixed (1023 - c)) from counts c, so dF/dc = F b (1/c + 1/(1023 - c)).
    """
    counts = np.clip(raw.astype(float), 1.0, ADC_FULL_SCALE - 1.0)
    b = 1.0 / chain.exponent
    adc = force * b * (1.0 / counts + 1.0 / (ADC_FULL_SCALE - counts)) * np.hypot(chain.noise_counts,
                                                                                   np.sqrt(1.0 / 12.0))
    drift = force * b * chain.drift_per_sqrt_s * np.sqrt(np.maximum(times, 0.0))[:, None]
    sigma = np.hypot(adc, drift)
    return np.where((force >= FORCE_MIN_N) & (raw < ADC_FULL_SCALE), np.maximum(sigma, 0.001), 0.0)


def load_recording(path, drop_distance_m: float = 0.025, chain: FsrChainParams | None = None) -> Recording:
    """One MCAP rollout as a Recording, or RecordingRejected with the file and the reason."""
    from tic_recording.bag_reader import BagReadError, read_bag

    path = Path(path)
    chain = chain or FsrChainParams()
    try:
        bag = read_bag(path)
    except (BagReadError, FileNotFoundError, OSError) as exc:
        raise RecordingRejected(f"{path}: cannot be read ({exc})") from None
    if not bag.complete:
        raise RecordingRejected(f"{path}: truncated ({bag.problem}); record the rollout again")
    missing = [t for t in REQUIRED_TOPICS if t not in bag or len(bag[t]) == 0]
    if missing:
        raise RecordingRejected(f"{path}: topic(s) {missing} missing or empty; the identification needs "
                                f"{list(REQUIRED_TOPICS)} (record with the rollout executor's default topics)")
    try:
        return _recording_from_bag(path, bag, drop_distance_m, chain)
    except (KeyError, ValueError, BagReadError) as exc:
        if isinstance(exc, RecordingRejected):
            raise
        raise RecordingRejected(f"{path}: {exc}") from None


def _recording_from_bag(path, bag, drop_distance_m, chain) -> Recording:
    tactile, command, state, camera = bag["tactile"], bag["hand/command"], bag["hand/state"], bag["object/state"]
    stamps = tactile.stamp
    if len(stamps) < 20:
        raise RecordingRejected(f"{path}: only {len(stamps)} tactile samples; a rollout has hundreds")
    periods = np.diff(stamps)
    median = float(np.median(periods))
    if not (median > 0.0 and np.all(np.abs(periods - median) < 0.25 * median)):
        raise RecordingRejected(f"{path}: tactile stamps are not regular (period {median:.4f} s, "
                                f"range {periods.min():.4f}-{periods.max():.4f} s): ticks were lost")
    # The mean period, not the median: a graph's stamps are wall-clock epoch seconds, which float64 holds
    # to 0.24 us, so single periods scatter by that much and their median is off by ~1e-8 s, a drift of a
    # tick in 10 minutes and of 10 us over a rollout: enough to read each stroke one tick late.
    tick_dt = float(stamps[-1] - stamps[0]) / (len(stamps) - 1)
    t0 = float(stamps[0])
    ticks = np.arange(len(stamps)) * tick_dt
    # a state stamped within this after a tick is that tick's (the stamps' float resolution, see above)
    on_tick = 0.01 * tick_dt
    state_stroke = state.array("stroke")
    first_stroke = state_stroke[0]
    state_index = np.clip(np.searchsorted(state.stamp, t0 + ticks + on_tick, side="right") - 1, 0, None)
    stroke = state_stroke[state_index]
    if _state_on_tick_grid(state.stamp, t0 + ticks, on_tick):
        # The hand reports every tick (sim_hand): hand/state's commanded_stroke is the command that tick ran
        # with, exactly. hand/command's log time is the recorder's receipt, a few ms off the hand's: in
        # graph recordings 12 % of ticks got the neighbouring command that way (the reflex's command
        # arriving after the next tick had begun).
        index = state_index[1:]
        commands = state.array("commanded_stroke")[index]
        index = np.where(state.stamp[index] >= t0 + ticks[1:] - on_tick, index, -1)   # before the first state
    else:
        # the command held during tick interval k -> k+1: the last one received before tick k+1
        index = np.searchsorted(command.time, t0 + ticks[1:], side="left") - 1
        commands = np.where(index[:, None] >= 0, command.array("stroke")[np.clip(index, 0, None)], first_stroke)
    force = tactile.array("force")
    raw = tactile.array("raw")
    valid = tactile.array("valid").astype(bool)
    sigma = np.where(valid, force_sigma(force, raw, ticks, chain), 0.0)
    adc_sigma = np.where(valid, force_sigma(force, raw, ticks, replace(chain, drift_per_sqrt_s=0.0)), 0.0)

    detected = camera.array("detected").astype(bool)
    if detected.sum() < 10:
        raise RecordingRejected(f"{path}: the tracker detected the marker in {int(detected.sum())} frames; "
                                "the yaw cannot be fitted (is the marker ring visible?)")
    times = camera.stamp[detected] - t0
    yaw = camera.array("yaw")[detected]
    height = camera.array("height")[detected]
    yaw_std = camera.array("yaw_std")[detected]
    keep = (times > 0.0) & (times <= ticks[-1]) & np.isfinite(yaw) & np.isfinite(height)
    times, yaw, height, yaw_std = times[keep], yaw[keep], height[keep], yaw_std[keep]
    if len(times) < 10:
        raise RecordingRejected(f"{path}: fewer than 10 detections inside the tactile record")
    # the start: frames before the commands first move (the rollout's settle at the grasp)
    moved = np.flatnonzero(np.any(np.abs(commands - commands[0]) > 1e-6, axis=1))
    first_motion = ticks[moved[0]] if len(moved) else ticks[-1]
    start = times < max(first_motion, times[min(4, len(times) - 1)] + 1e-9)
    yaw0, height0 = float(np.mean(yaw[start])), float(np.mean(height[start]))
    slide = height0 - float(np.min(height))
    if slide > DROP_SHARE * drop_distance_m or _truth_dropped(bag):
        raise RecordingRejected(f"{path}: the object slid {slide * 1000:.1f} mm (dropped at "
                                f"{drop_distance_m * 1000:.0f} mm): a dropped object is left out of the fit")
    hold, contact = first_stroke.copy(), first_stroke.copy() - 0.24
    if "hand/grasp_bounds" in bag and len(bag["hand/grasp_bounds"]):
        bounds = bag["hand/grasp_bounds"]
        contact = np.asarray(bounds.array("lower")[-1], dtype=float)
        hold = np.asarray(bounds.array("hold")[-1], dtype=float)
    # A rollout starts at the registered grasp: the fingers at the hold stroke, which the firmware's
    # report rounds to its 1/80 grid. Starting the replay at the rounded value instead moves the kinematic
    # yaw (R1) by g_roll a (s - hold) ~ 0.03 rad, and where a contact sits near an FSR's edge that
    # moves its reading far beyond the ADC's noise; so the start is the hold when the report agrees.
    start = hold.copy() if np.all(np.abs(first_stroke - hold) <= 0.5 * STROKE_STEP + 1e-9) else first_stroke
    commands[index < 0] = start
    info = bag.metadata.get("tic_rollout", {})
    return Recording(path, tick_dt, ticks, commands, stroke, force, sigma, times, yaw,
                     np.hypot(yaw_std, YAW_SIGMA_FLOOR_RAD), height, hold, contact, yaw0, height0,
                     str(info.get("object", "")), adc_sigma, start)


def _state_on_tick_grid(state_stamps, tick_stamps, tolerance: float) -> bool:
    """Every tick has a hand/state of its own stamp (sim_hand publishes both per tick)."""
    if len(state_stamps) < len(tick_stamps):
        return False
    at = np.clip(np.searchsorted(state_stamps, tick_stamps - tolerance, side="left"), 0, len(state_stamps) - 1)
    return bool(np.all(np.abs(state_stamps[at] - tick_stamps) <= tolerance))


def _truth_dropped(bag) -> bool:
    if "sim/truth" in bag and len(bag["sim/truth"]):
        return bool(np.any(bag["sim/truth"].array("dropped")))
    return False


def bag_paths(items) -> list[Path]:
    """The .mcap files named, folders expanded to their *.mcap (sorted); a missing path is an error."""
    paths: list[Path] = []
    for item in items:
        item = Path(item)
        if item.is_dir():
            found = sorted(item.glob("*.mcap"))
            if not found:
                raise ValueError(f"{item}: a folder without .mcap files")
            paths.extend(found)
        elif item.is_file():
            paths.append(item)
        else:
            raise ValueError(f"{item}: no such file or folder")
    return paths


def load_recordings(paths, drop_distance_m: float = 0.025, report=print):
    """(usable recordings, [(path, reason)] of the rejected), each rejection reported as it is found."""
    usable, rejected = [], []
    for path in paths:
        try:
            usable.append(load_recording(path, drop_distance_m))
        except RecordingRejected as exc:
            rejected.append((Path(path), str(exc)))
            report(f"left out: {exc}")
    return usable, rejected
