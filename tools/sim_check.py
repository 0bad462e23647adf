"""`synteleop sim-check`: the published grasp protocol, scripted, on the Drake simulation.

One preset object (sim.objects.object_preset) on the table. The arm flies the
experiment's own trajectory (sim.arm_plan.protocol_trajectory: G 0.6 m above the
object, descend, approach, hold 3 s, rise 0.2 m; solved with the one arm IK,
arm_plan.ArmIK), so this check's evidence speaks for the experiment and the
demo. During the hold the hand is scripted directly, without an operator:
  1. the thumb flexes (THUMB_FLEX_ROTATION: its tip stays above the table),
  2. rotates into opposition (solved by FK so its tip sits at the preset's
     thumb_tip_in_hand, the object's near side),
  3. the fingers close (power grasp), and the hand holds until the rise.
After the rise the arm holds for TAIL_S. Commands are lcmt_iiwa_command /
lcmt_allegro_command messages at 100 Hz fed through the queue clock (applied at
their utime), the path a replayed log takes. Grasp and lift are sim.measures'
definitions, as in the experiment: grasped = at least two digits touch the
object when the rise starts; lifted = the object ends > 0.1 m up and stays
within 0.1 m of the palm centre through the rise.

JSON fields: grasped, lifted, lift_height_m, max_object_speed [m/s, sampled
every 10 ms], sim_time_s, wall_time_s (the simulation loop only, not the
diagram build), realtime_factor = sim_time_s / wall_time_s, plus diagnostics
(build_time_s, start_height_m, contacts and finger error/torque at the rise
start, command counters).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import logging
import time

import numpy as np

from synteleop.robot import ALLEGRO_DIGIT_JOINTS, ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES, fingertip_spheres
from synteleop.sim import measures
from synteleop.sim.arm_plan import ArmIK, ScriptedTrajectory, protocol_trajectory
from synteleop.sim.config import SimConfig, load_sim_config
from synteleop.sim.objects import PRESET_SHAPES, object_preset

log = logging.getLogger(__name__)

COMMAND_PERIOD = 0.01  # command message period [s]
TAIL_S = 2.0  # held after the rise [s]
# The hand's script within the hold [s from its start]: thumb flexes, opposes; fingers close.
THUMB_FLEX_S, THUMB_OPPOSE_S, FINGERS_CLOSE_S = (0.0, 0.5), (0.5, 1.0), (1.0, 2.0)
# Thumb (joint_12..15) [rad]: retracted into the palm plane for the descent;
# then flexed with joint_12 low (the tip stays above the table), then rotated
# into opposition. The opposed posture is solved per object by FK so the
# thumb tip sits at GraspSpec.thumb_tip_in_hand (the object's near side).
THUMB_RETRACTED = (0.263, 0.0, 0.0, 0.0)
THUMB_FLEX_ROTATION = 0.3


def solve_thumb(control_plant, tip_in_hand, sphere) -> tuple[float, float, float, float]:
    """Thumb joints joint_12..15 [rad] putting the thumb's fingertip sphere centre (robot.FingertipSphere)
    at tip_in_hand (H) [m]."""
    return _solve_tip(
        control_plant,
        sphere,
        ("joint_12", "joint_13", "joint_14", "joint_15"),
        tip_in_hand,
        (0.8, 1.0, 1.0, 0.8),
    )


def solve_finger(control_plant, tip_in_hand, sphere) -> tuple[float, float, float]:
    """Middle-finger flexion joints joint_5..7 [rad] putting its fingertip sphere centre at tip_in_hand (H) [m]."""
    return _solve_tip(control_plant, sphere, ("joint_5", "joint_6", "joint_7"), tip_in_hand, (1.0, 0.8, 0.6))


def _solve_tip(control_plant, sphere, names, tip_in_hand, seed):
    from scipy.optimize import least_squares

    from synteleop.robot import HAND_FRAME

    context = control_plant.CreateDefaultContext()
    joints = [control_plant.GetJointByName(n) for n in names]
    lo = [j.position_lower_limits()[0] for j in joints]
    hi = [j.position_upper_limits()[0] for j in joints]
    frame_tip, p_tip = control_plant.GetFrameByName(sphere.link), sphere.center
    frame_H = control_plant.GetFrameByName(HAND_FRAME)

    def residual(q):
        for joint, value in zip(joints, q, strict=True):
            joint.set_angle(context, float(value))
        p = control_plant.CalcPointsPositions(context, frame_tip, np.reshape(p_tip, (3, 1)), frame_H)
        return p.ravel() - np.asarray(tip_in_hand)

    fit = least_squares(residual, seed, bounds=(lo, hi))
    if np.linalg.norm(fit.fun) > 2e-3:
        raise RuntimeError(f"{sphere.link} cannot reach {tip_in_hand} (residual {np.linalg.norm(fit.fun):.3f} m)")
    return tuple(float(v) for v in fit.x)


def _smooth(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def _hand_posture(fingers: tuple, thumb: tuple) -> np.ndarray:
    q = np.zeros(len(ALLEGRO_JOINT_NAMES))
    for digit in ("index", "middle", "ring"):
        q[list(ALLEGRO_DIGIT_JOINTS[digit][1:])] = fingers
    q[list(ALLEGRO_DIGIT_JOINTS["thumb"])] = thumb
    return q


class HandScript:
    """The scripted hand q(t) [rad, ALLEGRO_JOINT_NAMES order]: open, then thumb flex, opposition, fingers closed."""

    def __init__(self, control_plant, spec, hold_start_s: float, spheres: dict):
        thumb = solve_thumb(control_plant, spec.thumb_tip_in_hand, spheres["thumb"])
        fingers = spec.finger_close
        if spec.finger_tip_in_hand is not None:
            fingers = solve_finger(control_plant, spec.finger_tip_in_hand, spheres["middle"])
        self.thumb, self.fingers = thumb, fingers
        open_, flexed = (
            _hand_posture((0.0, 0.0, 0.0), THUMB_RETRACTED),
            _hand_posture((0.0, 0.0, 0.0), (THUMB_FLEX_ROTATION, *thumb[1:])),
        )
        opposed = _hand_posture((0.0, 0.0, 0.0), thumb)
        # (start [s], end [s], posture before, posture after); smoothstep in between.
        self._steps = [
            (hold_start_s + a, hold_start_s + b, q0, q1)
            for (a, b), q0, q1 in ((THUMB_FLEX_S, open_, flexed), (THUMB_OPPOSE_S, flexed, opposed),
                                   (FINGERS_CLOSE_S, opposed, _hand_posture(fingers, thumb)))
        ]  # fmt: skip

    def __call__(self, t: float) -> np.ndarray:
        t0, t1, q0, q1 = next((step for step in self._steps if t < step[1]), self._steps[-1])
        return q0 + (q1 - q0) * _smooth((t - t0) / (t1 - t0))


def _commands(t: float, q_arm, q_hand, channels) -> list:
    """The (channel, message) pair applied at t [s]; utime is t + 1 us (0 means "no message")."""
    from drake import lcmt_allegro_command, lcmt_iiwa_command

    iiwa, allegro = lcmt_iiwa_command(), lcmt_allegro_command()
    iiwa.utime = allegro.utime = int(round(t * 1e6)) + 1
    iiwa.num_joints, iiwa.joint_position = 7, [float(v) for v in q_arm]
    allegro.num_joints, allegro.joint_position = 16, [float(v) for v in q_hand]
    return [(channels.iiwa_command, iiwa), (channels.allegro_command, allegro)]


def _start_at(server, q_arm, q_hand, record) -> None:
    """Put the robot where the scripts start, so nothing jumps at t = 0."""
    context = server.plant_context
    for names, values in ((IIWA_JOINT_NAMES, q_arm), (ALLEGRO_JOINT_NAMES, q_hand)):
        for name, q in zip(names, values, strict=True):
            server.plant.GetJointByName(name).set_angle(context, float(q))
    server.simulator.Initialize()
    if record is not None:
        record["initial_positions"] = np.array(server.plant.GetPositions(context))
        record["messages"] = []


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
    from synteleop.sim.server import build_simulation

    config = dc.replace(config or load_sim_config())
    config.controller = dc.replace(config.controller, type=controller)
    spec = object_preset(object_name, mu)
    config.objects = [spec.object]
    server = build_simulation(config, meshcat=meshcat, command_source="queue")
    p_WO0 = server.object_pose(object_name).translation().copy()
    path = dc.replace(protocol_trajectory(), object_xyz=[float(v) for v in p_WO0])
    arm = ScriptedTrajectory(ArmIK(server.control_plant, spec.center_in_hand), path)
    spheres = fingertip_spheres(config.drake_models)
    hand = HandScript(server.control_plant, spec, path.rise_start - path.hold_s, spheres)
    _start_at(server, arm(0.0), hand(0.0), record)

    steps = int(round((path.duration + TAIL_S) / COMMAND_PERIOD))
    max_speed, at_rise, palm_distances = 0.0, None, []
    wall_start = time.perf_counter()
    for k in range(steps):
        t = round(k * COMMAND_PERIOD, 6)
        if at_rise is None and t >= path.rise_start - 1e-9:
            at_rise = _measure(server, object_name, p_WO0)
        batch = _commands(t, arm(t), hand(t), config.lcm.channels)
        if record is not None:
            record["messages"].extend(batch)
        server.advance_to(t + COMMAND_PERIOD, batch)
        max_speed = max(max_speed, float(np.linalg.norm(server.object_velocity(object_name).translational())))
        if t + COMMAND_PERIOD >= path.rise_start:
            palm_distances.append(_measure(server, object_name, p_WO0, contacts=False)["palm_distance_m"])
    wall = time.perf_counter() - wall_start
    if record is not None:
        record["end_time"] = server.time
        record["final_state"] = server.state()
    end = _measure(server, object_name, p_WO0, contacts=False)
    return _result(object_name, mu, controller, server, wall, path, at_rise, end, palm_distances, hand, max_speed)


def _result(object_name, mu, controller, server, wall, path, at_rise, end, palm_distances, hand, max_speed) -> dict:
    lift = end["object_rise_m"]
    return {
        "object": object_name,
        "mu": mu,
        "controller": controller,
        "grasped": measures.grasped(at_rise["contacts"]),
        "lifted": measures.lifted(lift, palm_distances),
        "lift_height_m": round(float(lift), 4),
        "max_object_speed": round(max_speed, 4),
        "sim_time_s": round(server.time, 4),
        "wall_time_s": round(wall, 3),
        "realtime_factor": round(server.time / wall, 3),
        "build_time_s": round(server.build_time_s, 3),
        "start_height_m": round(path.start_height, 3),
        "palm_distance_end_m": round(end["palm_distance_m"], 4),
        "hand_contacts_at_rise": at_rise["hand_contacts"],
        "finger_tracking_error_rad": at_rise["finger_tracking_error_rad"],
        "finger_torque_at_rise_Nm": at_rise["finger_torque_Nm"],
        "thumb_opposed_rad": [round(v, 3) for v in hand.thumb],
        "finger_close_rad": [round(v, 3) for v in hand.fingers],
        "commands": server.counters(),
    }


def _measure(server, object_name, p_WO0, *, contacts: bool = True) -> dict:
    """Object rise [m], palm distance [m] and, with contacts, hand contacts and finger torques now."""
    p_WO = server.object_pose(object_name).translation()
    out = {
        "object_rise_m": float(p_WO[2] - p_WO0[2]),
        "palm_distance_m": float(np.linalg.norm(p_WO - measures.palm_center_W(server.frame_pose("hand_root")))),
    }
    if not contacts:
        return out
    found = measures.hand_contacts(
        server.plant, server.plant_context, server.handles.hand, server.handles.object_bodies[object_name]
    )
    status = server.diagram.GetOutputPort("allegro_status").Eval(server.context)
    q_cmd, q = np.array(status.joint_position_commanded), np.array(status.joint_position_measured)
    tau = np.array(status.joint_torque_commanded)
    fingers = [i for i in range(16) if i not in (0, 4, 8)]  # flexion joints + thumb
    return out | {
        "hand_contacts": list(found.links),
        "contacts": found,
        "finger_tracking_error_rad": round(float(np.abs(q_cmd - q)[fingers].mean()), 4),
        "finger_torque_Nm": round(float(np.abs(tau)[fingers].mean()), 4),
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--object", choices=PRESET_SHAPES, default="sphere")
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
