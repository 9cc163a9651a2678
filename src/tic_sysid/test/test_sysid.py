"""tic_sysid: the replay against the simulator itself, the noise model against Monte Carlo, bad
recordings left out with their file named, and the fit on recordings of a hidden simulator."""

import math
from dataclasses import replace

import numpy as np
import pytest
import yaml

from tic_hand_driver.fsr_model import FsrChainParams, PowerLawFsrInverse, force_to_counts
from tic_hand_driver.hand_model import HandModel, params_from_object
from tic_objects.objects import load_object
from tic_reactive.calibration import SlipCalibration
from tic_sysid.excitation import ExcitationSettings
from tic_sysid.parameters import DEFAULT_PARAMETERS, FitParameter, apply, nominal_values
from tic_sysid.recordings import Recording, RecordingRejected, force_sigma, load_recording, load_recordings
from tic_sysid.replay import simulate
from tic_sysid.synthetic import CameraTruth, draw_truth, record_excitation


@pytest.fixture(scope="module")
def cup():
    spec = load_object("cup")
    return spec, params_from_object(spec), SlipCalibration.load(spec.slip_calibration_file)


def test_replay_matches_hand_model_on_drawn_constants(cup):
    """The vectorised replay against HandModel.step (the oracle), with creep, sliding turns and a drop."""
    _, base, _ = cup
    # noise-free FSRs: the readings are compared too (to the ADC's rounding)
    quiet = replace(base.fsr, noise_counts=0.0, drift_per_sqrt_s=0.0)
    sets = [replace(draw_truth(base, DEFAULT_PARAMETERS, seed)[0], fsr=quiet,
                    fsr_contact_offset_m=(0.002, -0.003, 0.001)) for seed in range(3)]
    rng = np.random.default_rng(7)
    ticks = 500
    recordings, truths = [], []
    for params in sets:
        model = HandModel(params, seed=1)
        model.reset_grasp(operator_confirmed=True)
        lower, upper = model.grasp_bounds
        hold = model.hold_stroke
        commands, rows, readings = [], [model.truth], [model.read_tactile().force]
        u = hold
        for k in range(ticks):
            if k % 23 == 0:
                u = np.clip(hold + rng.normal(0.0, 0.1, 3), lower, upper)
            if 380 < k:
                u = lower + 0.03          # loosened: creep, then a drop
            model.step(u, 0.01)
            commands.append(u)
            rows.append(model.truth)
            readings.append(model.read_tactile().force)
        zeros = np.zeros((ticks + 1, 3))
        times = np.arange(ticks + 1) * 0.01
        recordings.append(Recording(None, 0.01, times, np.array(commands), np.array([r.stroke for r in rows]), zeros,
                                    zeros, times, times, times, times, hold, lower, 0.0, 0.0))
        truths.append((rows, np.array(readings)))
    # every recording under every set in one batch; the diagonal is each hand's own replay
    predictions = simulate(sets, recordings)
    for j, (rows, readings) in enumerate(truths):
        pr = predictions[j]
        # the FSR reading (sensed share, hysteresis): one ADC count is ~0.5 % of the force
        np.testing.assert_allclose(pr.reading[j], readings, rtol=0.02, atol=0.02)
        np.testing.assert_allclose(pr.stroke[j], [r.stroke for r in rows], atol=1e-12)
        np.testing.assert_allclose(pr.normal[j], [r.normal_force for r in rows], atol=1e-9)
        np.testing.assert_allclose(pr.yaw[j], [r.yaw for r in rows], atol=1e-9)
        np.testing.assert_allclose(pr.slip[j], [r.slip_displacement for r in rows], atol=1e-12)
        assert pr.dropped[j] == rows[-1].dropped
    assert any(rows[-1].slip_displacement > 0.0 for rows, _ in truths), "no creep exercised"
    assert any(max(abs(r.yaw_rate) for r in rows) > 1.0 for rows, _ in truths), "no fast turn exercised"


