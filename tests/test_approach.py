"""The arm's approach: top (palm down, unchanged) and side (palm beside the object), and auto.

The side trajectory is solved for each of the experiment's five object presets
with the object moved by +-1 cm, and checked against the geometry it promises:
palmar normal horizontal and pointing at the object at the grasp, no part of
the robot near the table along the whole path, a straight rise by lift_height.

The top approach's reference samples (tests/golden/top_trajectory.npz) were
computed on main at d1191f9, before the approach existed, with

    SYNTELEOP_DRAKE_MODELS=../shared/drake_models .venv/bin/python tests/test_approach.py

(`top_samples` uses only the API that existed there).
"""

import dataclasses
import functools
import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

REFERENCE = Path(__file__).with_name("golden") / "top_trajectory.npz"
# (p_HG [m] of the cube and sphere presets, object centre in W [m]).
TOP_CASES = (((0.05, 0.0, 0.082), (0.56, -0.01, 0.0275)), ((0.052, 0.0, 0.105), (0.54, 0.01, 0.04)))
OFFSETS = list(itertools.product((-0.01, 0.01), repeat=2))
CLEARANCE = 0.005  # every robot geometry at least this far above the table along the side path [m]


def _control_plant():
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.controllers import make_control_plant

    return make_control_plant(load_sim_config())


def top_samples(plant, **extra) -> dict:
    """Joint targets [rad] of the experiment's top trajectory at 41 times, for each of TOP_CASES."""
    from synteleop.sim.arm_plan import ArmIK, ScriptedTrajectory, TrajectoryConfig

    out = {}
    for i, (p_HG, xyz) in enumerate(TOP_CASES):
        config = TrajectoryConfig(
            wait_s=0.3, descend_s=3.0, approach_s=1.0, hold_s=3.0, rise_s=2.5, object_xyz=list(xyz), **extra
        )
        trajectory = ScriptedTrajectory(ArmIK(plant, p_HG), config)
        times = np.linspace(0.0, config.duration, 41)
        out[f"q{i}"] = np.array([trajectory(t) for t in times])
        out[f"t{i}"] = times
    return out


def test_top_trajectory_is_unchanged(drake_models_dir):
    """The default and an explicit approach="top" give the same bytes; both match the reference from
    main. On the reference's host that match is exact too (checked when the approach was added); on
    another CPU the IK's floating point may differ in the last bits (tests/golden/README.md), so the
    reference allows 1e-9 rad, far below any change of the path (a 0.1 mm move of a knot is ~1e-4 rad)."""
    plant = _control_plant()
    reference = np.load(REFERENCE)
    default, explicit = top_samples(plant), top_samples(plant, approach="top")
    assert sorted(reference.files) == sorted(default)
    for key in reference.files:
        assert np.array_equal(explicit[key], default[key]), key
        np.testing.assert_allclose(default[key], reference[key], rtol=0.0, atol=1e-9, err_msg=key)


@functools.cache
def _scene(shape: str):
    """Robot, table and the preset object: (plant, scene graph, diagram context, object centre at rest in W)."""
    from pydrake.systems.framework import DiagramBuilder

    from synteleop.sim.config import load_sim_config
    from synteleop.sim.objects import object_preset
    from synteleop.sim.scene import add_scene

    config = load_sim_config()
    config.objects = [object_preset(shape, 0.8).object]
    builder = DiagramBuilder()
    handles = add_scene(builder, config)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    body = handles.object_bodies[shape]
    p_WO = handles.plant.GetDefaultFloatingBaseBodyPose(body).translation().copy()
    return handles, context, p_WO, config


def _robot_table_distance(handles, context, q_arm) -> float:
    """Smallest signed distance [m] between any iiwa or Allegro collision geometry and the table."""
    from synteleop.robot import IIWA_JOINT_NAMES

    plant, scene_graph = handles.plant, handles.scene_graph
    plant_context = plant.GetMyMutableContextFromRoot(context)
    for name, value in zip(IIWA_JOINT_NAMES, q_arm, strict=True):
        plant.GetJointByName(name).set_angle(plant_context, float(value))
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    table = set(plant.GetCollisionGeometriesForBody(plant.world_body()))
    robot = {g for i in (handles.iiwa, handles.hand) for b in plant.GetBodyIndices(i)
             for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))}  # fmt: skip
    distances = [p.distance for p in query.ComputeSignedDistancePairwiseClosestPoints(0.5)
                 if {p.id_A, p.id_B} & table and {p.id_A, p.id_B} & robot]  # fmt: skip
    return min(distances, default=np.inf)


