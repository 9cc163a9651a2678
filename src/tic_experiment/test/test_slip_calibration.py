"""Plain pytest: the Fig. 4 slip calibration (boundary search, normalisation, labels, files)."""

import math

import numpy as np
import pytest

from tic_experiment import slip_calibration as sc
from tic_hand_driver.hand_model import PRESETS, HandModel
from tic_objects.objects import load_object

slip_law = pytest.importorskip("tic_reactive.slip_law")
calibration = pytest.importorskip("tic_reactive.calibration")
GraspClass = slip_law.GraspClass


def test_best_boundary_separates_and_centres_in_the_gap():
    values = np.array([1.0, 2.0, 3.0, 6.0, 7.0])
    low = np.array([True, True, True, False, False])
    boundary, errors = sc.best_boundary(values, low)
    assert errors == 0 and boundary == pytest.approx(4.5)


def test_best_boundary_minimises_errors_when_classes_overlap():
    values = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    low = np.array([True, True, False, True, False, False])    # one high sample among the lows
    boundary, errors = sc.best_boundary(values, low)
    assert errors == 1
    assert 2.0 < boundary < 5.0
    brute = min(sum((v < b) != lo for v, lo in zip(values, low, strict=True))
                for b in np.linspace(0, 7, 701))
    assert errors == brute


def test_log_log_fit_is_exact_for_matching_ratio():
    """If the held/slip force-norm ratio equals the paper's sqrt(ln 0.3 / ln 0.7), (L1) must give
    exactly 0.3 and 0.7: an independent check of the normalisation fit."""
    ratio = sc.ThresholdFit.paper_boundary_ratio()
    assert ratio == pytest.approx(math.sqrt(math.log(0.3) / math.log(0.7)))
    # slip boundary at 2 (between 1 and 3), held boundary at 2 * ratio (between two samples around it)
    gap = 0.1
    samples = [sc.CalibrationSample(np.zeros(3), np.full(3, n / math.sqrt(3.0)), 0.0, None, label) for n, label in (
        (1.0, GraspClass.SLIPPED), (3.0, GraspClass.NOT_FIRMLY_HELD),
        (2 * ratio - gap, GraspClass.NOT_FIRMLY_HELD), (2 * ratio + gap, GraspClass.FIRMLY_HELD))]
    fit = sc.fit_thresholds(samples)
    assert fit.slip_boundary_n == pytest.approx(2.0) and fit.held_boundary_n == pytest.approx(2 * ratio)
    assert fit.firmly_held_below == pytest.approx(0.3, abs=1e-12)
    assert fit.slipped_above == pytest.approx(0.7, abs=1e-12)
    assert fit.force_scale_n == pytest.approx(2.0 / math.sqrt(-math.log(0.7)))


def test_mismatched_ratio_moves_both_thresholds_symmetrically_in_log_log():
    """A narrower band than the paper's: neither threshold is forced to the paper's value."""
    samples = [sc.CalibrationSample(np.zeros(3), np.full(3, n / math.sqrt(3.0)), 0.0, None, label) for n, label in (
        (1.0, GraspClass.SLIPPED), (2.2, GraspClass.NOT_FIRMLY_HELD), (2.5, GraspClass.NOT_FIRMLY_HELD),
        (2.7, GraspClass.FIRMLY_HELD), (3.0, GraspClass.FIRMLY_HELD))]
    fit = sc.fit_thresholds(samples)
    assert fit.held_errors == fit.slip_errors == 0
    assert fit.boundary_ratio == pytest.approx(2.6 / 1.6)
    assert fit.firmly_held_below > 0.3 and fit.slipped_above < 0.7
    lift = math.log(-math.log(fit.firmly_held_below)) - math.log(-math.log(0.3))
    drop = math.log(-math.log(fit.slipped_above)) - math.log(-math.log(0.7))
    assert lift == pytest.approx(-drop)


