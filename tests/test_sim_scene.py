"""Scene building offline, joint-name mapping both ways, controller wiring."""

from __future__ import annotations

import numpy as np
import pytest
from drake import lcmt_allegro_command, lcmt_iiwa_command

from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES, ROBOT_JOINT_NAMES
from synteleop.sim.config import ObjectConfig, SimConfig, load_sim_config


@pytest.fixture
def config(drake_models_dir) -> SimConfig:
    config = load_sim_config()
    config.drake_models = str(drake_models_dir)
    return config


def _build(config, **kwargs):
    from synteleop.sim.server import build_simulation

    return build_simulation(config, **kwargs)


def test_models_load_offline_from_local_folder(config, tmp_path, monkeypatch):
    # A cache dir with nothing in it: a download attempt would have nowhere to come from.
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    config.objects = [
        ObjectConfig(name="ball", shape="sphere", size=0.035, mu=0.2, xyz=[0.5, 0.2, 0.0]),
        ObjectConfig(name="box", shape="cube", size=0.055, mu=0.8, xyz=[0.5, -0.2, 0.0]),
        ObjectConfig(name="mustard", shape="mustard", mu=-1.0, xyz=[0.7, 0.0, 0.0], rpy_deg=[0, 90, 0]),
    ]
    server = _build(config)
    plant = server.plant
    assert plant.num_actuated_dofs() == 23
    assert plant.num_positions() == 23 + 3 * 7
    assert set(server.handles.objects) == {"ball", "box", "mustard"}
    assert not list(tmp_path.iterdir()), "nothing may be downloaded into the cache"
    # Objects rest on the table top (z = 0) and the cube has its 8 corner spheres.
    inspector = server.handles.scene_graph.model_inspector()
    box = server.handles.object_bodies["box"]
    names = [inspector.GetName(g) for g in plant.GetCollisionGeometriesForBody(box)]
    assert sum("corner" in n for n in names) == 8
    assert server.object_pose("ball").translation()[2] == pytest.approx(0.035 - 0.0005)
    assert server.object_pose("box").translation()[2] == pytest.approx(0.0275)

    # Object friction as configured; the mustard keeps its model's (Drake default 1.0).
    def mu_of(body):
        g = plant.GetCollisionGeometriesForBody(body)[0]
        return inspector.GetProximityProperties(g).GetProperty("material", "coulomb_friction")

    assert mu_of(server.handles.object_bodies["ball"]).static_friction() == 0.2
    assert mu_of(box).dynamic_friction() == 0.8
    assert mu_of(server.handles.object_bodies["mustard"]).static_friction() == 1.0


def test_hand_friction_as_modelled_unless_configured(config):
    def hand_mu(server):
        plant = server.plant
        inspector = server.handles.scene_graph.model_inspector()
        g = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("link_3"))[0]
        return inspector.GetProximityProperties(g).GetProperty("material", "coulomb_friction")

    assert hand_mu(_build(config)).static_friction() == 1.0
    config.hand_mu = 0.5
    friction = hand_mu(_build(config))
    assert (friction.static_friction(), friction.dynamic_friction()) == (0.5, 0.5)


def test_hand_is_mounted_palm_along_flange_axis(config):
    server = _build(config)
    X_L7H = server.handles.X_L7H
    # Palm normal +x_H is the flange axis +z_L7, fingers +z_H along +x_L7.
    R = X_L7H.rotation().matrix()
    np.testing.assert_allclose(R[:, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)


def test_pd_gains_reach_the_plant(config):
    server = _build(config)
    plant = server.plant
    for index in plant.GetJointActuatorIndices():
        actuator = plant.get_joint_actuator(index)
        assert actuator.has_controller(), actuator.name()
    hand_gains = [
        plant.get_joint_actuator(i).get_controller_gains().p for i in plant.GetJointActuatorIndices(server.handles.hand)
    ]
    assert hand_gains == [config.controller.finger_kp] * 16


def test_joint_name_mapping_both_ways(config):
    """Message index i <-> joint named ALLEGRO_JOINT_NAMES[i] (plant order differs)."""
    config.objects = []
    server = _build(config)
    plant = server.plant
    plant_order = [
        plant.get_joint(j).name()
        for j in plant.GetJointIndices(server.handles.hand)
        if plant.get_joint(j).num_positions() == 1
    ]
    assert plant_order != list(ALLEGRO_JOINT_NAMES), "the test needs the model's own order to differ"

    # Plant -> message: set each joint by name, read the status by index.
    context = server.plant_context
    values = {name: 0.01 * (i + 1) for i, name in enumerate(ALLEGRO_JOINT_NAMES)}
    values["joint_12"] = 0.3  # inside joint_12's limits [0.263, 1.396]
    for name, value in values.items():
        plant.GetJointByName(name).set_angle(context, value)
    status = server.diagram.GetOutputPort("allegro_status").Eval(server.context)
    assert status.joint_position_measured == [values[n] for n in ALLEGRO_JOINT_NAMES]

    # Message -> plant: command index i, find it on the joint with that name.
    server.simulator.Initialize()
    msg = lcmt_allegro_command()
    msg.utime = 1000
    msg.num_joints = 16
    msg.joint_position = [values[n] + 0.05 for n in ALLEGRO_JOINT_NAMES]
    arm = lcmt_iiwa_command()
    arm.utime = 1000
    arm.num_joints = 7
    arm.joint_position = list(server.robot_state()[:7])
    server.advance_to(1.0, [("ALLEGRO_COMMAND", msg), ("IIWA_COMMAND", arm)])
    for i, name in enumerate(ALLEGRO_JOINT_NAMES):
        q = plant.GetJointByName(name).get_angle(server.plant_context)
        assert q == pytest.approx(msg.joint_position[i], abs=0.02), name
    q_named = server.robot_state()[: len(ROBOT_JOINT_NAMES)]
    np.testing.assert_allclose(q_named[7:], msg.joint_position, atol=0.02)
    assert list(IIWA_JOINT_NAMES) == [f"iiwa_joint_{i}" for i in range(1, 8)]


def test_meshcat_shows_the_scene_and_is_optional(config):
    from pydrake.geometry import Meshcat

    meshcat = Meshcat()
    server = _build(config, meshcat=meshcat)
    server.advance_to(0.05)
    assert meshcat.web_url().startswith("http://")
    for path in ("/drake/visualizer/iiwa14", "/drake/visualizer/allegro_hand_right", "/drake/collision"):
        assert meshcat.HasPath(path), path
    assert _build(config).meshcat is None