def _side_trajectory(key: str, offset, ik_cache={}):  # noqa: B006 - one IK per preset
    from synteleop.sim.arm_plan import ArmIK, ScriptedTrajectory, protocol_trajectory
    from synteleop.sim.objects import object_preset
    from synteleop.sim.scene import visible_box
    from synteleop.tools.experiment import OBJECTS

    shape, mu = OBJECTS[key]
    preset = object_preset(shape, mu)
    handles, context, p_WO, config = _scene(shape)
    if key not in ik_cache:
        ik_cache[key] = ArmIK(_control_plant(), preset.center_in_hand)
    xyz = p_WO + [offset[0], offset[1], 0.0]
    trajectory_config = dataclasses.replace(protocol_trajectory(), approach="side", object_xyz=list(xyz))
    trajectory_config = trajectory_config.with_object_box(*visible_box(preset.object))
    box_center = xyz + trajectory_config.object_box_offset
    return ScriptedTrajectory(ik_cache[key], trajectory_config), ik_cache[key], handles, context, box_center


@pytest.mark.parametrize("offset", OFFSETS, ids=lambda o: f"{o[0]:+.2f},{o[1]:+.2f}")
@pytest.mark.parametrize("key", ["sphere_mu0.2", "sphere_mu0.8", "cube_mu0.2", "cube_mu0.8", "mustard"])
def test_side_approach_reaches_the_grasp_beside_the_object(key, offset, drake_models_dir):
    from synteleop.sim.arm_plan import FINGER_BASE_Z, HAND_LOW_Y, PALM_FACE_X, TABLE_MARGIN, side_center_in_hand

    trajectory, ik, handles, context, box_center = _side_trajectory(key, offset)
    config = trajectory.config
    assert trajectory.approach == "side"
    table_z = handles.table_top_z
    times = np.linspace(0.0, config.duration, 160)
    for t in times:
        q = trajectory(t)
        R_WH, p_WG = ik.pose_of(q)
        p_WH = p_WG - R_WH @ ik.p_HG
        # The thumb points up (y_H = +z_W) all along, so the lowest hand point is HAND_LOW_Y below H.
        assert R_WH[2, 1] > 0.99, (t, R_WH)
        assert p_WH[2] + HAND_LOW_Y >= table_z + TABLE_MARGIN - 2e-3, (t, p_WH)
        assert _robot_table_distance(handles, context, q) >= CLEARANCE, t
        np.testing.assert_allclose(p_WG, trajectory.target(t)[1], atol=3e-3)
    # At the grasp: palmar normal horizontal, pointing at the object's centre from a point of the palm.
    R_WH, p_WG = ik.pose_of(trajectory(config.rise_start - 0.5))
    normal = R_WH[:, 0]
    assert abs(normal[2]) < 1e-2
    p_WH = p_WG - R_WH @ ik.p_HG
    center_H = R_WH.T @ (box_center - p_WH)
    np.testing.assert_allclose(center_H, side_center_in_hand(config.object_size), atol=3e-3)
    assert center_H[0] > PALM_FACE_X and abs(center_H[1]) < 0.0565 and 0.0 < center_H[2] <= FINGER_BASE_Z + 3e-3
    on_palm = p_WH + R_WH @ [PALM_FACE_X, center_H[1], center_H[2]]
    to_object = box_center - on_palm
    assert normal @ to_object / np.linalg.norm(to_object) > 0.999
    # The rise: straight up by lift_height from the grasp.
    _, start = ik.pose_of(trajectory(config.rise_start))
    for t in np.linspace(config.rise_start, config.duration, 20):
        _, p = ik.pose_of(trajectory(t))
        np.testing.assert_allclose(p[:2], start[:2], atol=3e-3)
    np.testing.assert_allclose(p - start, [0.0, 0.0, config.lift_height], atol=3e-3)
    q = np.array([trajectory(t) for t in times])
    assert np.abs(np.diff(q, axis=0)).max() < 0.05  # smooth: no jumps between 0.06 s samples