def test_replay_from_a_start_off_the_hold_stroke_matches_hand_model(cup):
    """A rollout through the graph begins where the reflex has already moved the fingers from the hold (it
    squeezes from the grasp on, before the recorder's first sample): the replay from those strokes and
    the yaw there, against HandModel carrying on from the same state (the oracle)."""
    _, base, _ = cup
    quiet = replace(base.fsr, noise_counts=0.0, drift_per_sqrt_s=0.0)
    for seed in (4, 5):
        params = replace(draw_truth(base, DEFAULT_PARAMETERS, seed)[0], fsr=quiet)
        model = HandModel(params, seed=1)
        model.reset_grasp(operator_confirmed=True)
        lower, upper = model.grasp_bounds
        hold = model.hold_stroke
        squeeze = np.clip(hold + 0.06 + 0.03 * np.array([1.0, -1.0, -1.0]), lower, upper)
        for _ in range(200):                      # before the recording: 2 s, the object settles
            model.step(squeeze, 0.01)
        start = model.truth
        assert abs(start.yaw_rate) < 1e-6 and np.max(np.abs(start.stroke - hold)) > 0.05
        rng = np.random.default_rng(seed)
        commands, rows, u = [], [start], squeeze
        for k in range(300):
            if k % 29 == 0:
                u = np.clip(hold + rng.normal(0.0, 0.08, 3), lower, upper)
            model.step(u, 0.01)
            commands.append(u)
            rows.append(model.truth)
        zeros = np.zeros((301, 3))
        times = np.arange(301) * 0.01
        recording = Recording(None, 0.01, times, np.array(commands), np.array([r.stroke for r in rows]), zeros, zeros,
                              times, times, times, times, hold, lower, float(start.yaw), 0.0,
                              start_stroke=np.array(start.stroke))
        predicted = simulate([params], [recording])[0]
        np.testing.assert_allclose(predicted.stroke[0], [r.stroke for r in rows], atol=1e-12)
        np.testing.assert_allclose(predicted.yaw[0], [r.yaw for r in rows], atol=1e-6)
        np.testing.assert_allclose(predicted.normal[0], [r.normal_force for r in rows], atol=1e-6)


def test_recordings_stamped_in_epoch_seconds_read_as_those_stamped_near_zero(tmp_path, cup):
    """A graph's stamps are wall-clock epoch seconds (float64 holds them to 0.24 us): the same rollout
    stamped from 1.8e9 s and from 100 s must give the same tick grid, strokes and commands (the oracle:
    the second file). A median period 1e-8 s off read every stroke a tick late after a second."""
    _, base, calibration = cup
    near, epoch = tmp_path / "near.mcap", tmp_path / "epoch.mcap"
    _short(near, base, calibration, 3, t_start=100.0)
    _short(epoch, base, calibration, 3, t_start=1_798_000_000.0)
    a, b = load_recording(near), load_recording(epoch)
    assert a.n_ticks == b.n_ticks > 250
    assert abs(a.tick_dt - b.tick_dt) < 1e-9
    np.testing.assert_array_equal(b.commands, a.commands)
    np.testing.assert_array_equal(b.stroke, a.stroke)
    np.testing.assert_allclose(b.camera_times, a.camera_times, atol=1e-6)
    np.testing.assert_array_equal(b.yaw, a.yaw)


def test_a_constant_is_added_by_one_line(cup):
    _, base, _ = cup
    extra = DEFAULT_PARAMETERS + (FitParameter("force_saturation_index", "physical.force_saturation_n[1]",
                                               (2.0, 8.0), unit="N"),)
    values = nominal_values(extra, base)
    assert values[-1] == base.force_saturation_n[1]
    values[-1] = 3.21
    params, observation = apply(extra, values, base)
    assert params.force_saturation_n == (base.force_saturation_n[0], 3.21, base.force_saturation_n[2])
    with pytest.raises(ValueError, match="where"):
        FitParameter("x", "physical.no such", (0.1, 1.0))


