"""Scene config: the shipped YAML loads strictly; bad keys and gains are errors."""

from __future__ import annotations

import pytest

from synteleop.sim.config import DEFAULT_CONFIG_PATH, SimConfig, load_sim_config


def test_default_yaml_loads_and_matches_documented_defaults():
    config = load_sim_config(DEFAULT_CONFIG_PATH)
    assert isinstance(config, SimConfig)
    assert config.plant.time_step == 0.001
    assert config.plant.discrete_contact_approximation == "sap"
    assert config.controller.type == "pd"
    assert [o.name for o in config.objects] == ["sphere"]
    assert config.lcm.iiwa_status_period == 0.005


def test_unknown_key_is_an_error(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("plant:\n  time_stepp: 0.002\n")
    with pytest.raises(Exception, match="time_stepp"):
        load_sim_config(path)


def test_partial_yaml_keeps_defaults(tmp_path):
    path = tmp_path / "partial.yaml"
    path.write_text("controller:\n  type: inverse_dynamics\n")
    config = load_sim_config(path)
    assert config.controller.type == "inverse_dynamics"
    assert config.controller.arm_kp == SimConfig().controller.arm_kp


def test_gain_overrides_are_checked_by_joint_name():
    from synteleop.robot import ROBOT_JOINT_NAMES
    from synteleop.sim.controllers import robot_gains

    cfg = SimConfig().controller
    cfg.gains = {"joint_12": [5.0, 0.2]}
    kp, kd = robot_gains(cfg)
    i = ROBOT_JOINT_NAMES.index("joint_12")
    assert (kp[i], kd[i]) == (5.0, 0.2)
    assert kp[ROBOT_JOINT_NAMES.index("joint_13")] == cfg.finger_kp
    cfg.gains = {"joint_16": [1.0, 0.1]}
    with pytest.raises(ValueError, match="joint_16"):
        robot_gains(cfg)
    cfg.gains = {"joint_1": [-1.0, 0.1]}
    with pytest.raises(ValueError, match="non-negative"):
        robot_gains(cfg)