def test_missing_class_is_a_clear_error():
    samples = [sc.CalibrationSample(np.zeros(3), np.full(3, 3.0), 0.0, None, GraspClass.FIRMLY_HELD)] * 3
    with pytest.raises(ValueError, match="no calibration sample was labelled"):
        sc.fit_thresholds(samples)


def test_labels_follow_what_happened_in_the_simulator():
    model = HandModel(PRESETS["cup"], seed=0)
    lower, upper = model.grasp_bounds
    held = sc.take_sample(model, lower + 0.35, procedure=sc.Procedure.STATIC)
    creeping = sc.take_sample(model, lower + 0.17, procedure=sc.Procedure.STATIC)
    falling = sc.take_sample(model, lower + 0.02, procedure=sc.Procedure.STATIC)
    assert held.label is GraspClass.FIRMLY_HELD and held.slip_m <= 1e-3 and held.drop_time_s is None
    assert creeping.label is GraspClass.NOT_FIRMLY_HELD and creeping.slip_m > 1e-3
    assert creeping.drop_time_s is None or creeping.drop_time_s > 2.0
    assert falling.label is GraspClass.SLIPPED and falling.drop_time_s < 2.0
    # the sampled forces are the measured ones and order the classes
    assert held.force_norm > creeping.force_norm > falling.force_norm


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_calibration_on_the_model_finds_ordered_thresholds(name):
    samples = sc.collect_samples(load_object(name), n_samples=50, seed=0)
    fit = sc.fit_thresholds(samples)
    assert all(n > 0 for n in fit.counts.values())
    assert 0.0 < fit.firmly_held_below < fit.slipped_above < 1.0
    # Fewer than half of the samples lose a contact off its FSR (a random command can turn the object up
    # to 100 deg; fsr_model A1); on the rest the force norm separates the classes with at most a third
    # misclassified (the reading also depends on where the contact sits and on the FSR's hysteresis).
    readable = [s for s in samples if not s.sensor_blind]
    assert fit.unread == len(samples) - len(readable) < 0.5 * len(samples)
    assert fit.held_errors + fit.slip_errors <= 0.35 * len(readable)
    # every sample's outcome agrees with its label definition
    for s in samples:
        if s.label is GraspClass.SLIPPED:
            assert s.drop_time_s is not None and s.drop_time_s <= 2.0
        elif s.label is GraspClass.FIRMLY_HELD:
            assert s.slip_m <= 1e-3
        else:
            assert s.slip_m > 1e-3
    # the written thresholds classify the samples through the reactive package's own law
    cal = sc.to_slip_calibration(fit, name, "test")
    predicted = [slip_law.classify(slip_law.slipping_coefficient(s.force, cal.force_scale), cal) for s in readable]
    agreement = np.mean([p == s.label for p, s in zip(predicted, readable, strict=True)])
    assert agreement >= 0.65


