"""Finger-finger contact in the Drake simulation while the real video is retargeted.

    synteleop finger-contacts [--retargeter vector|dexpilot|direct] [--video PATH] [--max-frames N] [--json]

The video is tracked once (MediaPipe, `synteleop.tracking.track_video`); every
frame goes through the retargeting service's own step
(`RetargetCore.step`: retargeter, One Euro filter, rate limit, clamp) with
the frame's time stamp i / fps, and its Allegro command drives the simulation
of sim/scene.yaml in queue mode (`build_simulation(..., command_source="queue")`,
`advance_to`): the command of frame i applies at t_i, then the simulation runs
to t_(i+1). The scene's objects are removed and the arm holds its initial
posture (a constant IIWA_COMMAND every frame), so only the hand moves.

After each frame: the point contacts between two Allegro bodies on different
fingers (index, middle, ring, thumb; the palm is not a finger), from the
plant's contact results, and the least signed distance [m] between the
collision geometries of different fingers (SceneGraph
ComputeSignedDistancePairwiseClosestPoints within 5 cm; pairs the scene
filters out cannot touch and are not reported, see sim/README.md). Prints a
summary and, with --json, one JSON object as the last line.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

FINGERS = ("index", "middle", "ring", "thumb")
# Signed distances beyond this [m] are not computed (reported as "> 0.05").
QUERY_DISTANCE_M = 0.05


def _finger_of_bodies(plant, hand) -> dict:
    """Body index -> finger index (0 index .. 3 thumb) for the Allegro links link_0 .. link_15 of `hand`."""
    finger = {}
    for i in range(16):
        finger[plant.GetBodyByName(f"link_{i}", hand).index()] = i // 4
    return finger


def run_finger_contacts(
    retargeter: str = "vector", video: str | Path | None = None, max_frames: int | None = None, track=None
) -> dict:
    """Retarget the video's frames through RetargetCore and simulate them; per-frame finger-finger contact counts.

    `track`: a TrackResult to use instead of tracking `video` (None: the shared real video).
    Returns frames, frames_with_contact, contact_pairs {"a-b": frames}, max_contacts (in one frame),
    min_distance_m, min_distance_frame, pair_min_distance_m {"a-b": m}, fps, the retargeter,
    hand_tracking_error_rad (mean |q_sim - q_command| over joints and frames, after each frame) and
    landmarks_rejected (detected frames with unusable landmarks, e.g. a degenerate palm: the step holds
    the last command, as for a lost frame).
    """
    from synteleop.processes.arm import iiwa_command
    from synteleop.processes.retarget import command_message
    from synteleop.retarget_core import LandmarksSample

    track = track if track is not None else _track(video, max_frames)
    n = track.frames if max_frames is None else min(track.frames, max_frames)
    fps = float(track.fps) if track.fps and track.fps > 0 else 30.0
    server, core, q_arm = _hand_only_simulation(retargeter)
    channels = server.config.lcm.channels
    tally = _Tally(server)
    empty = np.zeros((21, 3))
    for i in range(n):
        t = i / fps
        utime = int(round(t * 1e6))
        tracking = bool(track.detected[i])
        world = track.world[i] if tracking else empty
        image = track.image[i] if tracking else empty
        sample = LandmarksSample(t, tracking, world, image, track.width, track.height, str(track.handedness[i]))
        out = core.step(sample)
        batch = [
            (channels.iiwa_command, iiwa_command(utime, q_arm)),
            (channels.allegro_command, command_message(utime, out.command)),
        ]
        server.advance_to((i + 1) / fps, batch)
        tally.frame(i, out.command)
    return tally.summary(retargeter, n, fps, core.landmarks_rejected)


def _track(video, max_frames):
    """MediaPipe over `video` (None: the shared real video)."""
    from synteleop import shared
    from synteleop.tracking import track_video

    video = video or shared.real_video()
    if video is None:
        raise FileNotFoundError("no --video given and the real video is not in the shared folder")
    return track_video(video, max_frames=max_frames)


def _hand_only_simulation(retargeter: str):
    """The default scene without objects in queue mode, the hand open, and the retargeting core; returns
    (server, core, the arm's held posture [rad])."""
    from synteleop.allegro_map import AllegroLimits
    from synteleop.retarget_core import RetargetConfig, RetargetCore
    from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.scene import joint_limits
    from synteleop.sim.server import build_simulation
    from synteleop.synergies import default_basis

    config = load_sim_config()
    config.objects = []
    server = build_simulation(config, command_source="queue")
    plant, hand = server.plant, server.handles.hand
    lower, upper = joint_limits(plant, ALLEGRO_JOINT_NAMES)
    core = RetargetCore(RetargetConfig(retargeter=retargeter), default_basis(), AllegroLimits(lower, upper))
    q_arm = np.array([config.initial_arm.get(name, 0.0) for name in IIWA_JOINT_NAMES])
    for i, q in enumerate(core.open_command):
        plant.GetJointByName(ALLEGRO_JOINT_NAMES[i], hand).set_angle(server.plant_context, float(q))
    server.simulator.Initialize()
    return server, core, q_arm


class _Tally:
    """Finger-finger contacts and least distances per frame, and how well the hand tracked its commands."""

    def __init__(self, server):
        from synteleop.robot import ALLEGRO_JOINT_NAMES

        self.server = server
        plant, hand = server.plant, server.handles.hand
        self.finger_of_body = _finger_of_bodies(plant, hand)
        self.finger_of_geometry = {
            gid: finger
            for body_index, finger in self.finger_of_body.items()
            for gid in plant.GetCollisionGeometriesForBody(plant.get_body(body_index))
        }
        self.hand_q = [plant.GetJointByName(name, hand) for name in ALLEGRO_JOINT_NAMES]
        self.tracking_error, self.frames_hit, self.max_contacts = [], 0, 0
        self.pair_frames: dict[str, int] = {}
        self.pair_min: dict[str, float] = {}
        self.least, self.least_frame = np.inf, -1

    def frame(self, i: int, command) -> None:
        """Count frame i's contacts and distances, and the hand's error to `command` [rad]."""
        server = self.server
        q_hand = np.array([joint.get_angle(server.plant_context) for joint in self.hand_q])
        self.tracking_error.append(float(np.abs(q_hand - command).mean()))
        self._contacts(server.plant.get_contact_results_output_port().Eval(server.plant_context))
        scene_graph = server.handles.scene_graph
        query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(server.context))
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(QUERY_DISTANCE_M):
            a, b = self.finger_of_geometry.get(pair.id_A), self.finger_of_geometry.get(pair.id_B)
            if a is None or b is None or a == b:
                continue
            name = _pair_name(a, b)
            self.pair_min[name] = min(self.pair_min.get(name, np.inf), float(pair.distance))
            if pair.distance < self.least:
                self.least, self.least_frame = float(pair.distance), i

    def _contacts(self, results) -> None:
        hit_pairs, contacts = set(), 0
        for k in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(k)
            a, b = self.finger_of_body.get(info.bodyA_index()), self.finger_of_body.get(info.bodyB_index())
            if a is None or b is None or a == b:
                continue
            contacts += 1
            hit_pairs.add(_pair_name(a, b))
        if contacts:
            self.frames_hit += 1
            self.max_contacts = max(self.max_contacts, contacts)
            for name in hit_pairs:
                self.pair_frames[name] = self.pair_frames.get(name, 0) + 1

    def summary(self, retargeter: str, n: int, fps: float, landmarks_rejected: int) -> dict:
        return {
            "retargeter": retargeter,
            "frames": n,
            "fps": fps,
            "frames_with_contact": self.frames_hit,
            "max_contacts": self.max_contacts,
            "contact_pairs": dict(sorted(self.pair_frames.items())),
            "min_distance_m": float(self.least) if np.isfinite(self.least) else None,
            "min_distance_frame": self.least_frame,
            "pair_min_distance_m": dict(sorted(self.pair_min.items())),
            "hand_tracking_error_rad": float(np.mean(self.tracking_error)) if self.tracking_error else None,
            "landmarks_rejected": landmarks_rejected,
        }