def test_force_sigma_matches_the_fsr_chain_by_monte_carlo():
    """The likelihood's sigma of a calibrated force (no drift) against the spread of noisy ADC readings."""
    chain = replace(FsrChainParams(), drift_per_sqrt_s=0.0)
    inverse = PowerLawFsrInverse(chain, (1.0, 1.0, 1.0))
    rng = np.random.default_rng(3)
    for force in (0.5, 2.0, 4.0, 8.0):
        counts = force_to_counts(np.full((20000, 3), force), np.ones(3), chain, rng)
        measured = inverse.counts_to_newtons(counts)
        predicted = force_sigma(np.full((1, 3), force), force_to_counts(np.full((1, 3), force), np.ones(3), chain),
                                np.zeros(1), chain)[0, 0]
        assert abs(measured.std() / predicted - 1.0) < 0.1, (force, measured.std(), predicted)


def _short(path, params, calibration, seed, **kwargs):
    return record_excitation(path, params, seed, calibration, CameraTruth(0.03), ExcitationSettings(duration_s=3.0),
                             **kwargs)


def test_the_height_level_is_a_nuisance_not_the_first_frames(tmp_path, cup):
    """The tracker's height is relative to its reference frame, so where the object stands at zero slide
    is unknown: the likelihood must not change when every recorded height moves by the same amount, nor
    with the mean of the first frames (height0: it is off by the slide while they are taken, 0.2-0.6 mm
    in sysid draw 408, which the fit then absorbed into the creep constants). Exact up to round-off."""
    from tic_sysid.fit import Identification

    _, base, calibration = cup
    _short(tmp_path / "r.mcap", base, calibration, 3)
    recording = load_recording(tmp_path / "r.mcap", base.drop_distance_m)
    variants = [recording, replace(recording, height=recording.height + 0.0005),
                replace(recording, height0=recording.height0 - 0.0004)]
    residuals = []
    for rec in variants:
        ident = Identification([rec], base, progress=None)
        u = np.concatenate([ident.to_unit(ident.nominal), [0.5]])
        residuals.append(ident.residuals_batch(u[None, :])[0])
    for r in residuals[1:]:
        np.testing.assert_allclose(r, residuals[0], rtol=0.0, atol=1e-6)


def test_one_channel_off_is_flagged_where_the_total_hides_it(tmp_path, cup):
    """The consistency check per channel: at the hidden truth no channel is above what the noise model's
    replicates give it; with the index FSR's gain 0.05 of its prior range off, the total -log L is still
    inside the total's 4-sigma spread (measured: 1313 against 1216 + 4 x 53), but the index's channel is
    not, and the fit says which. (Sysid draw 419 ended in such an optimum, unflagged before: the index's
    forces 2459 against 1651 +- 110, the total inside +-209.)"""
    from tic_sysid.fit import CONSISTENT_SIGMAS, START_YAW_RANGE_RAD, Identification
    from tic_sysid.synthetic import calibration_for, true_simulator

    spec, base, calibration = cup
    truth_params, observation, truth = draw_truth(base, DEFAULT_PARAMETERS, 11)
    record_excitation(tmp_path / "r.mcap", true_simulator(truth_params, observation), 11000,
                      calibration_for(calibration, base, truth_params), CameraTruth(observation["camera_latency_s"]),
                      ExcitationSettings(duration_s=4.0))
    recording = load_recording(tmp_path / "r.mcap", base.drop_distance_m)
    ident = Identification([recording], base, progress=None)
    names = [p.name for p in ident.parameters]
    at_truth = np.concatenate([ident.to_unit([truth[n] for n in names]),
                               [0.5 - recording.yaw0 / (2.0 * START_YAW_RANGE_RAD)]])
    results = []
    for shift in (0.0, 0.05):
        u = at_truth.copy()
        k = names.index("fsr_gain_index")
        u[k] += shift if u[k] + shift <= 1.0 else -shift
        residual, jacobian = ident._evaluate(u, True)
        results.append(ident._laplace(u, residual, jacobian, 0.0, ""))
    truth_fit, off = results
    assert truth_fit.consistent and truth_fit.inconsistent_channels == (), truth_fit.inconsistent_channels
    assert off.cost <= off.expected_cost + CONSISTENT_SIGMAS * off.expected_cost_sd   # the total hides it
    assert not off.consistent
    assert [c[0] for c in off.inconsistent_channels] == ["the index's FSR drift prior"], off.inconsistent_channels
    assert "NOT consistent in the index's FSR drift prior" in off.summary()
    # the restart re-spreads the constants that channel is most sensitive to, the index's gain among them,
    # and keeps every other constant and the start yaws where the wrong optimum had them
    residual, jacobian = ident._evaluate(u, True)
    restart = ident._channel_restart(u, jacobian, off.inconsistent_channels, 0)
    changed = {names[i] for i in np.flatnonzero(restart[:len(names)] != u[:len(names)])}
    assert "fsr_gain_index" in changed and len(changed) == 5, changed
    assert np.array_equal(restart[len(names):], u[len(names):])
    assert np.all((restart >= 0.0) & (restart <= 1.0))


