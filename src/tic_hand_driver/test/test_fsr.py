"""FSR calibration and FSR board protocol: plain pytest, no ROS."""

import math
import re

import numpy as np
import pytest
import yaml

from tic_hand_driver import emulators as em
from tic_hand_driver import fsr_board
from tic_hand_driver.fsr_calibration import (
    CalibrationError,
    FsrCalibration,
    PowerLawFit,
    counts_to_conductance,
)
from tic_hand_driver.protocol import LineFault, LineRejected

R_FIXED = 10_000.0
VCC = 5.0


def divider_counts(r_fsr_ohm, r_fixed=R_FIXED, vcc=VCC):
    """Independent reference: Ohm's law for the divider, then an ideal ratiometric 10-bit ADC."""
    current = vcc / (r_fsr_ohm + r_fixed)
    v_pin = current * r_fixed
    return v_pin / vcc * 1023


def synthetic_readings(a, b, forces, noise_counts=0.0, rng=None):
    """Counts a sensor with F = a * G**b gives under known forces (quantised like the ADC)."""
    g = (np.asarray(forces) / a) ** (1.0 / b)
    counts = divider_counts(1.0 / g)
    if noise_counts:
        counts = counts + noise_counts * rng.standard_normal(counts.shape)
    return np.clip(np.rint(counts), 0, 1023)


# -- conversion ----------------------------------------------------------------------------------

@pytest.mark.parametrize("r_fsr", [250.0, 1e3, 6e3, 3e4, 1e6])
def test_conductance_matches_ohms_law(r_fsr):
    counts = divider_counts(r_fsr)
    assert counts_to_conductance(counts, R_FIXED) == pytest.approx(1.0 / r_fsr, rel=1e-9)


def test_default_calibration_reproduces_its_anchor_points():
    # the default is defined by 6 kOhm at 1 N and 1 kOhm at 10 N (fsr_calibration.py)
    cal = FsrCalibration.default()
    for r, f in ((6000.0, 1.0), (1000.0, 10.0)):
        assert cal.counts_to_newtons(np.full(3, divider_counts(r))) == pytest.approx(np.full(3, f), rel=1e-9)


def test_below_actuation_threshold_reads_zero_and_never_nan():
    cal = FsrCalibration.default()
    just_below = cal.newtons_to_counts(np.full(3, 0.099))
    assert np.all(cal.counts_to_newtons(just_below) == 0.0)
    assert np.all(cal.counts_to_newtons(cal.newtons_to_counts(np.full(3, 0.101))) > 0.1)
    weird = np.array([np.nan, -5.0, 1023.0])
    out = cal.counts_to_newtons(weird)
    assert np.all(np.isfinite(out))
    assert out[0] == 0.0 and out[1] == 0.0
    assert out[2] == pytest.approx(cal.force_limit_n)       # rail saturates at the rated range


def test_counts_newtons_round_trip():
    cal = FsrCalibration(a=[5e4, 7e4, 9e4], b=[1.1, 1.3, 1.0])
    forces = np.array([0.3, 4.0, 25.0])
    assert cal.counts_to_newtons(cal.newtons_to_counts(forces)) == pytest.approx(forces, rel=1e-9)


# -- fitting -------------------------------------------------------------------------------------

def test_fit_recovers_known_power_law_from_quantised_readings():
    truth_a, truth_b = np.array([4e4, 7e4, 1.2e5]), np.array([1.0, 1.25, 1.5])
    weights_n = np.array([0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0])       # known masses * g
    counts = np.column_stack([synthetic_readings(truth_a[i], truth_b[i], weights_n) for i in range(3)])
    cal = FsrCalibration.fit(counts, weights_n, vcc=VCC, r_fixed_ohm=R_FIXED, source="test")
    # tolerance: 1-count quantisation over ~200..950 counts moves b by well under 2 %
    assert cal.b == pytest.approx(truth_b, rel=0.02)
    test_forces = np.array([0.7, 3.0, 15.0])
    for i in range(3):
        c = synthetic_readings(truth_a[i], truth_b[i], test_forces)
        est = cal.counts_to_newtons(np.column_stack([c, c, c]))[:, i]
        assert est == pytest.approx(test_forces, rel=0.03)


