"""`synteleop sim-check`: the published grasp protocol, scripted, on the Drake simulation.

One object on the table at (0.55, 0, table top) in W. The arm holds the
palm down (palm normal -z_W, fingers +x_W) and:
  1. starts with the grasp point G high above the object: 0.8 m if the arm
     reaches it, else the highest reachable in 0.05 m steps (reported as
     `start_height_m`; 0.8 m is not reachable with the palm down here),
  2. descends to a pre-grasp 0.06 m above the grasp pose, then to the grasp,
  3. brings the thumb into opposition, closes the fingers (power grasp),
  4. holds, lifts 0.2 m, holds.
Commands are lcmt_iiwa_command / lcmt_allegro_command messages at 100 Hz fed
through the queue clock (applied at their utime), i.e. the same path a
replayed log takes. Success: at the end the object is > 0.1 m above its start
and within 0.1 m of the palm centre.

JSON fields: grasped, lifted, lift_height_m, max_object_speed [m/s, sampled
every 10 ms], sim_time_s, wall_time_s (the simulation loop only, not the
diagram build), realtime_factor = sim_time_s / wall_time_s, plus diagnostics
(build_time_s, start_height_m, contacts and finger error/torque at the hold,
command counters).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import logging
import time

import numpy as np

from . import measures
from .config import ObjectConfig, SimConfig, load_sim_config
from .measures import PALM_CENTER_H
from .scene import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES

log = logging.getLogger(__name__)

OBJECTS = ("sphere", "cube", "mustard")
OBJECT_XY = (0.55, 0.0)  # where the object is placed in W [m]
COMMAND_PERIOD = 0.01  # command message period [s]
START_HEIGHT = 0.8  # wanted start height of G above the object centre [m]
PRE_GRASP_HEIGHT = 0.06  # pre-grasp height above the grasp pose [m]
LIFT_HEIGHT = 0.2  # [m]
# Fingers (index, middle, ring: joint_1..3 etc.) closing targets [rad]; the PD
# saturates at the 0.7 N m effort limit long before reaching them.
FINGER_CLOSE = (1.3, 1.2, 1.0)
# Thumb (joint_12..15) [rad]: retracted into the palm plane for the descent;
# then flexed with joint_12 low (the tip stays above the table), then rotated
# into opposition. The opposed posture is solved per object by FK so the
# thumb tip sits at GraspSpec.thumb_tip_in_hand (the object's near side).
THUMB_RETRACTED = (0.263, 0.0, 0.0, 0.0)
THUMB_FLEX_ROTATION = 0.3


@dc.dataclass(frozen=True)
class GraspSpec:
    """Object preset and where its centre sits in the hand frame H at the grasp."""

    object: ObjectConfig
    # Object centre in H at the grasp pose [m]: x below the palm, z along the fingers.
    center_in_hand: tuple[float, float, float]
    # Where the opposed thumb's tip point goes, in H [m].
    thumb_tip_in_hand: tuple[float, float, float]
    # Finger flexion targets (MCP, PIP, DIP) [rad] of index/middle/ring, or a
    # middle-fingertip target in H [m] solved by FK (the target lies inside the
    # object so the saturated PD squeezes it).
    finger_close: tuple[float, float, float] | None = FINGER_CLOSE
    finger_tip_in_hand: tuple[float, float, float] | None = None


def object_preset(name: str, mu: float) -> GraspSpec:
    """The test objects of the issue; mu is the object's Coulomb friction [-]."""
    xyz = [OBJECT_XY[0], OBJECT_XY[1], 0.0]
    if name == "sphere":
        # Palm 1 mm above the top; fingertips and thumb reach below the equator.
        obj = ObjectConfig(name="sphere", shape="sphere", size=0.04, mass=0.1, mu=mu, xyz=xyz)
        return GraspSpec(obj, (0.052, 0.0, 0.105), (0.068, 0.0, 0.055))
    if name == "cube":
        # Palm 1.2 cm above the top face so the fingertips stay off the table (the
        # table's friction would pin them); the middle fingertip's target lies
        # 0.8 cm inside the cube's centre line so the saturated PD squeezes it.
        obj = ObjectConfig(name="cube", shape="cube", size=0.055, mass=0.1, mu=mu, xyz=xyz)
        return GraspSpec(obj, (0.05, 0.0, 0.082), (0.058, 0.0, 0.047), None, (0.055, 0.0, 0.074))
    if name == "mustard":
        # Lying on its side: its 0.09 m width vertical, its 0.052 m thickness
        # across the fingers' wrap, its length along the finger row.
        obj = ObjectConfig(
            name="mustard", shape="mustard", mu=mu, xyz=[xyz[0], xyz[1] - 0.015, 0.0], rpy_deg=[0.0, 90.0, 0.0]
        )
        return GraspSpec(obj, (0.059, 0.0, 0.082), (0.075, 0.0, 0.046))
    raise ValueError(f"unknown object {name!r}; choose from {OBJECTS}")