def test_the_staged_start_follows_the_model_from_the_strokes_to_the_forces(tmp_path, cup):
    """The staged start reads which constants each channel depends on from the Jacobian (the strokes: the
    actuator alone; the yaw: also the rolling kinematics and the camera's latency; the forces: each
    finger's own contact, stiffness, gain and FSR offset), and from the object file's constants it brings
    the strokes and the yaw to the hidden truth's -log L there (the oracle: the truth, which the fit never
    sees) and the total far below where it started. Sysid draws 413 and 418 started millions above their
    noise with all constants fitted at once and ended in wrong optima."""
    from tic_sysid.fit import START_YAW_RANGE_RAD, Identification
    from tic_sysid.synthetic import calibration_for, true_simulator

    spec, base, calibration = cup
    truth_params, observation, truth = draw_truth(base, DEFAULT_PARAMETERS, 418)
    record_excitation(tmp_path / "r.mcap", true_simulator(truth_params, observation), 418000,
                      calibration_for(calibration, base, truth_params), CameraTruth(observation["camera_latency_s"]),
                      ExcitationSettings(duration_s=4.0))
    recording = load_recording(tmp_path / "r.mcap", base.drop_distance_m)
    ident = Identification([recording], base, progress=None)
    names = [p.name for p in ident.parameters]
    start = np.concatenate([np.clip(ident.to_unit(ident.nominal), 1e-3, 1 - 1e-3), [0.5]])
    staged = ident._staged_start(start)
    stages = dict(ident.stages)
    assert set(stages["the strokes"]) == {"actuator_time_constant_s", "actuator_speed_per_s"}, stages
    kinematic = set(stages["the strokes and the yaw"])
    assert {"roll_gain_rad", "roll_arm_index", "roll_arm_middle", "camera_latency_s"} <= kinematic, kinematic
    assert not any(n.startswith(("fsr_gain", "finger_stiffness", "contact_stroke")) for n in kinematic), kinematic
    for finger in ("thumb", "index", "middle"):
        own = set(stages[f"the {finger}'s forces"])
        assert {f"contact_stroke_{finger}", f"fsr_gain_{finger}", f"finger_stiffness_{finger}"} <= own, stages
    at_truth = np.concatenate([ident.to_unit([truth[n] for n in names]),
                               [0.5 - recording.yaw0 / (2.0 * START_YAW_RANGE_RAD)]])
    costs = {}
    for label, u in (("start", start), ("staged", staged), ("truth", at_truth)):
        residual = ident.residuals_batch(u[None, :])[0]
        by_channel = dict(zip(ident._channel_names(), ident._channel_costs(residual), strict=True))
        kinematic_cost = sum(c for k, c in by_channel.items() if "stroke" in k or k == "the yaw")
        costs[label] = (kinematic_cost, 0.5 * float(residual @ residual))
    assert costs["staged"][0] <= 1.05 * costs["truth"][0], costs
    assert costs["staged"][1] < 0.1 * costs["start"][1], costs


