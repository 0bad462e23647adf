"""The calibrated map: the per-joint fit, the canonical human postures, the shipped YAML."""

import numpy as np
import pytest

from synteleop.allegro_map import NAMED_MAPS, load_map_rules
from synteleop.config import load_config, packaged
from synteleop.map_calibration import GRASPS, CalibrationConfig, canonical_human, fit_map, fit_rule


def test_fit_rule_recovers_an_exact_line_and_reports_its_error():
    human = np.zeros((5, 20))
    human[:, 4] = [0.0, 0.5, 1.0, 1.5, 2.0]  # index_mcp
    rule, rms = fit_rule("index_mcp", human, 0.8 * human[:, 4] - 0.1, 0.0)
    assert (rule.source, rule.gain, rule.offset) == ("index_mcp", pytest.approx(0.8), pytest.approx(-0.1))
    assert rms == pytest.approx(0.0, abs=1e-12)
    noisy = 0.8 * human[:, 4] - 0.1 + np.array([0.1, -0.1, 0.1, -0.1, 0.0])
    assert fit_rule("index_mcp", human, noisy, 0.0)[1] > 0.05


def test_a_constant_joint_stays_constant():
    rule, rms = fit_rule(None, np.zeros((5, 20)), np.arange(5.0), 0.314)
    assert (rule.source, rule.gain, rule.offset, rms) == (None, 0.0, 0.314, 0.0)


def test_canonical_human_postures_are_medians_of_the_nearest_recorded_ends():
    rng = np.random.default_rng(0)
    moves = rng.normal(size=(40, 3, 20))
    proto = moves[7, -1] + 1e-6
    out = canonical_human(moves, {g: proto for g in GRASPS[1:]}, nearest=1)
    assert np.array_equal(out["power"], moves[7, -1])
    assert np.array_equal(out["open"], np.median(moves[:, 0], axis=0))


def test_fit_map_keeps_the_published_sources():
    config = load_config(CalibrationConfig, packaged("map_calibration.yaml"))
    published = load_map_rules("published")
    human = {g: np.linspace(0.1, 1.0, 20) * (i + 1) for i, g in enumerate(GRASPS)}
    fitted = fit_map(human, config.allegro_postures(), published)
    assert {n: r.source for n, (r, _) in fitted.items()} == {n: r.source for n, r in published.items()}


def test_the_shipped_calibrated_map_loads_by_name_and_differs_from_the_published():
    calibrated, published = load_map_rules("calibrated"), load_map_rules("published")
    assert set(NAMED_MAPS) == {"published", "calibrated"}
    assert calibrated.keys() == published.keys()
    assert any(calibrated[n].gain != published[n].gain for n in calibrated)