def solve_thumb(control_plant, tip_in_hand) -> tuple[float, float, float, float]:
    """Thumb joints joint_12..15 [rad] putting the thumb tip at tip_in_hand (H) [m]."""
    return _solve_tip(
        control_plant,
        "thumb",
        ("joint_12", "joint_13", "joint_14", "joint_15"),
        tip_in_hand,
        (0.8, 1.0, 1.0, 0.8),
    )


def solve_finger(control_plant, tip_in_hand) -> tuple[float, float, float]:
    """Middle-finger flexion joints joint_5..7 [rad] putting its tip at tip_in_hand (H) [m]."""
    return _solve_tip(control_plant, "middle", ("joint_5", "joint_6", "joint_7"), tip_in_hand, (1.0, 0.8, 0.6))


def _solve_tip(control_plant, finger, names, tip_in_hand, seed):
    from scipy.optimize import least_squares

    from .scene import FINGERTIPS

    context = control_plant.CreateDefaultContext()
    joints = [control_plant.GetJointByName(n) for n in names]
    lo = [j.position_lower_limits()[0] for j in joints]
    hi = [j.position_upper_limits()[0] for j in joints]
    link, p_tip = FINGERTIPS[finger]
    frame_tip = control_plant.GetFrameByName(link)
    frame_H = control_plant.GetFrameByName("hand_root")

    def residual(q):
        for joint, value in zip(joints, q, strict=True):
            joint.set_angle(context, float(value))
        p = control_plant.CalcPointsPositions(context, frame_tip, np.reshape(p_tip, (3, 1)), frame_H)
        return p.ravel() - np.asarray(tip_in_hand)

    fit = least_squares(residual, seed, bounds=(lo, hi))
    if np.linalg.norm(fit.fun) > 2e-3:
        raise RuntimeError(f"{finger} cannot reach {tip_in_hand} (residual {np.linalg.norm(fit.fun):.3f} m)")
    return tuple(float(v) for v in fit.x)


def _smooth(s: float) -> float:
    return s * s * (3.0 - 2.0 * s)


def _hand_posture(fingers: tuple, thumb: tuple) -> np.ndarray:
    q = np.zeros(16)
    for base in (0, 4, 8):
        q[base + 1 : base + 4] = fingers
    q[12:16] = thumb
    return q


