"""The published Allegro map against hand-computed values, clamping, limits by joint name."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from synteleop.allegro_map import AllegroLimits, AllegroMap, JointRule, allegro_limits_from_model, load_map_rules
from synteleop.joints import JOINT_INDEX
from synteleop.robot import ALLEGRO_JOINT_NAMES

from .conftest import require_shared

SDF = "drake_models/allegro_hand_description/sdf/allegro_hand_description_right.sdf"
WIDE = AllegroLimits(np.full(16, -10.0), np.full(16, 10.0))


def human(**angles):
    q = np.zeros(20)
    for name, value in angles.items():
        q[JOINT_INDEX[name]] = value
    return q


def sdf_limits():
    """Limits straight from the SDF text, by joint name (independent of Drake)."""
    root = ET.parse(require_shared(SDF)).getroot()
    out = {}
    for joint in root.iter("joint"):
        limit = joint.find("axis/limit")
        if limit is not None:
            out[joint.get("name")] = (float(limit.find("lower").text), float(limit.find("upper").text))
    return out


@pytest.fixture(scope="module")
def model_limits(drake_models_dir):
    return allegro_limits_from_model()


def test_limits_are_read_by_joint_name(model_limits):
    expected = sdf_limits()
    for i, name in enumerate(ALLEGRO_JOINT_NAMES):
        assert (model_limits.lower[i], model_limits.upper[i]) == pytest.approx(expected[name])
    # joint_12 (thumb rotation) has the only positive lower limit: a position-order mix-up shows.
    assert model_limits.lower[12] == pytest.approx(0.263)


def test_published_rows_hand_computed_without_clamp():
    m = AllegroMap(load_map_rules(), WIDE)
    q = human(index_mcp=0.5, index_pip=0.7, index_dip=0.3, middle_mcp=0.4, middle_pip=0.6, middle_dip=0.2,
              ring_mcp=1.0, ring_pip=1.2, ring_dip=0.1, thumb_cmc_abduction=0.5, thumb_cmc_rotation=-0.3,
              thumb_mcp=0.2, thumb_ip=0.4, little_mcp=1.4)  # fmt: skip
    out = m(q)
    expected = [math.pi / 10, 0.5, 0.7, 0.3, 0.0, 0.4, 0.6, 0.2, -math.pi / 10, 1.0, 1.2, 0.1,
                2.4 * 0.5 - 0.35, -0.3, 2.4 * 0.2, 0.4]  # fmt: skip
    np.testing.assert_allclose(out, expected, atol=1e-12)


def test_floors_of_the_thumb_rows():
    m = AllegroMap(load_map_rules(), WIDE)
    out = m(human(thumb_cmc_abduction=0.1, thumb_mcp=-0.3))
    assert out[12] == 0.0  # max(2.4 * 0.1 - 0.35, 0)
    assert out[14] == 0.0  # max(2.4 * -0.3, 0)


def test_clamping_to_the_model_limits(model_limits):
    m = AllegroMap(load_map_rules(), model_limits)
    out = m(human(ring_pip=2.5, thumb_cmc_rotation=-0.3, thumb_ip=-0.5, thumb_cmc_abduction=0.1, index_mcp=-1.0))
    assert out[ALLEGRO_JOINT_NAMES.index("joint_10")] == pytest.approx(1.709)
    assert out[13] == pytest.approx(-0.105)
    assert out[15] == pytest.approx(-0.162)
    assert out[12] == pytest.approx(0.263)  # floor 0, then the joint's lower limit
    assert out[1] == pytest.approx(-0.196)
    rng = np.random.default_rng(0)
    many = m(rng.normal(0, 3, (1000, 20)))
    assert np.all(many >= model_limits.lower) and np.all(many <= model_limits.upper)
    np.testing.assert_array_equal(m.unclamped(human(ring_pip=2.5))[10], 2.5)


def test_little_finger_is_ignored():
    m = AllegroMap(load_map_rules(), WIDE)
    np.testing.assert_array_equal(m(human(little_mcp=1.0, little_pip=1.0)), m(human()))


def test_map_yaml_variants_and_errors(tmp_path):
    rules = load_map_rules()
    rules["joint_4"] = JointRule(source="middle_abduction", gain=1.0, offset=0.0)
    assert AllegroMap(rules, WIDE)(human(middle_abduction=0.2))[4] == pytest.approx(0.2)
    bad = tmp_path / "bad.yaml"
    bad.write_text("joints:\n  joint_0: {source: null, gian: 1.0}\n")
    with pytest.raises(ValueError, match=r"bad.yaml: .*\['gian'\] were unknown"):
        load_map_rules(bad)
    with pytest.raises(ValueError, match="unknown human joint"):
        AllegroMap({**rules, "joint_1": JointRule("index_knuckle", 1.0, 0.0)}, WIDE)
    with pytest.raises(ValueError, match="exactly joint_0..joint_15"):
        AllegroMap({k: v for k, v in rules.items() if k != "joint_3"}, WIDE)


def test_packaged_dip_coupled_variant_differs_only_in_the_distal_rows():
    published, coupled = load_map_rules(None), load_map_rules("allegro_map_dip_coupled.yaml")
    changed = {name for name in published if published[name] != coupled[name]}
    assert changed == {"joint_3", "joint_7", "joint_11"}
    for joint, finger in (("joint_3", "index"), ("joint_7", "middle"), ("joint_11", "ring")):
        rule = coupled[joint]
        assert (rule.source, rule.gain, rule.offset) == (f"{finger}_pip", 0.67, 0.0)