def test_fit_is_unbiased_under_adc_noise_monte_carlo():
    # 200 noisy calibrations (2 counts rms noise); the mean exponent must sit within 1 % of the truth
    rng = np.random.default_rng(7)
    weights_n = np.repeat([0.5, 1.0, 2.0, 5.0, 10.0], 5)
    exps = []
    for _ in range(200):
        g = counts_to_conductance(synthetic_readings(7e4, 1.2, weights_n, 2.0, rng), R_FIXED)
        exps.append(PowerLawFit().fit(g, weights_n).b_)
    assert np.mean(exps) == pytest.approx(1.2, rel=0.01)
    assert np.std(exps) < 0.05


def test_fit_uses_per_sensor_forces_and_skips_unloaded_sensors():
    # each sensor loaded in turn (the calibration procedure), the others read ~0 at 0 N
    weights = np.array([0.5, 2.0, 8.0])
    rows, forces = [], []
    for i in range(3):
        for w in weights:
            f = np.zeros(3)
            f[i] = w
            rows.append([synthetic_readings(7e4, 1.2, [x])[0] if x > 0 else 0 for x in f])
            forces.append(f)
    cal = FsrCalibration.fit(np.array(rows), np.array(forces))
    assert cal.b == pytest.approx(np.full(3, 1.2), rel=0.02)


def test_fit_errors_say_what_is_missing():
    counts = np.full((4, 3), 500.0)
    with pytest.raises(CalibrationError, match=r"sensor 0: need samples at two or more distinct known forces"):
        FsrCalibration.fit(counts, np.full(4, 2.0))
    with pytest.raises(CalibrationError, match=r"shape \(n, 3\)"):
        FsrCalibration.fit(np.ones((4, 2)), np.ones(4))
    with pytest.raises(CalibrationError, match="finite"):
        FsrCalibration.fit(np.array([[np.nan, 1, 1]] * 2), np.ones(2))


def test_invalid_parameters_rejected():
    with pytest.raises(CalibrationError, match="a must be 3 positive"):
        FsrCalibration(a=[1.0, -1.0, 1.0])
    with pytest.raises(CalibrationError, match="r_fixed_ohm"):
        FsrCalibration(r_fixed_ohm=0.0)


# -- YAML ------------------------------------------------------------------------------------------

def test_yaml_round_trip(tmp_path):
    cal = FsrCalibration(vcc=3.3, r_fixed_ohm=4700.0, a=[1e4, 2e4, 3e4], b=[1.1, 1.2, 1.3], source="bench")
    path = tmp_path / "sub" / "fsr.yaml"
    cal.to_yaml(path)
    back = FsrCalibration.from_yaml(path)
    assert back.vcc == 3.3 and back.r_fixed_ohm == 4700.0 and back.source == "bench"
    assert back.a == pytest.approx(cal.a) and back.b == pytest.approx(cal.b)
    counts = np.array([100, 500, 900])
    assert back.counts_to_newtons(counts) == pytest.approx(cal.counts_to_newtons(counts))


def test_yaml_errors_name_the_file_and_the_problem(tmp_path):
    with pytest.raises(CalibrationError, match="FSR calibration .*missing.yaml: does not exist; run fsr_calibrate"):
        FsrCalibration.from_yaml(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"fsr_calibration": {"vcc": 5.0, "a": [1, 2, 3]}}))
    with pytest.raises(CalibrationError, match=r"bad.yaml: fsr_calibration.r_fixed_ohm is missing"):
        FsrCalibration.from_yaml(bad)
    bad.write_text(yaml.safe_dump({"fsr_calibration": {"vcc": 5.0, "r_fixed_ohm": 1e4, "a": [1, 2], "b": [1, 1, 1]}}))
    with pytest.raises(CalibrationError, match=r"fsr_calibration.a has 2 items; give a list of exactly 3 items"):
        FsrCalibration.from_yaml(bad)
    bad.write_text("fsr_calibration: [unclosed")
    with pytest.raises(CalibrationError, match="not valid YAML"):
        FsrCalibration.from_yaml(bad)


# -- board protocol -----------------------------------------------------------------------------------

def test_sample_round_trip_and_checksum_is_nmea_xor():
    line = fsr_board.format_sample(123456, [512, 0, 1023])
    payload = "123456,512,0,1023"
    expected = 0
    for ch in payload:
        expected ^= ord(ch)
    assert line == f"{payload}*{expected:02X}"
    sample = fsr_board.parse_line(line)
    assert sample.board_ms == 123456 and sample.counts.tolist() == [512, 0, 1023]


