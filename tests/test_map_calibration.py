"""The calibrated map: the per-joint fit, the canonical human postures, the shipped YAML."""

import numpy as np
import pytest

from synteleop.allegro_map import NAMED_MAPS, SYNERGY_COUNTS, load_map_rules, per_synergy_file
from synteleop.config import load_config, packaged
from synteleop.joints import HUMAN_JOINT_NAMES, JOINT_INDEX
from synteleop.map_calibration import GRASPS, CalibrationConfig, canonical_human, closing_share, fit_map, fit_rule


def test_fit_rule_recovers_an_exact_line_and_reports_its_error():
    human = np.zeros((5, 20))
    human[:, 4] = [0.0, 0.5, 1.0, 1.5, 2.0]  # index_mcp
    rule, rms = fit_rule("index_mcp", human, 0.8 * human[:, 4] - 0.1, 0.0)
    assert (rule.source, rule.gain, rule.offset) == ("index_mcp", pytest.approx(0.8), pytest.approx(-0.1))
    assert rms == pytest.approx(0.0, abs=1e-12)
    assert rule.ceiling == pytest.approx(1.5)  # the most closed paired value: 0.8 * 2.0 - 0.1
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


def test_fit_map_keeps_reliable_published_sources_and_replaces_unreliable_ones():
    config = load_config(CalibrationConfig, packaged("map_calibration.yaml"))
    published = load_map_rules("published")
    human = {g: np.linspace(0.1, 1.0, 20) * (i + 1) for i, g in enumerate(GRASPS)}
    reliable = dict.fromkeys(HUMAN_JOINT_NAMES, 1.0)
    fitted = fit_map(human, config.allegro_postures(), published, reliable, 0.85)
    assert {n: r.source for n, (r, _) in fitted.items()} == {n: r.source for n, r in published.items()}
    unreliable = {**reliable, "thumb_ip": 0.31, "thumb_mcp": 0.74}
    fitted = fit_map(human, config.allegro_postures(), published, unreliable, 0.85)
    assert fitted["joint_15"][0].source in ("thumb_cmc_rotation", "thumb_cmc_abduction")
    assert fitted["joint_14"][0].source in ("thumb_cmc_rotation", "thumb_cmc_abduction")
    assert fitted["joint_2"][0].source == "index_pip"
    with pytest.raises(ValueError, match="no glove channel"):
        fit_map(human, config.allegro_postures(), published, {**unreliable, "thumb_cmc_rotation": 0.0,
                                                              "thumb_cmc_abduction": 0.0}, 0.85)  # fmt: skip


def test_a_fitted_joint_is_not_carried_past_the_most_closed_paired_posture():
    """Beyond the fit data (a human closing further than any calibrated grasp) the line holds at the most
    closed Allegro value of the pairs; below it the line is unchanged."""
    from synteleop.allegro_map import AllegroLimits, AllegroMap

    human = np.zeros((5, 20))
    human[:, JOINT_INDEX["index_dip"]] = [0.0, 0.1, 0.2, 0.3, 0.4]
    rule, _ = fit_rule("index_dip", human, 3.0 * human[:, JOINT_INDEX["index_dip"]], 0.0)
    rules = {**load_map_rules("published"), "joint_3": rule}
    m = AllegroMap(rules, AllegroLimits(np.full(16, -2.0), np.full(16, 2.0)))
    h = np.zeros(20)
    for dip, want in ((0.2, 0.6), (0.4, 1.2), (0.6, 1.2)):
        h[JOINT_INDEX["index_dip"]] = dip
        assert m(h)[3] == pytest.approx(want), dip


def test_the_shipped_maps_hold_each_calibrated_finger_joint_at_the_most_closed_paired_posture():
    """Every map built on the calibrated fingers (calibrated, sequenced, coupled and their k-synergy refits):
    each finger flexion joint's ceiling is its largest value over the five canonical Allegro postures."""
    config = load_config(CalibrationConfig, packaged("map_calibration.yaml"))
    most_closed = np.max([config.allegro_postures()[g] for g in GRASPS], axis=0)
    maps = [NAMED_MAPS[n] for n in ("calibrated", "sequenced", "coupled")]
    maps += [per_synergy_file(NAMED_MAPS[n], k) for n in ("sequenced", "coupled") for k in SYNERGY_COUNTS]
    for name in maps:
        rules = load_map_rules(name)
        for j in (1, 2, 3, 5, 6, 7, 9, 10, 11):
            assert rules[f"joint_{j}"].ceiling == most_closed[j], (name, j)
    assert most_closed[[1, 2, 3]].tolist() == [1.4, 1.5, 1.19]  # lateral's MCP and PIP, power's DIP