def test_side_approach_phases_and_pre_grasp(drake_models_dir):
    """Start above the pre-grasp, descend to it (back along the palmar normal), approach horizontally."""
    from synteleop.sim.arm_plan import R_WH_SIDE

    trajectory, ik, *_ = _side_trajectory("cube_mu0.8", (0.0, 0.0))
    c = trajectory.config
    at = {name: trajectory.target(t)[1] for name, t in (("start", 0.0), ("pre", c.wait_s + c.descend_s),
          ("grasp", c.wait_s + c.descend_s + c.approach_s), ("end", c.duration))}  # fmt: skip
    np.testing.assert_allclose(at["grasp"] - at["pre"], c.pre_grasp_height * R_WH_SIDE[:, 0], atol=1e-9)
    np.testing.assert_allclose(at["start"] - at["pre"], [0.0, 0.0, c.start_height], atol=1e-9)
    np.testing.assert_allclose(at["end"] - at["grasp"], [0.0, 0.0, c.lift_height], atol=1e-9)
    for t in np.linspace(c.wait_s + c.descend_s, c.wait_s + c.descend_s + c.approach_s, 7):
        assert trajectory.target(t)[1][2] == pytest.approx(at["grasp"][2], abs=1e-9)  # horizontal approach
        _, p = ik.pose_of(trajectory(t))
        assert p[2] == pytest.approx(at["grasp"][2], abs=3e-3)
    assert trajectory.height(0.0) == pytest.approx(c.start_height)
    assert trajectory.height(c.duration) == pytest.approx(c.lift_height)


def test_side_approach_out_of_reach_is_a_clear_error(drake_models_dir):
    from synteleop.sim.arm_plan import ArmIK, ArmIKError, ScriptedTrajectory, TrajectoryConfig

    config = TrajectoryConfig(approach="side", object_xyz=[1.6, 0.0, 0.03], object_size=[0.06, 0.06, 0.06])
    with pytest.raises(ArmIKError, match=r"side approach unreachable at the grasp \(object at \[1.6, 0.0, 0.03\]\)"):
        ScriptedTrajectory(ArmIK(_control_plant(), (0.05, 0.0, 0.082)), config)


def test_side_center_in_hand_rule():
    from synteleop.sim.arm_plan import (
        FINGER_BASE_Z,
        HAND_LOW_Y,
        PALM_FACE_X,
        SIDE_GAP,
        TABLE_MARGIN,
        side_center_in_hand,
    )

    # Tall bottle, 6 x 7 cm footprint: centred on the middle finger and on the finger bases, near face
    # SIDE_GAP from the palm (depth along the palmar normal -y_W: 0.07).
    np.testing.assert_allclose(
        side_center_in_hand([0.06, 0.07, 0.2]), [PALM_FACE_X + SIDE_GAP + 0.035, 0.0, FINGER_BASE_Z]
    )
    # Low box: lowered until the ring finger's outer edge is TABLE_MARGIN above its bottom face.
    c = side_center_in_hand([0.05, 0.04, 0.05])
    assert c[1] - 0.025 + TABLE_MARGIN == pytest.approx(HAND_LOW_Y)
    assert c[0] == pytest.approx(PALM_FACE_X + SIDE_GAP + 0.02)


def test_auto_chooses_side_for_tall_objects_only(drake_models_dir):
    from synteleop.sim.arm_plan import TrajectoryConfig, choose_approach
    from synteleop.sim.config import ObjectConfig
    from synteleop.sim.objects import object_preset
    from synteleop.sim.scene import visible_box

    def size(obj):
        lo, hi = visible_box(obj)
        return hi - lo

    sizes = {name: size(object_preset(name, 0.8).object) for name in ("sphere", "cube")}
    np.testing.assert_allclose(sizes["sphere"], [0.08] * 3, atol=1e-12)  # the visual, not the inset collision
    np.testing.assert_allclose(sizes["cube"], [0.055] * 3, atol=1e-12)
    mustard = object_preset("mustard", -1.0).object
    lying = size(mustard)
    # The YCB mesh lying on its side: thickness along x_W, length along y_W (cap included), width up.
    np.testing.assert_allclose(lying, [0.058, 0.191, 0.096], atol=2e-3)
    assert np.abs(sum(visible_box(mustard))).max() < 4e-3  # box centred on the body origin
    standing = size(ObjectConfig(name="m", shape="mustard", rpy_deg=[90.0, 0.0, 0.0]))
    np.testing.assert_allclose(standing, [0.096, 0.058, 0.191], atol=2e-3)  # standing (rolled 90 deg)
    can = size(ObjectConfig(name="c", shape="cylinder", size=0.03, height=0.12, mass=0.1))
    np.testing.assert_allclose(can, [0.06, 0.06, 0.12], atol=1e-12)
    chosen = [choose_approach(s) for s in (sizes["sphere"], sizes["cube"], lying, standing, can)]
    assert chosen == ["top", "top", "side", "side", "side"]
    assert choose_approach([0.1, 0.2, 0.03]) == "top"
    assert TrajectoryConfig(approach="auto", object_size=list(lying)).chosen_approach() == "side"
    assert TrajectoryConfig(approach="auto", object_size=list(sizes["cube"])).chosen_approach() == "top"
    boxed = TrajectoryConfig().with_object_box([-0.01, -0.02, -0.03], [0.03, 0.02, 0.05])
    np.testing.assert_allclose(boxed.object_size, [0.04, 0.04, 0.08])
    np.testing.assert_allclose(boxed.object_box_offset, [0.01, 0.0, 0.01])


