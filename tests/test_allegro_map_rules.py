"""allegro_map.py beyond the published rows: rule arithmetic, floors and limits, YAML loading and its errors."""

import math
import os

import numpy as np
import pytest

from synteleop.allegro_map import AllegroLimits, AllegroMap, JointRule, allegro_limits_from_model, load_map_rules
from synteleop.config import ConfigError
from synteleop.joints import JOINT_INDEX
from synteleop.robot import ALLEGRO_JOINT_NAMES

WIDE = AllegroLimits(np.full(16, -10.0), np.full(16, 10.0))


def constant_rules(**overrides):
    """Every joint a constant 0 except the given rules."""
    rules = {name: JointRule(None, 0.0, 0.0) for name in ALLEGRO_JOINT_NAMES}
    rules.update(overrides)
    return rules


def human(**angles):
    q = np.zeros(20)
    for name, value in angles.items():
        q[JOINT_INDEX[name]] = value
    return q


# AllegroLimits --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("lower_n, upper_n", [(15, 16), (16, 17), (16, 15), (17, 16)])
def test_limits_need_sixteen_entries_each(lower_n, upper_n):
    with pytest.raises(ValueError, match="^limits must have 16 entries each$"):
        AllegroLimits(np.zeros(lower_n), np.ones(upper_n))


def test_limits_accept_equal_bounds_and_reject_crossed_ones():
    AllegroLimits(np.full(16, 0.5), np.full(16, 0.5))  # a locked joint is allowed
    lower = np.zeros(16)
    upper = np.ones(16)
    upper[7] = -0.1
    with pytest.raises(ValueError, match="^every lower limit must be <= its upper limit$"):
        AllegroLimits(lower, upper)


# AllegroMap -----------------------------------------------------------------------------------------------


def test_missing_and_unknown_joints_are_named():
    rules = constant_rules()
    del rules["joint_3"]
    with pytest.raises(ValueError) as exc:
        AllegroMap(rules, WIDE)
    assert str(exc.value) == "map must cover exactly joint_0..joint_15 (missing ['joint_3'], unknown [])"
    with pytest.raises(ValueError) as exc:
        AllegroMap({**constant_rules(), "joint_16": JointRule(None, 0.0, 0.0)}, WIDE)
    assert str(exc.value) == "map must cover exactly joint_0..joint_15 (missing [], unknown ['joint_16'])"


def test_unknown_human_joint_is_named_with_the_valid_ones():
    with pytest.raises(ValueError) as exc:
        AllegroMap(constant_rules(joint_5=JointRule("middle_knuckle", 1.0, 0.0)), WIDE)
    message = str(exc.value)
    assert message.startswith("joint_5: unknown human joint 'middle_knuckle'; use one of (")
    assert "'thumb_cmc_rotation'" in message and "'little_abduction'" in message


def test_rules_are_kept_in_joint_order_whatever_the_input_order():
    rules = dict(reversed(list(constant_rules(joint_2=JointRule("index_pip", 2.0, 0.1)).items())))
    m = AllegroMap(rules, WIDE)
    assert tuple(m.rules) == ALLEGRO_JOINT_NAMES
    assert m.rules["joint_2"] == JointRule("index_pip", 2.0, 0.1)
    assert m.limits is WIDE


def test_gain_and_offset_and_floor_arithmetic():
    m = AllegroMap(
        constant_rules(
            joint_1=JointRule("index_mcp", 1.5, 0.25),
            joint_6=JointRule("middle_pip", -2.0, 0.5, floor=-0.3),
            joint_9=JointRule("ring_mcp", 0.5, -1.0),
        ),
        WIDE,
    )
    q = human(index_mcp=0.4, middle_pip=0.1, ring_mcp=3.0)
    out = m(q)
    assert out[1] == pytest.approx(1.5 * 0.4 + 0.25, abs=1e-15)
    assert out[6] == pytest.approx(-2.0 * 0.1 + 0.5, abs=1e-15)
    assert out[9] == pytest.approx(0.5 * 3.0 - 1.0, abs=1e-15)
    # Below the floor: the floor.
    assert m(human(middle_pip=1.0))[6] == -0.3
    np.testing.assert_array_equal(m.unclamped(q), out)