def test_every_single_digit_corruption_is_caught():
    line = fsr_board.format_sample(98765, [345, 678, 901])
    payload = line.split("*")[0]
    caught = 0
    for i, ch in enumerate(payload):
        if not ch.isdigit():
            continue
        for d in "0123456789":
            if d == ch:
                continue
            corrupted = line[:i] + d + line[i + 1:]
            with pytest.raises(LineRejected):
                fsr_board.parse_line(corrupted)
            caught += 1
    assert caught == 9 * sum(c.isdigit() for c in payload)


@pytest.mark.parametrize("payload, fault", [
    ("1,2,3", LineFault.WRONG_FIELD_COUNT),
    ("1,2,3,4,5", LineFault.WRONG_FIELD_COUNT),
    ("1,2,x,4", LineFault.NOT_A_NUMBER),
    ("1,2,-3,4", LineFault.NOT_A_NUMBER),
    ("1,2,1024,4", LineFault.OUT_OF_RANGE),
])
def test_malformed_payloads_rejected_with_reason(payload, fault):
    line = f"{payload}*{fsr_board.checksum(payload):02X}"
    with pytest.raises(LineRejected) as info:
        fsr_board.parse_line(line)
    assert info.value.fault is fault


def test_missing_or_bad_checksum():
    with pytest.raises(LineRejected) as info:
        fsr_board.parse_line("12,1,2,3")
    assert info.value.fault is LineFault.MISSING_CHECKSUM
    with pytest.raises(LineRejected) as info:
        fsr_board.parse_line("12,1,2,3*ZZ")
    assert info.value.fault is LineFault.BAD_CHECKSUM


def test_banner_and_info_lines():
    banner = fsr_board.parse_line("# tic_fsr_board v1 channels=3 rate_hz=200 adc_bits=10")
    assert isinstance(banner, fsr_board.FsrBanner)
    assert banner.version == 1 and banner.settings == {"channels": "3", "rate_hz": "200", "adc_bits": "10"}
    info = fsr_board.parse_line("# divider 10k to ground")
    assert isinstance(info, fsr_board.FsrInfo) and info.text == "divider 10k to ground"


def test_sketch_prints_the_protocol_the_parser_reads():
    from pathlib import Path
    sketch = (Path(__file__).resolve().parents[1] / "firmware" / "fsr_board" / "fsr_board.ino").read_text()
    assert f"tic_fsr_board v{fsr_board.PROTOCOL_VERSION}" in sketch
    assert f"{fsr_board.DEFAULT_BAUD}" in sketch
    assert "'*'" in sketch and "^=" in sketch          # the checksum is computed on the board


_ARDUINO_STUB = r"""
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
struct SerialT {
  void begin(unsigned long) {}
  void write(char c) { putchar(c); }
  void print(const char *s) { fputs(s, stdout); }
  void println(const char *s) { fputs(s, stdout); fputs("\r\n", stdout); }
};
static SerialT Serial;
static const uint8_t A0 = 14, A1 = 15, A2 = 16;
static const int DEFAULT = 1;
static unsigned long fake_us = 0;
unsigned long micros() { return fake_us += 250; }
unsigned long millis() { return fake_us / 1000; }
int analogRead(uint8_t pin) { return pin == A0 ? 0 : pin == A1 ? 512 : 1023; }
void analogReference(int) {}
char *ultoa(unsigned long v, char *b, int) { sprintf(b, "%lu", v); return b; }
char *itoa(int v, char *b, int) { sprintf(b, "%d", v); return b; }
"""


