"""The shipped scenes: each loads strictly and builds; overrides name their base; the demo starts in its pose."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from synteleop.config import ConfigError
from synteleop.sim.config import DEFAULT_CONFIG_PATH, DEMO_CONFIG_PATH, SimConfig, load_sim_config

SCENES = sorted(DEFAULT_CONFIG_PATH.parent.glob("*.yaml"))


def write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text)
    return path


def test_the_shipped_scenes_are_found():
    assert {DEFAULT_CONFIG_PATH.name, DEMO_CONFIG_PATH.name} <= {p.name for p in SCENES}


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.name)
def test_every_shipped_scene_loads_and_builds(path, drake_models_dir):
    from synteleop.sim.server import build_simulation

    config = load_sim_config(path)
    assert config.objects, "a shipped scene has at least one object"
    assert config.plant.time_step in (0.001, 0.002)
    server = build_simulation(config)
    assert set(server.handles.object_bodies) == {o.name for o in config.objects}


def test_an_override_changes_only_its_keys(tmp_path):
    base = write(tmp_path, "base.yaml", "plant: {time_step: 0.004}\ninitial_arm: {iiwa_joint_2: 0.5}\n")
    sub = tmp_path / "sub"
    sub.mkdir()
    override = write(sub, "o.yaml", "base: ../base.yaml\ninitial_arm: {iiwa_joint_4: -1.0}\nobjects: [{name: a}]\n")
    config, expected = load_sim_config(override), load_sim_config(base)
    assert config.initial_arm == {"iiwa_joint_2": 0.5, "iiwa_joint_4": -1.0}  # mappings merged key by key
    assert [o.name for o in config.objects] == ["a"]  # lists replaced
    assert config.plant == expected.plant and config.controller == SimConfig().controller


def test_an_override_is_loaded_strictly(tmp_path):
    write(tmp_path, "base.yaml", "hand_mu: 0.5\n")
    with pytest.raises(ConfigError, match=r"o\.yaml: SimConfig: .*'hand_muu'"):
        load_sim_config(write(tmp_path, "o.yaml", "base: base.yaml\nhand_muu: 1.0\n"))
    with pytest.raises(ConfigError, match=r"missing\.yaml: no such config file"):
        load_sim_config(write(tmp_path, "m.yaml", "base: missing.yaml\n"))
    with pytest.raises(ConfigError, match="base must name a scene YAML file"):
        load_sim_config(write(tmp_path, "n.yaml", "base: [a]\n"))


def test_a_base_cycle_is_an_error(tmp_path):
    write(tmp_path, "a.yaml", "base: b.yaml\n")
    with pytest.raises(ConfigError, match="base cycle"):
        load_sim_config(write(tmp_path, "b.yaml", "base: a.yaml\n"))


def test_the_demo_scene_starts_where_the_demo_arm_starts(drake_models_dir):
    """The iiwa's initial positions in the demo's scene are the scripted trajectory's first sample (no swing)."""
    from synteleop.processes.arm import ArmConfig
    from synteleop.sim.arm_plan import ArmIK, ScriptedTrajectory
    from synteleop.sim.controllers import make_control_plant
    from synteleop.sim.scene import IIWA_JOINT_NAMES
    from synteleop.sim.server import build_simulation

    config = load_sim_config(DEMO_CONFIG_PATH)
    server = build_simulation(config)
    (name,) = server.handles.object_bodies
    arm = ArmConfig()
    aimed = dataclasses.replace(arm.trajectory, object_xyz=server.object_pose(name).translation().tolist())
    start = ScriptedTrajectory(ArmIK(make_control_plant(config), arm.p_HG), aimed)(0.0)
    q = [server.plant.GetJointByName(j).get_angle(server.plant_context) for j in IIWA_JOINT_NAMES]
    np.testing.assert_allclose(q, start, atol=1e-3)  # [rad]; the YAML keeps 4 decimals