def test_bad_recordings_are_left_out_with_their_file_named(tmp_path, cup):
    spec, base, calibration = cup
    good = tmp_path / "good.mcap"
    _short(good, base, calibration, 1)
    truncated = tmp_path / "truncated.mcap"
    data = good.read_bytes()
    truncated.write_bytes(data[: int(len(data) * 0.6)])
    # a recording without the tracker's topic: the same file with object/state taken out
    from tic_recording.bag_reader import read_bag
    from tic_recording.mcap_writer import BagWriter, TopicSpec

    bag = read_bag(good)
    missing = tmp_path / "no_tracker.mcap"
    writer = BagWriter(missing, {name: TopicSpec(d.type_name) for name, d in bag.topics.items()
                                 if name != "/object/state"})
    for log_time, topic, raw in bag.messages_in_log_order([t for t in bag.topics if t != "/object/state"]):
        writer.write(topic, raw, log_time)
    writer.close()
    # a rollout that dropped the object: slippery, reflex off, grip loosened to the contact
    dropped = tmp_path / "dropped.mcap"
    slippery = replace(base, friction_coefficient=0.2)
    probe = HandModel(slippery, seed=2)
    result = _short(dropped, slippery, calibration, 2, reflex=False, stop_slide_m=1.0,
                    schedule=[(0.0, probe.hold_stroke), (0.5, probe.grasp_stroke + 0.02)])
    assert result["dropped"]
    lines = []
    usable, rejected = load_recordings([good, truncated, missing, dropped], report=lines.append)
    assert [r.path for r in usable] == [good]
    reasons = {path.name: reason for path, reason in rejected}
    assert "truncated" in reasons["truncated.mcap"] and str(truncated) in reasons["truncated.mcap"]
    assert "object/state" in reasons["no_tracker.mcap"] and "missing" in reasons["no_tracker.mcap"]
    assert "dropped" in reasons["dropped.mcap"]
    assert len(lines) == 3
    with pytest.raises(RecordingRejected, match="no_tracker.mcap"):
        load_recording(missing)


def test_identify_writes_an_object_file_the_simulator_loads(tmp_path, cup, capsys):
    """The command end to end on two short recordings (a small optimiser budget: this checks the
    plumbing; the recovery is checked below and in bench/bench_sysid_coverage.py)."""
    spec, base, calibration = cup
    bags = tmp_path / "bags"
    bags.mkdir()
    for i in range(2):
        _short(bags / f"r{i}.mcap", base, calibration, 10 + i)
    (bags / "broken.mcap").write_bytes(b"not an mcap file")
    from tic_sysid.identify import main

    out = tmp_path / "fitted" / "cup_identified.yaml"
    assert main(["--bags", str(bags), "--object", "cup", "--out", str(out), "--max-batches", "3"]) == 0
    printed = capsys.readouterr()
    assert "broken.mcap" in printed.err and "2 of 3 recordings used" in printed.out
    identified = load_object(out)
    params = params_from_object(identified)
    model = HandModel(params, seed=0)
    model.reset_grasp(operator_confirmed=True)
    model.step(model.hold_stroke, 0.5)
    assert not model.truth.dropped
    assert identified.marker_layout == spec.marker_layout and identified.goal_yaw_rad == spec.goal_yaw_rad
    report = yaml.safe_load(out.with_name("cup_identified.identification.yaml").read_text())
    assert {c["name"] for c in report["constants"]} == {p.name for p in DEFAULT_PARAMETERS}
    assert report["recordings_left_out"][0]["file"].endswith("broken.mcap")


@pytest.fixture(scope="module")
def hidden_draw(tmp_path_factory):
    """One hidden draw (constants drawn in their ranges, not the defaults), 5 excitation rollouts of 8 s."""
    from tic_sysid.validation import run_draw

    return run_draw(5, tmp_path_factory.mktemp("draw"), rollouts=5, duration=8.0, held_out=1)