def test_sketch_compiled_on_the_host_prints_what_the_parser_reads(tmp_path):
    # the .ino built against a stub Arduino core (fake clock, fixed ADC readings, Serial to stdout)
    import shutil
    import subprocess
    from pathlib import Path
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("no g++ on this machine to build the sketch for the host")
    sketch = (Path(__file__).resolve().parents[1] / "firmware" / "fsr_board" / "fsr_board.ino").read_text()
    src = tmp_path / "sketch.cpp"
    src.write_text(_ARDUINO_STUB + sketch + "\nint main() { setup(); for (int i = 0; i < 4000; ++i) loop(); }\n")
    subprocess.run([gxx, "-std=gnu++11", "-Wall", "-Werror", "-o", str(tmp_path / "sketch"), str(src)],
                   check=True, capture_output=True, timeout=60)
    out = subprocess.run([str(tmp_path / "sketch")], check=True, capture_output=True, timeout=10).stdout
    lines = out.decode("ascii").split("\r\n")
    banner = fsr_board.parse_line(lines[0])
    assert isinstance(banner, fsr_board.FsrBanner) and banner.version == fsr_board.PROTOCOL_VERSION
    samples = [fsr_board.parse_line(x) for x in lines[1:] if x]
    assert len(samples) > 100
    assert all(s.counts.tolist() == [0, 512, 1023] for s in samples)
    steps = np.diff([s.board_ms for s in samples])
    assert np.all(steps == 5)                          # 200 Hz


# -- board clock --------------------------------------------------------------------------------------

def test_board_clock_stamps_within_transport_delay_monte_carlo():
    # 200 Hz samples, random transport delays of 1..20 ms and a board clock 0.3 % slow: every
    # stamp must lie between the true sample time and its arrival, and most within 3 ms of the truth
    rng = np.random.default_rng(1)
    clock = fsr_board.BoardClock()
    errors = []
    for k in range(4000):
        true_t = 100.0 + k / 200.0
        board_ms = int((true_t - 100.0) * 1000 * (1 - 0.003)) + 5000
        arrival = true_t + rng.uniform(0.001, 0.020)
        stamp = clock.stamp(board_ms, arrival)
        assert stamp <= arrival
        errors.append(stamp - true_t)
    errors = np.array(errors[200:])
    assert np.all(errors > -0.003)                   # never meaningfully before the sample was taken
    assert np.median(np.abs(errors)) < 0.004


def test_board_clock_unwraps_millis_and_detects_reset():
    clock = fsr_board.BoardClock()
    wrap = fsr_board.BOARD_CLOCK_WRAP_MS
    t1 = clock.stamp(wrap - 5, 10.0)
    t2 = clock.stamp(5, 10.010)                      # millis() rolled over 10 ms later
    assert t2 - t1 == pytest.approx(0.010, abs=1e-6)
    clock.stamp(600_000, 10.020)
    clock.stamp(100, 10.030)                         # jumped back 10 min: a reboot, not a wrap
    assert clock.resets == 1
    assert math.isclose(clock.stamp(110, 10.040), 10.040, abs_tol=0.011)


def _clock_run(clock, seconds, rate_error=0.0, rng=None, tamper=None, delay=(0.001, 0.020)):
    """Feed `clock` 200 Hz samples of a board whose millis() runs (1 - rate_error) times the host's,
    arriving after a random transport delay; tamper(k, board_ms) may change a line's time.
    Returns (true times, stamps, arrivals)."""
    rng = rng or np.random.default_rng(3)
    true_t = 100.0 + np.arange(int(seconds * 200)) / 200.0
    stamps, arrivals = [], []
    for k, t in enumerate(true_t):
        board_ms = int((t - 100.0) * 1000 * (1 - rate_error)) + 5000
        if tamper is not None:
            board_ms = tamper(k, board_ms)
        arrival = t + rng.uniform(*delay)
        stamps.append(clock.stamp(board_ms, arrival))
        arrivals.append(arrival)
    return true_t, np.array(stamps), np.array(arrivals)


def test_one_future_stamped_line_does_not_make_later_samples_stale():
    # one checksum-valid line 0.6 s ahead (a corrupted but valid time): before, the minimum offset
    # took it and every later sample was stamped 0.6 s early, i.e. stale for the reactive loop
    clock = fsr_board.BoardClock()
    true_t, stamps, arrivals = _clock_run(clock, 10.0, tamper=lambda k, ms: ms + 600 if k == 1000 else ms)
    assert np.all(stamps <= arrivals)
    errors = np.delete(stamps - true_t, 1000)[200:]
    assert errors.min() > -0.003 and errors.max() < 0.021, (errors.min(), errors.max())
    assert clock.outliers == 1 and clock.health(true_t[-1]) == ""   # rejected, and a one-off is no fault