def test_approach_is_validated(tmp_path):
    from synteleop.config import ConfigError, load_config
    from synteleop.processes.arm import ArmConfig
    from synteleop.sim.arm_plan import TrajectoryConfig

    with pytest.raises(ValueError, match="approach must be one of"):
        TrajectoryConfig(approach="diagonal").validate()
    with pytest.raises(ValueError, match="needs object_size"):
        TrajectoryConfig(approach="side").chosen_approach()
    with pytest.raises(ValueError, match="object_size must be empty or 3 positive"):
        TrajectoryConfig(approach="side", object_size=[0.05, 0.0, 0.05]).chosen_approach()
    assert TrajectoryConfig().chosen_approach() == "top"
    with pytest.raises(ConfigError, match="approach must be one of"):
        load_config(TrajectoryConfig, text="approach: diagonal")
    with pytest.raises(ConfigError, match="ArmConfig: approach must be one of"):
        load_config(ArmConfig, text="trajectory: {approach: from_below}")
    assert load_config(ArmConfig, text="trajectory: {approach: side}").trajectory.approach == "side"


def test_arm_commander_measures_the_scene_object(drake_models_dir):
    from synteleop.processes.arm import add_arguments, with_scene_object_box
    from synteleop.sim.arm_plan import TrajectoryConfig
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.objects import object_preset

    sim_config = load_sim_config()
    sim_config.objects = [object_preset("cube", 0.8).object]
    side = with_scene_object_box(TrajectoryConfig(approach="side"), sim_config, "cube")
    np.testing.assert_allclose(side.object_size, [0.055] * 3, atol=1e-12)
    assert with_scene_object_box(TrajectoryConfig(approach="auto"), sim_config, None).chosen_approach() == "top"
    assert with_scene_object_box(TrajectoryConfig(), sim_config, "cube").object_size == []
    with pytest.raises(SystemExit, match="no object 'mug'"):
        with_scene_object_box(TrajectoryConfig(approach="side"), sim_config, "mug")
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args(["--scripted", "--approach", "side"]).approach == "side"
    with pytest.raises(SystemExit):
        parser.parse_args(["--approach", "diagonal"])


def test_experiment_threads_the_approach(drake_models_dir):
    import argparse

    from synteleop.sim.arm_plan import protocol_trajectory
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.objects import object_preset
    from synteleop.tools import experiment

    parser = argparse.ArgumentParser()
    experiment.add_arguments(parser)
    assert parser.parse_args([]).approach == "top"
    assert parser.parse_args(["--approach", "auto"]).approach == "auto"
    mustard = object_preset("mustard", -1.0).object
    trajectory = protocol_trajectory()
    auto = experiment._approach_trajectory(trajectory, "auto", mustard, load_sim_config())
    assert auto.approach == "auto" and len(auto.object_size) == 3
    assert experiment._approach_label("auto", auto) == "auto:side"
    top = experiment._approach_trajectory(trajectory, "top", mustard, load_sim_config())
    assert top == trajectory and experiment._approach_label("top", top) == "top"


@pytest.mark.slow
def test_a_side_trial_runs_and_records_its_approach(tmp_path, drake_models_dir):
    """One simulated mustard trial with the side approach: it runs to the end (the lift is not asserted)."""
    from synteleop.tools.experiment import TrialSpec, run_one

    spec = TrialSpec("mustard", "all", 0, 0, "power_grasp", "pd", 0.002, 0.01, str(tmp_path), False, approach="side")
    row = run_one(spec)
    assert row["error"] == "" and row["approach"] == "side"
    assert row["sim_time_s"] > 10.0