def _pair_name(a: int, b: int) -> str:
    return f"{FINGERS[min(a, b)]}-{FINGERS[max(a, b)]}"


def format_summary(result: dict) -> str:
    least = result["min_distance_m"]
    least_text = f"{1e3 * least:.2f} mm (frame {result['min_distance_frame']})" if least is not None else "> 50 mm"
    lines = [
        f"retargeter {result['retargeter']}: {result['frames']} frames at {result['fps']:g} fps",
        f"frames with finger-finger contact: {result['frames_with_contact']} (at most {result['max_contacts']} "
        "contact points in one frame)",
        f"min signed distance between fingers: {least_text}",
        f"mean |q_sim - q_command| after each frame: {result['hand_tracking_error_rad']:.4f} rad",
        f"detected frames rejected (NaN/inf or degenerate hand, command held): {result['landmarks_rejected']}",
    ]
    if result["contact_pairs"]:
        lines.append("contact frames per pair: " + ", ".join(f"{k} {v}" for k, v in result["contact_pairs"].items()))
    if result["pair_min_distance_m"]:
        lines.append(
            "min distance per pair [mm]: "
            + ", ".join(f"{k} {1e3 * v:.2f}" for k, v in result["pair_min_distance_m"].items())
        )
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--retargeter", choices=("vector", "dexpilot", "direct"), default="vector")
    parser.add_argument("--video", help="video to track (default: the shared real video)")
    parser.add_argument("--max-frames", type=int, default=None, help="only the first N frames")
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    result = run_finger_contacts(args.retargeter, args.video, args.max_frames)
    print(format_summary(result))
    if args.json:
        print(json.dumps(result))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="finger_contacts", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