@pytest.mark.parametrize("rate_error", [0.015, -0.015, 0.003, -0.003])
def test_board_clock_rate_is_tracked_slow_or_fast(rate_error):
    # a board clock 1.5 % slow: before, the offset could creep up at only 1 %/s and the stamps fell
    # behind by 0.5 % of the run (stale after 10 s, forever); now the fitted rate follows it
    clock = fsr_board.BoardClock()
    true_t, stamps, arrivals = _clock_run(clock, 30.0, rate_error)
    assert np.all(stamps <= arrivals)
    errors = (stamps - true_t)[400:]                            # after 2 s: the rate needs 1 s of history
    assert errors.min() > -0.003 and errors.max() < 0.021, (errors.min(), errors.max())
    assert np.median(np.abs(errors)) < 0.004
    assert clock.rate_error == pytest.approx(rate_error, abs=0.001)
    health = clock.health(true_t[-1])
    if abs(rate_error) > clock.max_rate_error:
        assert f"runs {clock.rate_error * 100:+.2f} % off the host's" in health   # a clock fault, with its size
    else:
        assert health == ""


def test_board_clock_step_is_resynchronised_and_reported():
    # the board's time jumps 0.6 s ahead for good (not a reboot): after resync_after lines the
    # estimate starts over instead of calling every later sample an outlier
    clock = fsr_board.BoardClock()
    true_t, stamps, arrivals = _clock_run(clock, 6.0, tamper=lambda k, ms: ms + 600 if k >= 600 else ms)
    assert clock.resyncs == 1
    errors = (stamps - true_t)[600 + clock.resync_after + 200:]
    assert errors.min() > -0.003 and errors.max() < 0.021
    assert re.search(r"stepped by 0\.(5[7-9]|60)", clock.health(true_t[600 + clock.resync_after + 10]))
    assert clock.health(true_t[-1]) == ""                          # over once the window has passed