def run_check(
    object_name: str,
    mu: float,
    controller: str = "pd",
    *,
    config: SimConfig | None = None,
    meshcat=None,
    record: dict | None = None,
) -> dict:
    """Run the scripted grasp; returns the result dict (see module docstring).

    record: if a dict, receives "initial_positions" (plant q at t = 0),
    "messages" (the (channel, msg) command log), "end_time" [s] and
    "final_state" (plant [q; v]) so the run can be replayed.
    """
    from drake import lcmt_allegro_command, lcmt_iiwa_command
    from pydrake.math import RigidTransform, RotationMatrix

    from .ik import ArmIK
    from .server import build_simulation

    config = dc.replace(config or load_sim_config())
    config.controller = dc.replace(config.controller, type=controller)
    spec = object_preset(object_name, mu)
    config.objects = [spec.object]
    server = build_simulation(config, meshcat=meshcat, command_source="queue")
    plant = server.plant
    p_WO0 = server.object_pose(object_name).translation().copy()

    # Palm down: x_H = -z_W, y_H = +y_W, z_H = +x_W.
    R_WH = RotationMatrix(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]))
    ik = ArmIK(server.control_plant, RigidTransform(np.asarray(spec.center_in_hand)))

    def target(dz: float):
        """X_WG with G dz [m] above the object's initial centre."""
        return RigidTransform(R_WH, p_WO0 + [0.0, 0.0, dz])

    seed = np.array([0.0, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0])
    q_grasp, err = ik.solve(target(0.0), seed)
    if err > 1e-4:
        raise RuntimeError(f"grasp pose unreachable (IK error {err:.2e})")
    start_height, q_start = None, None
    for h in np.arange(START_HEIGHT, PRE_GRASP_HEIGHT, -0.05):
        q, err = ik.solve(target(float(h)), q_grasp)
        if err < 1e-4:
            start_height, q_start = float(h), q
            break
    if q_start is None:
        raise RuntimeError("no reachable start pose above the object")

    # Initial posture = start of the script, so nothing jumps at t = 0.
    hand_open = _hand_posture((0.0, 0.0, 0.0), THUMB_RETRACTED)
    context = server.plant_context
    for name, q in zip(IIWA_JOINT_NAMES, q_start, strict=True):
        plant.GetJointByName(name).set_angle(context, float(q))
    for name, q in zip(ALLEGRO_JOINT_NAMES, hand_open, strict=True):
        plant.GetJointByName(name).set_angle(context, float(q))
    server.simulator.Initialize()
    if record is not None:
        record["initial_positions"] = np.array(plant.GetPositions(context))
        record["messages"] = []

    thumb = solve_thumb(server.control_plant, spec.thumb_tip_in_hand)
    hand_flexed = _hand_posture((0.0, 0.0, 0.0), (THUMB_FLEX_ROTATION, *thumb[1:]))
    hand_thumb = _hand_posture((0.0, 0.0, 0.0), thumb)
    fingers = (
        spec.finger_close
        if spec.finger_tip_in_hand is None
        else solve_finger(server.control_plant, spec.finger_tip_in_hand)
    )
    hand_closed = _hand_posture(fingers, thumb)
    # (name, duration s, (dz0, dz1) height of G above the object's start [m],
    # hand posture at the start, at the end); smoothstep in between.
    phases = [
        ("settle", 0.5, (start_height, start_height), hand_open, hand_open),
        ("descend", 3.0, (start_height, PRE_GRASP_HEIGHT), hand_open, hand_open),
        ("approach", 1.0, (PRE_GRASP_HEIGHT, 0.0), hand_open, hand_open),
        ("thumb_flex", 0.5, (0.0, 0.0), hand_open, hand_flexed),
        ("thumb_oppose", 0.5, (0.0, 0.0), hand_flexed, hand_thumb),
        ("close", 1.0, (0.0, 0.0), hand_thumb, hand_closed),
        ("hold", 1.0, (0.0, 0.0), hand_closed, hand_closed),
        ("lift", 2.0, (0.0, LIFT_HEIGHT), hand_closed, hand_closed),
        ("hold_lifted", 2.0, (LIFT_HEIGHT, LIFT_HEIGHT), hand_closed, hand_closed),
    ]
    iiwa_channel = config.lcm.channels.iiwa_command
    allegro_channel = config.lcm.channels.allegro_command
    palm_point = RigidTransform(np.asarray(PALM_CENTER_H))
    max_speed, t, q_arm = 0.0, 0.0, q_start
    marks: dict[str, dict] = {}
    wall_start = time.perf_counter()
    for name, duration, (dz0, dz1), h0, h1 in phases:
        steps = int(round(duration / COMMAND_PERIOD))
        for k in range(1, steps + 1):
            s = _smooth(k / steps)
            if dz0 != dz1 or k == 1:
                q_arm, err = ik.solve(target(dz0 + (dz1 - dz0) * s), q_arm, iterations=50)
                if err > 1e-3:
                    log.warning("%s: IK error %.2e at t=%.2f s", name, err, t)
            t_cmd = round(t + (k - 1) * COMMAND_PERIOD, 6)
            iiwa = lcmt_iiwa_command()
            # +1 us: utime 0 means "no message" to the receivers.
            iiwa.utime = int(round(t_cmd * 1e6)) + 1
            iiwa.num_joints = 7
            iiwa.joint_position = [float(v) for v in q_arm]
            allegro = lcmt_allegro_command()
            allegro.utime = iiwa.utime
            allegro.num_joints = 16
            allegro.joint_position = [float(v) for v in h0 + (h1 - h0) * s]
            batch = [(iiwa_channel, iiwa), (allegro_channel, allegro)]
            if record is not None:
                record["messages"].extend(batch)
            server.advance_to(t_cmd + COMMAND_PERIOD, batch)
            max_speed = max(max_speed, float(np.linalg.norm(server.object_velocity(object_name).translational())))
        t = round(t + steps * COMMAND_PERIOD, 6)
        marks[name] = _measure(server, object_name, palm_point, p_WO0)
    wall = time.perf_counter() - wall_start
    if record is not None:
        record["end_time"] = server.time
        record["final_state"] = server.state()

    end, held = marks["hold_lifted"], marks["hold"]
    lift = end["object_z"] - p_WO0[2]
    result = {
        "object": object_name,
        "mu": mu,
        "controller": controller,
        "grasped": bool(
            held["palm_distance_m"] < measures.HOLD_MAX_PALM_DISTANCE_M and measures.grasped(held["contacts"])
        ),
        "lifted": measures.lifted(lift, [end["palm_distance_m"]]),
        "lift_height_m": round(float(lift), 4),
        "max_object_speed": round(max_speed, 4),
        "sim_time_s": round(server.time, 4),
        "wall_time_s": round(wall, 3),
        "realtime_factor": round(server.time / wall, 3),
        "build_time_s": round(server.build_time_s, 3),
        "start_height_m": round(start_height, 3),
        "palm_distance_end_m": round(end["palm_distance_m"], 4),
        "hand_contacts_at_hold": held["hand_contacts"],
        "finger_tracking_error_rad": held["finger_tracking_error_rad"],
        "finger_torque_at_hold_Nm": held["finger_torque_Nm"],
        "thumb_opposed_rad": [round(v, 3) for v in thumb],
        "finger_close_rad": [round(v, 3) for v in fingers],
        "commands": server.counters(),
    }
    return result