def test_a_weighted_rule_reads_the_weighted_sum_of_the_angles_and_the_others_their_source():
    weights = {"thumb_cmc_abduction": 0.5, "index_mcp": 0.25, "ring_pip": -1.0}
    m = AllegroMap(
        constant_rules(
            joint_13=JointRule("thumb_cmc_abduction", 2.0, 0.1, floor=0.0, ceiling=1.0, weights=weights),
            joint_1=JointRule("index_mcp", 1.5, 0.25),
        ),
        WIDE,
    )
    q = human(thumb_cmc_abduction=0.4, index_mcp=0.8, ring_pip=0.1)
    out = m(q)
    assert out[13] == pytest.approx(2.0 * (0.5 * 0.4 + 0.25 * 0.8 - 0.1) + 0.1, abs=1e-15)
    assert out[1] == pytest.approx(1.5 * 0.8 + 0.25, abs=1e-15)
    assert m(human(thumb_cmc_abduction=3.0))[13] == 1.0  # the ceiling
    batch = np.stack([q, human(ring_pip=1.0)])
    np.testing.assert_array_equal(m(batch)[0], out)
    assert m(batch)[1, 13] == 0.0  # the floor
    with pytest.raises(ValueError, match="'wrist'"):
        AllegroMap(constant_rules(joint_13=JointRule("thumb_ip", 1.0, 0.0, weights={"wrist": 1.0})), WIDE)
    with pytest.raises(ValueError, match="weights need the source"):
        AllegroMap(constant_rules(joint_13=JointRule(None, 1.0, 0.0, weights={"thumb_ip": 1.0})), WIDE)


def test_a_constant_rule_ignores_its_gain_and_every_human_angle():
    m = AllegroMap(constant_rules(joint_4=JointRule(None, 5.0, 0.2)), WIDE)
    for q in (np.zeros(20), np.full(20, 1.0), np.linspace(-2, 2, 20)):
        assert m(q)[4] == 0.2
        assert m.unclamped(q)[4] == 0.2


def test_unclamped_keeps_values_beyond_the_limits_and_applies_the_floor():
    limits = AllegroLimits(np.full(16, -0.5), np.full(16, 0.5))
    m = AllegroMap(
        constant_rules(joint_1=JointRule("index_mcp", 2.0, 0.25), joint_14=JointRule("thumb_mcp", 2.4, 0.0, floor=0.0)),
        limits,
    )
    q = human(index_mcp=1.0, thumb_mcp=-1.0)
    assert m.unclamped(q)[1] == 2.25
    assert m.unclamped(q)[14] == 0.0
    assert m(q)[1] == 0.5
    assert m.unclamped(human(index_mcp=-1.0))[1] == -1.75
    assert m(human(index_mcp=-1.0))[1] == -0.5


def test_the_floor_and_the_lower_limit_both_bound_from_below():
    lower = np.full(16, -1.0)
    lower[3] = 0.2
    limits = AllegroLimits(lower, np.full(16, 1.0))
    m = AllegroMap(
        constant_rules(
            joint_2=JointRule("index_pip", 1.0, 0.0, floor=0.3), joint_3=JointRule("index_dip", 1.0, 0.0, floor=-0.5)
        ),
        limits,
    )
    out = m(human(index_pip=-0.9, index_dip=-0.9))
    assert out[2] == 0.3  # the floor, above the limit
    assert out[3] == 0.2  # the limit, above the floor
    out = m(human(index_pip=2.0, index_dip=2.0))
    assert out[2] == 1.0 and out[3] == 1.0