def test_late_arrivals_under_load_are_no_clock_fault():
    # a loaded host reads the port late for a second at a time (every sample 40-60 ms late): that
    # is delay, not a clock fault, and the samples after it are stamped as before
    rng = np.random.default_rng(5)
    clock = fsr_board.BoardClock()
    faults = 0
    for k in range(200 * 12):
        t = 100.0 + k / 200.0
        late = 0.040 if (k // 200) % 3 == 1 else 0.0
        clock.stamp(5000 + k * 5, t + late + rng.uniform(0.001, 0.020))
        faults += clock.health(t) != ""
    assert faults == 0 and clock.outliers == 0 and clock.resyncs == 0
    assert abs(clock.rate_error) < 0.002


def test_repeated_future_lines_are_a_clock_fault():
    clock = fsr_board.BoardClock()
    true_t, _, _ = _clock_run(clock, 3.0, tamper=lambda k, ms: ms + 300 if k in (400, 450, 500) else ms)
    assert clock.outliers == 3
    assert "3 lines" in clock.health(true_t[510])



def _first_fault_after(clock_factory, seconds, tamper, step_k, rng_seed=7, delay=(0.001, 0.020)):
    """Feed 200 Hz lines (true time t_k, board time tampered), asking health() after each as the
    driver's status does; returns (clock, true times, stamps, arrivals, time of the first fault at
    or after line step_k, or None)."""
    rng = np.random.default_rng(rng_seed)
    clock = clock_factory()
    true_t = 100.0 + np.arange(int(seconds * 200)) / 200.0
    stamps, arrivals, first_fault = [], [], None
    for k, t in enumerate(true_t):
        board_ms = tamper(k, int((t - 100.0) * 1000) + 5000)
        arrival = t + rng.uniform(*delay)
        stamps.append(clock.stamp(board_ms, arrival))
        arrivals.append(arrival)
        if first_fault is None and k >= step_k and clock.health(arrival) != "":
            first_fault = arrival
    return clock, true_t, np.array(stamps), np.array(arrivals), first_fault


@pytest.mark.parametrize("step_ms", [60, 300, 900, 1500, 5000])
def test_board_clock_step_back_is_flagged_at_once_and_no_sample_is_stamped_early(step_ms):
    # the board's millis() runs back by step_ms for good (a glitching resonator, a firmware bug; not
    # a reboot, which jumps back to 0 after its banner): before, a step under 1 s was neither a wrap
    # nor a reset and the gate rejects only future offsets, so 382 samples of a 300 ms step were stamped 300 ms
    # early and the fault came 3.3 s later. The truth is each line's true sampling time, known here.
    step_k = 1000
    clock, true_t, stamps, arrivals, fault_at = _first_fault_after(
        fsr_board.BoardClock, 8.0, lambda k, ms: ms - step_ms if k >= step_k else ms, step_k)
    # beyond reset_jump_s (1 s) it is taken for a reboot whose banner was lost: restarted as well
    assert (clock.steps_back, clock.resets) == ((1, 0) if step_ms < 1000 else (0, 1))
    assert fault_at is not None and fault_at - true_t[step_k] <= 0.2, fault_at
    assert "stepped back" in clock.health(arrivals[step_k])
    assert np.all(stamps <= arrivals)
    early = true_t[step_k:] - stamps[step_k:]
    assert early.max() <= 0.050, f"a sample stamped {early.max() * 1e3:.1f} ms early after the step"
    settled = (stamps - true_t)[step_k + 200:]                   # 1 s later: as before the step
    assert settled.min() > -0.003 and settled.max() < 0.021, (settled.min(), settled.max())
    assert clock.health(true_t[-1]) == ""                        # the fault is held 0.9 s, then OK


def test_board_clock_small_step_back_is_no_fault_and_stamps_stay_within_bound():
    # 20 ms back: within step_back_s; the samples are at most that (plus transport) early
    step_k = 1000
    clock, true_t, stamps, arrivals, fault_at = _first_fault_after(
        fsr_board.BoardClock, 6.0, lambda k, ms: ms - 20 if k >= step_k else ms, step_k)
    assert fault_at is None and clock.steps_back == 0 and clock.resyncs == 0
    assert (true_t - stamps).max() <= 0.050
    assert np.all(stamps <= arrivals)


def test_board_time_jitter_of_20_ms_is_no_step_back():
    # board times jittering by +-20 ms line to line (backward jumps of up to 35 ms between lines)
    rng = np.random.default_rng(11)
    jitter = rng.uniform(-20, 20, 2000).round().astype(int)
    clock, true_t, stamps, arrivals, fault_at = _first_fault_after(
        fsr_board.BoardClock, 10.0, lambda k, ms: ms + int(jitter[k]), 0)
    assert clock.steps_back == 0 and clock.resyncs == 0 and fault_at is None
    assert np.all(stamps <= arrivals)
    assert (true_t - stamps)[200:].max() <= 0.050


def test_one_line_with_a_past_time_is_flagged_and_never_stamped_early():
    # a single checksum-valid line 300 ms in the past, then the true times again: the re-anchoring
    # at that line must not stamp the following lines early (they lie 300 ms below it: outliers, capped
    # at their arrival, then a resync)
    step_k = 1000
    clock, true_t, stamps, arrivals, fault_at = _first_fault_after(
        fsr_board.BoardClock, 8.0, lambda k, ms: ms - 300 if k == step_k else ms, step_k)
    assert clock.steps_back == 1
    assert fault_at is not None and fault_at - true_t[step_k] <= 0.2
    assert np.all(stamps <= arrivals)
    assert (true_t - stamps)[step_k:].max() <= 0.050
    settled = (stamps - true_t)[step_k + 400:]
    assert settled.min() > -0.003 and settled.max() < 0.021
    assert clock.health(true_t[-1]) == ""


def test_millis_wrap_under_transport_jitter_is_no_step_back():
    wrap = fsr_board.BOARD_CLOCK_WRAP_MS
    clock, true_t, stamps, arrivals, fault_at = _first_fault_after(
        fsr_board.BoardClock, 6.0, lambda k, ms: (ms + wrap - 7000) % wrap, 0)   # wraps 2 s in
    assert clock.steps_back == 0 and clock.resets == 0 and clock.resyncs == 0 and fault_at is None
    errors = (stamps - true_t)[200:]
    assert errors.min() > -0.003 and errors.max() < 0.021


# -- the calibration command ----------------------------------------------------------------------------

def test_fsr_calibrate_live_recovers_the_boards_true_curves(tmp_path):
    import re

    from tic_hand_driver import fsr_calibrate
    truth = FsrCalibration(a=[5e4, 8e4, 1.1e5], b=[1.1, 1.3, 1.2])       # three different parts
    with em.FsrBoardEmulator(tmp_path / "ttyFSR", calibration=truth, noise_counts=1.0) as board:
        def operator(text):                                                # puts the weight it is asked for
            m = re.search(r"Put ([\d.]+) g .*\(sensor (\d)\)", text)
            board.force[:] = 0.0
            if m:
                board.force[int(m.group(2))] = float(m.group(1)) * fsr_calibrate.G_TO_N
            return ""
        out_path = tmp_path / "cal" / "fsr.yaml"
        rc = fsr_calibrate.main(["--port", str(tmp_path / "ttyFSR"), "--weights-g", "50,200,1000",
                                 "--samples", "20", "--settle", "0.05", "--out", str(out_path)],
                                prompt=operator, out=lambda *a: None)
    assert rc == 0
    cal = FsrCalibration.from_yaml(out_path)
    assert cal.b == pytest.approx(truth.b, rel=0.03)
    loads = np.array([0.3, 1.0, 5.0])                                        # between and beyond the weights
    for i in range(3):
        c = np.zeros((3, 3))
        c[:, i] = truth.newtons_to_counts(np.column_stack([loads] * 3))[:, i]
        assert cal.counts_to_newtons(c)[:, i] == pytest.approx(loads, rel=0.05)
    # the readings were kept and the offline fit of them gives the same calibration
    rc = fsr_calibrate.main(["--from-csv", str(out_path.with_suffix(".csv")), "--out", str(tmp_path / "again.yaml")],
                            out=lambda *a: None)
    assert rc == 0
    assert FsrCalibration.from_yaml(tmp_path / "again.yaml").b == pytest.approx(cal.b, rel=1e-3)


def test_fsr_calibrate_refuses_readings_that_do_not_follow_the_weights(tmp_path, capsys):
    # the emulated board of scripts/emulate_hardware.py keeps its forces whatever weight is "put on": the
    # fit used to write a calibration (log-residual 1.1, exit 0) from readings that describe nothing
    from tic_hand_driver import fsr_calibrate
    with em.FsrBoardEmulator(tmp_path / "ttyFSR") as board:
        board.force[:] = [1.0, 1.5, 0.8]
        out_path = tmp_path / "fsr.yaml"
        rc = fsr_calibrate.main(["--port", str(tmp_path / "ttyFSR"), "--weights-g", "20,50,100",
                                 "--samples", "10", "--settle", "0", "--out", str(out_path)],
                                prompt=lambda text: "", out=lambda *a: None)
    assert rc == 1
    err = capsys.readouterr().err
    assert "sensor 0: the reading did not change with the load" in err
    assert not out_path.exists()
    assert out_path.with_suffix(".csv").exists()          # the readings are kept for a look


def test_fsr_calibrate_bad_csv_is_a_clear_error(tmp_path, capsys):
    from tic_hand_driver import fsr_calibrate
    bad = tmp_path / "r.csv"
    bad.write_text("force,counts\n1,2\n")
    assert fsr_calibrate.main(["--from-csv", str(bad), "--out", str(tmp_path / "x.yaml")]) == 1
    assert "expected a header with the columns f0_n,f1_n,f2_n,c0,c1,c2" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()


@pytest.mark.parametrize("field, value, match", [
    ("format_version", [1], r"fsr_calibration.format_version = \[1\] is not supported; give 1"),
    ("format_version", 2, r"fsr_calibration.format_version = 2 is not supported"),
    ("vcc", "five", r"fsr_calibration.vcc = 'five' is text, not a number"),
    ("a", ["x", 1, 1], r"fsr_calibration.a\[0\] = 'x' is text, not a number"),
    ("adc_max", 10.5, r"fsr_calibration.adc_max = 10.5 is a number, not an integer"),
    ("force_limit_n", True, r"fsr_calibration.force_limit_n = True is a boolean, not a number"),
])
def test_a_wrongly_typed_field_is_named_in_one_line(tmp_path, field, value, match):
    path = tmp_path / "cal.yaml"
    FsrCalibration.default().to_yaml(path)
    doc = yaml.safe_load(path.read_text())
    doc["fsr_calibration"][field] = value
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match=match) as info:
        FsrCalibration.from_yaml(path)
    assert "cal.yaml" in str(info.value) and "\n" not in str(info.value)