def test_closing_share_counts_movements_that_end_more_flexed():
    moves = np.zeros((4, 2, 20))
    moves[:3, 1, 0] = 0.1  # 3 of 4 movements close joint 0
    share = closing_share(moves)
    assert share[HUMAN_JOINT_NAMES[0]] == 0.75 and share[HUMAN_JOINT_NAMES[1]] == 0.0


def test_the_shipped_calibrated_map_loads_by_name_and_differs_from_the_published():
    calibrated, published = load_map_rules("calibrated"), load_map_rules("published")
    assert set(NAMED_MAPS) == {"published", "calibrated", "sequenced", "coupled"}
    assert calibrated.keys() == published.keys()
    assert any(calibrated[n].gain != published[n].gain for n in calibrated)


def test_the_sequenced_thumb_tucks_in_the_first_half_and_turns_in_over_the_second():
    from synteleop.allegro_map import AllegroLimits, AllegroMap, load_map_rules
    from synteleop.map_calibration import sequenced_thumb
    from synteleop.robot import ALLEGRO_THUMB_JOINTS

    tuck = {"joint_12": 0.263, "joint_13": 1.16, "joint_14": 0.96, "joint_15": 1.7}
    opposed = {**tuck, "joint_12": 0.92}
    rules = sequenced_thumb("thumb_cmc_abduction", 0.15, 0.39, {"joint_12": 0.263}, tuck, opposed)
    limits = AllegroLimits(np.full(16, -2.0), np.full(16, 2.0))
    m = AllegroMap({**load_map_rules("calibrated"), **rules}, limits)
    abd = JOINT_INDEX["thumb_cmc_abduction"]

    def thumb(a):
        h = np.zeros(20)
        h[abd] = a
        return m(h)[12:]

    np.testing.assert_allclose(thumb(0.15), [0.263, 0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(thumb(0.27), [0.263, 1.16, 0.96, 1.7], atol=1e-12)  # tucked, not yet turned
    np.testing.assert_allclose(thumb(0.33), [0.5915, 1.16, 0.96, 1.7], atol=1e-12)  # half-way turned in
    np.testing.assert_allclose(thumb(0.6), [0.92, 1.16, 0.96, 1.7], atol=1e-12)  # held beyond the grasp value
    assert set(rules) == set(ALLEGRO_THUMB_JOINTS)
    with pytest.raises(ValueError, match="joint_12: a thumb joint moves in one stage only"):
        sequenced_thumb("thumb_cmc_abduction", 0.15, 0.39, {"joint_12": 0.263}, {**tuck, "joint_12": 0.3}, opposed)


def test_the_shipped_sequenced_map_keeps_the_calibrated_fingers_and_loads_by_name():
    from synteleop.allegro_map import load_map_rules

    sequenced, calibrated = load_map_rules("sequenced"), load_map_rules("calibrated")
    assert all(sequenced[f"joint_{j}"] == calibrated[f"joint_{j}"] for j in range(12))
    assert all(sequenced[f"joint_{j}"].ceiling < 2.0 for j in range(12, 16))


def test_calibrate_map_regenerates_both_shipped_maps(tmp_path, capsys):
    """`synteleop calibrate-map` into copies of the shipped maps: the calibrated copy is kept (the refit
    agrees within 1e-12 on any CPU) and the sequenced one it writes matches the shipped one."""
    import argparse
    import shutil

    from synteleop.tools import calibrate_map

    from .conftest import require_shared

    require_shared("data/synergies/west_hogan_2024/X_R2G_bySubject.mat")
    calibrated, sequenced = tmp_path / "cal.yaml", tmp_path / "seq.yaml"
    shutil.copy(packaged("allegro_map_calibrated.yaml"), calibrated)
    coupled = tmp_path / "coupled.yaml"
    args = argparse.Namespace(pairs=None, out=str(calibrated), out_sequenced=str(sequenced), out_coupled=str(coupled),
                              plot="")  # fmt: skip
    assert calibrate_map.run(args) == 0
    assert f"kept {calibrated}" in capsys.readouterr().out
    assert calibrated.read_text() == packaged("allegro_map_calibrated.yaml").read_text()
    pairs = [(path, name) for path, name in ((sequenced, "sequenced"), (coupled, "coupled"))]
    pairs += [(per_synergy_file(path, k), per_synergy_file(NAMED_MAPS[name], k)) for path, name in pairs
              for k in SYNERGY_COUNTS]  # fmt: skip
    for written, shipped_name in pairs:
        new, shipped = load_map_rules(written), load_map_rules(shipped_name)
        for name, rule in shipped.items():
            assert new[name].source == rule.source
            assert new[name].weights.keys() == rule.weights.keys()
            for field in ("gain", "offset", "floor", "ceiling"):
                assert getattr(new[name], field) == pytest.approx(getattr(rule, field), rel=1e-9, abs=1e-12), name
            for joint, weight in rule.weights.items():
                assert new[name].weights[joint] == pytest.approx(weight, rel=1e-9, abs=1e-12), (name, joint)


def test_calibrate_map_adds_new_ceilings_to_a_map_whose_fit_it_keeps(tmp_path, capsys):
    """A calibrated map written before the ceilings (same gains and offsets) is rewritten with them, its gains and
    offsets kept as they are: the result is the shipped map, byte for byte."""
    import argparse
    import re

    from synteleop.tools import calibrate_map

    from .conftest import require_shared

    require_shared("data/synergies/west_hogan_2024/X_R2G_bySubject.mat")
    shipped = packaged("allegro_map_calibrated.yaml").read_text()
    old = tmp_path / "cal.yaml"
    old.write_text(re.sub(r", ceiling: [0-9.]+", "", shipped))
    args = argparse.Namespace(pairs=None, out=str(old), out_sequenced=str(tmp_path / "seq.yaml"),
                              out_coupled=str(tmp_path / "coupled.yaml"), plot="")  # fmt: skip
    assert calibrate_map.run(args) == 0
    assert f"wrote {old} (its gains and offsets kept" in capsys.readouterr().out
    assert old.read_text() == shipped


def test_the_coupled_thumb_is_the_2_synergy_refit_of_the_sequenced_thumb_on_the_unprojected_angles(drake_models_dir):
    """The coupled map reads the thumb's channel as 2 synergies rebuild it, so on any posture its thumb is the
    sequenced map's 2-synergy refit applied to the posture projected onto 2 synergies; its fingers are the
    sequenced map's, on the posture itself."""
    from synteleop.allegro_map import AllegroMap, allegro_limits_from_model
    from synteleop.synergies import default_basis
    from synteleop.synthetic_hand import POSTURES

    limits = allegro_limits_from_model()
    coupled = AllegroMap(load_map_rules("coupled"), limits)
    refit = AllegroMap(load_map_rules(per_synergy_file(NAMED_MAPS["sequenced"], 2)), limits)
    sequenced = AllegroMap(load_map_rules("sequenced"), limits)
    project = default_basis().projector(2, "linear").reconstruct
    q = np.stack([POSTURES[p] for p in ("open", "power", "pinch", "fist", "top_close")])
    np.testing.assert_allclose(coupled(q)[:, 12:], refit(project(q))[:, 12:], atol=1e-9)
    np.testing.assert_array_equal(coupled(q)[:, :12], sequenced(q)[:, :12])
    assert coupled(q)[1, 13] > 1.0 > 0.1 > sequenced(project(q))[1, 13]  # a power grasp: opposed, tucked only


def test_the_per_synergy_sequenced_maps_move_only_the_thumb_and_earlier_for_fewer_synergies():
    """The refits for k synergies keep the sequenced map's fingers; their thumb stages lie lower on the
    thumb channel (it arrives compressed through k synergies) and end on the same opposed posture."""
    sequenced = load_map_rules("sequenced")
    for k in SYNERGY_COUNTS:
        refit = load_map_rules(per_synergy_file(NAMED_MAPS["sequenced"], k))
        assert all(refit[f"joint_{j}"] == sequenced[f"joint_{j}"] for j in range(12)), k
        for j in range(12, 16):
            full, ours = sequenced[f"joint_{j}"], refit[f"joint_{j}"]
            assert (ours.floor, ours.ceiling, ours.source) == (full.floor, full.ceiling, full.source), (k, j)
            if full.gain:
                top = (full.ceiling - full.offset) / full.gain  # the channel value where the joint ends its stage
                assert (ours.ceiling - ours.offset) / ours.gain < top, (k, j)