def test_a_floor_at_the_upper_limit_is_allowed_above_it_is_named():
    limits = AllegroLimits(np.zeros(16), np.full(16, 1.0))
    m = AllegroMap(constant_rules(joint_8=JointRule("ring_mcp", 1.0, 0.0, floor=1.0)), limits)
    assert m(human(ring_mcp=-3.0))[8] == 1.0
    with pytest.raises(ValueError) as exc:
        AllegroMap(
            constant_rules(
                joint_2=JointRule("index_pip", 1.0, 0.0, floor=1.0),  # at the limit: fine, not listed
                joint_8=JointRule("ring_mcp", 1.0, 0.0, floor=1.5),
                joint_13=JointRule(None, 0.0, 0.0, floor=2.0),
            ),
            limits,
        )
    assert str(exc.value) == "floor above the ceiling or the upper limit for ['joint_8', 'joint_13']"


def test_batches_of_any_leading_shape():
    m = AllegroMap(load_map_rules(), WIDE)
    rng = np.random.default_rng(5)
    q = rng.normal(0, 1, (2, 3, 20))
    out = m(q)
    assert out.shape == (2, 3, 16)
    for i in range(2):
        for j in range(3):
            np.testing.assert_array_equal(out[i, j], m(q[i, j]))
            np.testing.assert_array_equal(m.unclamped(q)[i, j], m.unclamped(q[i, j]))