if __name__ == "__main__":
    np.savez(sys.argv[1] if len(sys.argv) > 1 else REFERENCE, **top_samples(_control_plant()))


def test_the_top_grasp_turns_to_span_the_narrow_side(drake_models_dir):
    """A box narrower along y_W than along x_W is grasped with the hand turned a quarter about z_W,
    so that thumb and fingers span its narrow side as they span its x_W-narrow twin's: the same grasp
    point in H, fingers along +y_W. Square and x_W-narrow objects, and the presets, are not turned."""
    from synteleop.object_spec import parse_object_spec
    from synteleop.sim.arm_plan import ArmIK, ScriptedTrajectory, protocol_trajectory, top_rotation
    from synteleop.sim.objects import NEAR_FACE_ALONG, QUARTER_TURN, object_grasp, spanning_yaw
    from synteleop.sim.scene import resting_box
    from synteleop.tools.experiment import OBJECTS, TrialSpec, _trial_scene

    assert spanning_yaw([0.07, 0.05, 0.08]) == QUARTER_TURN == pytest.approx(np.pi / 2)
    assert spanning_yaw([0.05, 0.07, 0.08]) == spanning_yaw([0.06, 0.06, 0.06]) == 0.0
    narrow_y = object_grasp(parse_object_spec("box:x=0.07,y=0.05,z=0.08,mu=0.3,mass=0.15"))
    narrow_x = object_grasp(parse_object_spec("box:x=0.05,y=0.07,z=0.08,mu=0.3,mass=0.15"))
    assert (narrow_y.hand_yaw, narrow_x.hand_yaw) == (QUARTER_TURN, 0.0)
    assert narrow_y.center_in_hand == pytest.approx(narrow_x.center_in_hand, abs=1e-12)
    # An off-centre model turned (the potted meat can, 97 x 79 mm): its box centre, not its origin, sits
    # where the rule puts every box in H, across the hand's middle, and its near face (its 79 mm side
    # along the fingers, longer than the cube's) where the cube's is.
    meat = object_grasp(parse_object_spec("ycb:010_potted_meat_can"), str(drake_models_dir))
    lo, hi = resting_box(meat.object, str(drake_models_dir))
    assert meat.hand_yaw == QUARTER_TURN
    centre_H = top_rotation(meat.hand_yaw).T @ (0.5 * (lo + hi)) + np.asarray(meat.center_in_hand)
    assert centre_H[1:] == pytest.approx([0.0, NEAR_FACE_ALONG + 0.5 * (hi - lo)[1]], abs=1e-12)

    # The arm flies it: at the grasp the hand is turned, G at the object.
    xyz = [0.55, 0.0, 0.04]
    config = dataclasses.replace(protocol_trajectory(), object_xyz=xyz, top_yaw=narrow_y.hand_yaw)
    ik = ArmIK(_control_plant(), narrow_y.center_in_hand)
    trajectory = ScriptedTrajectory(ik, config)
    R_WH, p_WG = ik.pose_of(trajectory(config.rise_start))
    np.testing.assert_allclose(R_WH, top_rotation(QUARTER_TURN), atol=2e-2)
    np.testing.assert_allclose(R_WH[:, 2], [0.0, 1.0, 0.0], atol=2e-2)  # fingers along +y_W
    np.testing.assert_allclose(p_WG, xyz, atol=2e-3)
    assert trajectory.target(config.rise_start)[0] == pytest.approx(top_rotation(QUARTER_TURN))
    with pytest.raises(ValueError, match="top_yaw must be a finite angle"):
        dataclasses.replace(config, top_yaw=float("nan")).validate()

    # The experiment's trial threads the object's turn into the arm's path; no preset is turned.
    def top_yaw(key):
        spec = TrialSpec(key, "all", 0, 0, "top_grasp", "pd", 0.002, 0.01, ".", False)
        return _trial_scene(spec, np.random.default_rng(0))[3].top_yaw

    assert top_yaw("box:x=0.07,y=0.05,z=0.08,mu=0.3,mass=0.15") == QUARTER_TURN
    assert [top_yaw(key) for key in OBJECTS] == [0.0] * 5