def _measure(server, object_name, palm_point, p_WO0) -> dict:
    """Object height, palm distance, hand contacts and finger torques now."""
    plant = server.plant
    ctx = server.plant_context
    p_WO = server.object_pose(object_name).translation()
    p_WP = (server.frame_pose("hand_root") @ palm_point).translation()
    contacts = measures.hand_contacts(plant, ctx, server.handles.hand, server.handles.object_bodies[object_name])
    status = server.diagram.GetOutputPort("allegro_status").Eval(server.context)
    q_cmd = np.array(status.joint_position_commanded)
    q = np.array(status.joint_position_measured)
    tau = np.array(status.joint_torque_commanded)
    fingers = [i for i in range(16) if i not in (0, 4, 8)]  # flexion joints + thumb
    return {
        "object_z": float(p_WO[2]),
        "palm_distance_m": float(np.linalg.norm(p_WO - p_WP)),
        "hand_contacts": list(contacts.links),
        "contacts": contacts,
        "finger_tracking_error_rad": round(float(np.abs(q_cmd - q)[fingers].mean()), 4),
        "finger_torque_Nm": round(float(np.abs(tau)[fingers].mean()), 4),
        "object_moved_m": float(np.linalg.norm(p_WO - p_WO0)),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--object", choices=OBJECTS, default="sphere")
    parser.add_argument(
        "--mu",
        type=float,
        default=None,
        help="object Coulomb friction [-]; default 0.8 (sphere, cube) or, for the mustard, "
        "its model's own (-1: the SDF has none, so Drake's default 1.0)",
    )
    parser.add_argument("--controller", choices=("pd", "inverse_dynamics", "joint_stiffness"), default="pd")
    parser.add_argument("--config", default=None, help="scene YAML (default sim/scene.yaml)")
    parser.add_argument("--meshcat", action="store_true", help="show the scene in Meshcat")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    config = load_sim_config(args.config) if args.config else None
    mu = args.mu if args.mu is not None else (-1.0 if args.object == "mustard" else 0.8)
    result = run_check(args.object, mu, args.controller, config=config, meshcat=meshcat)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key in (
            "object",
            "mu",
            "controller",
            "grasped",
            "lifted",
            "lift_height_m",
            "max_object_speed",
            "sim_time_s",
            "wall_time_s",
            "realtime_factor",
        ):
            print(f"{key}: {result[key]}")
    return 0 if result["lifted"] else 1