def test_from_yaml_reads_the_given_file_with_the_given_limits(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("joints:\n" + "".join(f"  joint_{i}: {{source: null, offset: {i / 10}}}\n" for i in range(16)))
    limits = AllegroLimits(np.zeros(16), np.full(16, 1.2))
    m = AllegroMap.from_yaml(path, limits)
    assert m.limits is limits
    np.testing.assert_allclose(m(np.zeros(20)), np.minimum(np.arange(16) / 10, 1.2), rtol=0, atol=1e-15)
    # None: the packaged published map.
    assert AllegroMap.from_yaml(None, WIDE).rules == AllegroMap(load_map_rules(), WIDE).rules


# load_map_rules ---------------------------------------------------------------------------------------------


def test_defaults_of_a_rule_entry(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("joints:\n  joint_0: {source: index_mcp}\n  joint_1: {gain: 2.0}\n  joint_2: {floor: 0.5}\n")
    rules = load_map_rules(path)
    assert rules["joint_0"] == JointRule("index_mcp", 1.0, 0.0, -math.inf)
    assert rules["joint_1"] == JointRule(None, 2.0, 0.0, -math.inf)
    assert rules["joint_2"] == JointRule(None, 1.0, 0.0, 0.5)
    assert all(type(v) is float for r in rules.values() for v in (r.gain, r.offset, r.floor))


def test_numbers_written_as_ints_or_strings_become_floats(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("joints:\n  joint_0: {source: null, gain: 2, offset: '0.5', floor: -1}\n")
    rule = load_map_rules(path)["joint_0"]
    assert (rule.gain, rule.offset, rule.floor) == (2.0, 0.5, -1.0)
    assert all(type(v) is float for v in (rule.gain, rule.offset, rule.floor))


def test_the_packaged_default_is_the_published_table():
    rules = load_map_rules()
    assert rules == load_map_rules(None)
    assert rules["joint_0"] == JointRule(None, 0.0, math.pi / 10)
    assert rules["joint_8"] == JointRule(None, 0.0, -math.pi / 10)
    assert rules["joint_12"] == JointRule("thumb_cmc_abduction", 2.4, -0.35, 0.0)
    assert rules["joint_14"] == JointRule("thumb_mcp", 2.4, 0.0, 0.0)
    assert rules["joint_13"] == JointRule("thumb_cmc_rotation", 1.0, 0.0)
    assert tuple(rules) == ALLEGRO_JOINT_NAMES


def test_a_file_in_the_working_directory_wins_over_a_packaged_map_of_that_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "allegro_map_dip_coupled.yaml").write_text("joints:\n  joint_0: {source: null, offset: 0.125}\n")
    rules = load_map_rules("allegro_map_dip_coupled.yaml")
    assert rules == {"joint_0": JointRule(None, 1.0, 0.125)}
    # A bare name not found as a file is the packaged map of that name.
    packaged = load_map_rules("allegro_map.yaml")
    assert packaged == load_map_rules(None)


def test_a_missing_path_with_folders_is_not_looked_up_in_the_package(tmp_path):
    for path in (tmp_path / "allegro_map.yaml", str(tmp_path / "allegro_map.yaml")):
        with pytest.raises(ConfigError, match=f"^{tmp_path}/allegro_map.yaml: no such config file$"):
            load_map_rules(path)
    with pytest.raises(ConfigError, match="no packaged config 'allegro_map_typo.yaml'"):
        load_map_rules("allegro_map_typo.yaml")


@pytest.mark.parametrize(
    "text, message",
    [
        ("joints: [1, 2\n", "not valid YAML: while parsing a flow sequence"),
        ("- 1\n- 2\n", "AllegroMapConfig: YAML root was a <class 'list'> but should have been a dict"),
        ("joints: {}\nextra: 1\n", "AllegroMapConfig: The fields ['extra'] were unknown to the schema"),
        ("joints: [1]\n", "AllegroMapConfig: 'list' object has no attribute 'items'"),
        ("joints:\n  joint_0: 0.5\n", "AllegroMapConfig: 0.5 where a mapping was expected"),
        ("joints:\n  joint_0: {gian: 1, ofset: 2, gain: 1}\n", "AllegroMapConfig: The fields ['gian', 'ofset'] were"),
        ("joints:\n  joint_1: {gain: abc}\n", "AllegroMapConfig: could not convert string to float: 'abc'"),
        ("joints:\n  joint_2: {offset: [1]}\n", "AllegroMapConfig: Expected a <class 'float'> value for 'offset'"),
        ("joints:\n  joint_3: {floor: {a: 1}}\n", "AllegroMapConfig: Expected a <class 'float'> value for 'floor'"),
        ("joints:\n  joint_3: {floor: null}\n", "AllegroMapConfig: Expected a <class 'float'> value for 'floor'"),
        ("joints:\n  joint_0: {source: 3}\n", "AllegroMapConfig: Expected a <class 'str'> value for 'source'"),
    ],
)
def test_bad_files_are_errors_that_name_the_file(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_map_rules(path)
    assert str(exc.value).startswith(f"{path}: {message}"), str(exc.value)


# allegro_limits_from_model -------------------------------------------------------------------------------


def test_limits_from_an_explicit_models_dir_override_the_environment(drake_models_dir, monkeypatch):
    expected = allegro_limits_from_model(str(drake_models_dir))
    monkeypatch.setenv("SYNTELEOP_DRAKE_MODELS", os.path.join(str(drake_models_dir), "no-such-folder"))
    limits = allegro_limits_from_model(str(drake_models_dir))
    np.testing.assert_array_equal(limits.lower, expected.lower)
    np.testing.assert_array_equal(limits.upper, expected.upper)
    assert limits.lower[12] == pytest.approx(0.263)  # joint_12, the thumb rotation, by name
    assert np.all(limits.lower < limits.upper)


def test_a_ceiling_caps_a_rule_below_its_limit_and_must_stay_above_its_floor():
    limits = AllegroLimits(np.zeros(16), np.full(16, 1.0))
    m = AllegroMap(constant_rules(joint_12=JointRule("thumb_cmc_abduction", 4.0, -1.0, ceiling=0.6)), limits)
    assert m(human(thumb_cmc_abduction=0.3))[12] == pytest.approx(0.2)
    assert m(human(thumb_cmc_abduction=0.9))[12] == pytest.approx(0.6)
    assert m.unclamped(human(thumb_cmc_abduction=0.9))[12] == pytest.approx(0.6)
    with pytest.raises(ValueError, match=r"floor above the ceiling or the upper limit for \['joint_12'\]"):
        AllegroMap(constant_rules(joint_12=JointRule("thumb_cmc_abduction", 1.0, 0.0, floor=0.5, ceiling=0.4)), limits)