@pytest.mark.slow
@pytest.mark.timeout(1500)   # one draw: recording, a fit of ~25 Jacobian batches, held-out replays (minutes)
def test_identified_simulator_predicts_held_out_rollouts(hidden_draw):
    """The actuator, rolling gain and latency are identified and hold the truth, and a held-out
    rollout's yaw is predicted within 3 deg RMS of the true simulator's, its largest slide within 1 mm.
    (Before the replay started at the hold stroke and fitted the start yaw, this draw's fit ended at
    5.1 deg RMS: a 0.7 deg start-yaw bias moved the readings of contacts near an FSR's edge.)"""
    expected = {"actuator_time_constant_s", "roll_gain_rad", "camera_latency_s"}
    assert expected <= set(hidden_draw.covered)
    assert all(hidden_draw.covered[name] for name in expected), hidden_draw.covered
    assert hidden_draw.yaw_rms_deg and max(hidden_draw.yaw_rms_deg) < 3.0, hidden_draw.yaw_rms_deg
    assert max(hidden_draw.slide_difference_mm) < 1.0, hidden_draw.slide_difference_mm
    assert math.isfinite(hidden_draw.fit_seconds)


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_the_likelihood_describes_the_recordings_and_the_intervals_hold_the_truth(hidden_draw):
    """The noise model (the covariance's source) explains how far below the truth's -log L the fit lies:
    within a factor 3 (its spread over draws is ~30 %; a misspecified force model gave 285179 against
    43 expected on this draw). And at most two of the identifiable constants miss their 95 % interval
    (coverage over many draws: bench/bench_sysid_coverage.py)."""
    assert 0.0 < hidden_draw.cost_gap < 3.0 * hidden_draw.expected_gap + 10.0, (hidden_draw.cost_gap,
                                                                              hidden_draw.expected_gap)
    inside = sum(hidden_draw.covered.values())
    assert inside >= len(hidden_draw.covered) - 2, hidden_draw.covered


@pytest.mark.slow
@pytest.mark.timeout(900)   # 5 rollouts of 8 s recorded (~5 s) and one fit of 23 constants (~1-3 min)
def test_a_trials_randomised_hand_is_identified_with_its_fsr_placement_and_rolling_arms(tmp_path, cup):
    """The hidden hand is a trial's (hand_model.randomized_params(cup, 7): mass, stiffness, force
    saturation, rolling arms, FSR gains and the FSRs' placement drawn around the object file's), which
    identify fits with the object file's values for what it does not fit. Before the FSR contact
    offsets, the fingers' rolling arms and stiffness were fitted, -log L stayed at ~23 million on these
    recordings (the thumb's FSR 4.7 mm off the file's placement) and ~73,000 with the offsets alone,
    against ~11,500 the noise model expects. The oracle is the hidden hand itself: the fit must be
    consistent with the noise model, and the placement and the arms must hold the truth inside their
    95 % intervals, within 0.2 mm and 1 %. The object's radius is kept at the file's (identify does
    not fit it: a 1.7 % error moves the offsets by 0.1 mm, parameters.py)."""
    from tic_hand_driver.hand_model import randomized_params
    from tic_sysid.fit import Identification
    from tic_sysid.synthetic import calibration_for

    spec, base, calibration = cup
    hidden = replace(randomized_params(spec, 7), radius_m=base.radius_m)
    assert abs(hidden.fsr_contact_offset_m[0] - base.fsr_contact_offset_m[0]) > 0.004   # far off the file's
    for i in range(5):
        record_excitation(tmp_path / f"r{i}.mcap", hidden, 7000 + i, calibration_for(calibration, base, hidden),
                          CameraTruth(0.03), ExcitationSettings(duration_s=8.0))
    recordings, rejected = load_recordings(sorted(tmp_path.glob("*.mcap")), base.drop_distance_m)
    assert len(recordings) == 5 and not rejected
    result = Identification(recordings, base, progress=None).fit()
    assert result.consistent, (result.cost, result.expected_cost, result.expected_cost_sd)
    thumb = hidden.roll_arm[0] / base.roll_arm[0]   # (R1) knows the arms relative to the thumb's
    truth = {**{f"fsr_contact_offset_{f}": hidden.fsr_contact_offset_m[i]
                for i, f in enumerate(("thumb", "index", "middle"))},
             "roll_arm_index": hidden.roll_arm[1] / thumb, "roll_arm_middle": hidden.roll_arm[2] / thumb}
    for name, value in truth.items():
        estimate = result.estimate(name)
        assert estimate.identifiable and estimate.contains(value), (name, value, estimate)
        tolerance = 0.0002 if name.startswith("fsr_contact_offset") else 0.01 * value
        assert abs(estimate.value - value) < tolerance, (name, value, estimate.value)