def test_command_writes_loadable_yaml_and_png(tmp_path, capsys):
    assert sc.main(["--object", "cup", "--samples", "40", "--seed", "0", "--out-dir", str(tmp_path)]) == 0
    cal = calibration.SlipCalibration.load(tmp_path / "slip_calibration_cup.yaml")
    assert cal.object_name == "cup" and "40 samples, seed 0" in cal.source
    assert 0.0 < cal.firmly_held_below < cal.slipped_above < 1.0
    png = (tmp_path / "slip_calibration_cup.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    out = capsys.readouterr().out
    assert "paper 0.3" in out and "paper 0.7" in out


def test_command_rejects_too_few_samples(tmp_path, capsys):
    assert sc.main(["--object", "cup", "--samples", "2", "--out-dir", str(tmp_path)]) == 2
    assert "at least 3" in capsys.readouterr().err


def test_motion_procedure_samples_the_force_while_the_object_is_free():
    """The paper's "random motor commands": nobody holds the object while the hand moves, so an opening
    command drops it during the motion (SLIPPED at once), and an unequal command that turns the object
    is sampled under that load: the sample differs from the supported settle's."""
    model = HandModel(PRESETS["cup"], seed=0)
    lower, upper = model.grasp_bounds
    falling = sc.take_sample(model, lower - 0.05, procedure=sc.Procedure.MOTION)
    assert falling.label is GraspClass.SLIPPED and falling.drop_time_s == 0.0
    supported = sc.take_sample(model, lower - 0.05, procedure=sc.Procedure.STATIC)
    assert supported.drop_time_s is None or supported.drop_time_s > 0.0   # held until the release
    turning = lower + np.array([0.30, 0.10, 0.10])
    moving, settled = (sc.take_sample(model, turning, procedure=p) for p in (sc.Procedure.MOTION, sc.Procedure.STATIC))
    assert not np.allclose(moving.force, settled.force, rtol=0.02)
    # The default procedure is the motion one (the paper's words).
    assert sc.take_sample.__defaults__[-1] is sc.Procedure.MOTION


def test_samples_whose_fsr_read_nothing_are_left_out_and_counted():
    """A contact that walked off its FSR's active area reads 0 N under a firm grip (fsr_model A1): such a
    sample carries no force to label, so it must not drag the class boundaries (here it would put a
    firmly held sample at |f| = 2.5 N, below the not-firmly-held ones)."""
    def sample(force, label, blind=False):
        return sc.CalibrationSample(np.zeros(3), np.asarray(force, dtype=float), 0.0, None, label, blind)

    spread = [sample(np.full(3, n / math.sqrt(3.0)), label) for n, label in (
        (1.0, GraspClass.SLIPPED), (2.2, GraspClass.NOT_FIRMLY_HELD), (2.5, GraspClass.NOT_FIRMLY_HELD),
        (2.7, GraspClass.FIRMLY_HELD), (3.0, GraspClass.FIRMLY_HELD))]
    unread = sample([2.5, 0.0, 0.0], GraspClass.FIRMLY_HELD, blind=True)
    with_unread, without = sc.fit_thresholds(spread + [unread]), sc.fit_thresholds(spread)
    assert with_unread.unread == 1 and without.unread == 0
    assert with_unread.held_boundary_n == without.held_boundary_n
    assert with_unread.counts == without.counts


def test_take_sample_marks_a_pressing_finger_whose_fsr_reads_nothing():
    """On the model: a command that turns the cup far walks the contacts past their sensors' edges (blind); the
    registered grasp does not; an open hand reads nothing without being blind (its fingers do not press)."""
    model = HandModel(PRESETS["cup"])
    lower, upper = model.grasp_bounds
    far = sc.take_sample(model, np.array([upper[0], lower[1] + 0.1, lower[2] + 0.1]),   # turns it ~100 deg
                         procedure=sc.Procedure.STATIC)
    held = sc.take_sample(model, model.hold_stroke, procedure=sc.Procedure.STATIC)
    open_hand = sc.take_sample(model, np.zeros(3), procedure=sc.Procedure.STATIC)
    assert far.sensor_blind and not held.sensor_blind and not open_hand.sensor_blind
    assert open_hand.label is GraspClass.SLIPPED and open_hand.force_norm == 0.0


def test_all_samples_blind_says_why_in_the_error():
    """A sensing width so small that every grip presses beside the film: the error names the left-out samples
    and the constant, not only the empty classes."""
    blind = [sc.CalibrationSample(np.zeros(3), np.full(3, 3.0), 0.0, None, GraspClass.FIRMLY_HELD, True)] * 4
    with pytest.raises(ValueError, match=r"all 4 calibration samples were left out.*fsr_active_width_m"):
        sc.fit_thresholds(blind)
    readable = sc.CalibrationSample(np.zeros(3), np.full(3, 3.0), 0.0, None, GraspClass.FIRMLY_HELD, False)
    with pytest.raises(ValueError, match=r"4 of 5 samples were left out .*fsr_active_width_m"):
        sc.fit_thresholds(blind + [readable])
