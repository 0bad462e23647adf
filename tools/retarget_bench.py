"""Our vector / DexPilot retargeters side by side with dex-retargeting's, on the same frames, in one process.

    python -m synteleop.tools.retarget_bench --landmarks /tmp/video_landmarks.npz [--json] [--repeats N]

Frames are MediaPipe world landmarks (n, 21, 3) [m] (an npz written by
`synteleop angles VIDEO --save-landmarks`, or tracked once from the real video).
Both sides get the same human vectors: landmarks in the Allegro frame R of
`vector_retarget.human_points` (hand frame, fixed rotation, wrist at the
origin), unscaled; both scale by 1.6. Frames that `human_points` rejects (NaN/inf,
degenerate palm, e.g. a palm seen edge-on) are skipped and counted
(`frames_rejected_invalid`). dex-retargeting runs its shipped
Allegro-right `teleop` configs with the output low-pass filter off (ours has
none either; the service filters afterwards).

Timing: per frame, perf_counter_ns around our whole `VectorRetargeter.__call__`
(landmarks in, including the hand frame) and around dex-retargeting's
`SeqRetargeting.retarget` (its reference vectors precomputed, so its number
excludes that preprocessing). Error: the mean over frames and the four
wrist -> fingertip vectors of ||p_f(q) - 1.6 h_f|| [m], both sides evaluated with
our forward kinematics of Drake's model (dex-urdf's Allegro has the same
kinematics; the largest fingertip difference is reported as `fk_check_m`).
Penetration: the signed distances between collision geometries of different
fingers in Drake's model (SceneGraph query) over all solutions.
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from synteleop import shared
from synteleop.vector_retarget import (
    CHAIN_JOINTS,
    P_TIP,
    VectorRetargeter,
    load_retarget_config,
    read_allegro_chains,
    usable_human_points,
)

DEX_URDF_DIR = shared.shared_dir() / "peers" / "dex-urdf" / "robots" / "hands"
# dex-retargeting's human vector indices (its Allegro configs): vector = wrist -> thumb, index, middle, ring tips.
DEX_VECTOR_TASK = (4, 8, 12, 16)
# DexPilot: tip-tip pairs (origin j -> task i for fingers i < j), then wrist -> tips; fingers 1..4 = landmarks 4 i.
DEX_PILOT_ORIGIN = (8, 12, 16, 12, 16, 16, 0, 0, 0, 0)
DEX_PILOT_TASK = (4, 4, 4, 8, 8, 12, 4, 8, 12, 16)


def load_frames(landmarks: str | None) -> np.ndarray:
    """World landmarks (n, 21, 3) [m] of the detected frames: from an npz, else tracked from the real video."""
    from synteleop.tracking import TrackResult

    if landmarks:
        track = TrackResult.load(landmarks)
    else:
        from synteleop.tracking import track_video

        video = shared.real_video()
        if video is None:
            raise FileNotFoundError("no landmarks given and the real video is not in ../shared/media")
        track = track_video(video)
    return track.world[track.detected]


def _stats(ns: list[int]) -> dict:
    ms = np.asarray(ns, dtype=float) / 1e6
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99))}


def tip_vector_errors(chains, qs: np.ndarray, hps: np.ndarray, scaling: float = 1.6) -> np.ndarray:
    """Per frame mean ||p_f(q) - s h_f|| [m] over the four wrist -> fingertip vectors (our FK)."""
    from synteleop.vector_retarget import HUMAN_TIPS, AllegroKinematics

    kin = AllegroKinematics(chains)
    out = np.empty(len(qs))
    for i, (q, hp) in enumerate(zip(qs, hps, strict=True)):
        out[i] = np.linalg.norm(kin.points(q)[:, P_TIP] - scaling * hp[list(HUMAN_TIPS)], axis=1).mean()
    return out


def run_ours(name: str, frames: np.ndarray, chains, repeats: int = 3, synergies: int = 0) -> tuple[dict, np.ndarray]:
    config = dataclasses.replace(load_retarget_config(None, name), synergies=synergies)
    rt = VectorRetargeter(config, chains.lower, chains.upper, chains=chains)
    times, qs = [], None
    for rep in range(repeats + 1):  # the first pass warms up and gives the solutions
        rt.reset()
        out = []
        for f in frames:
            t0 = time.perf_counter_ns()
            q = rt(f, "right")
            t1 = time.perf_counter_ns()
            out.append(q)
            if rep:
                times.append(t1 - t0)
        if qs is None:
            qs = np.array(out)
    return _stats(times), qs


def _dex_available() -> str | None:
    try:
        import dex_retargeting  # noqa: F401
    except Exception as exc:  # ImportError, or its undeclared torch/six missing
        return f"skipped: dex-retargeting not installed ({type(exc).__name__}: {exc})"
    return None


def run_dex(kind: str, hps: np.ndarray, repeats: int = 3) -> tuple[dict, np.ndarray, float]:
    """Time dex-retargeting (kind "vector" or "dexpilot") on human points hps (n, 21, 3) in R; q in joint_0..15."""
    import dex_retargeting
    from dex_retargeting.retargeting_config import RetargetingConfig

    RetargetingConfig.set_default_urdf_dir(str(DEX_URDF_DIR))
    cfg_dir = Path(dex_retargeting.__file__).parent / "configs" / "teleop"
    cfg_file = cfg_dir / ("allegro_hand_right.yml" if kind == "vector" else "allegro_hand_right_dexpilot.yml")
    retargeting = RetargetingConfig.load_from_file(cfg_file, override={"low_pass_alpha": -1.0}).build()
    if kind == "vector":
        refs = hps[:, list(DEX_VECTOR_TASK)] - hps[:, [0]]
    else:
        refs = hps[:, list(DEX_PILOT_TASK)] - hps[:, list(DEX_PILOT_ORIGIN)]
    names = retargeting.joint_names
    order = [names.index(f"joint_{i}.0") for i in range(16)]
    times, qs = [], None
    for rep in range(repeats + 1):
        retargeting.reset()
        out = []
        for ref in refs:
            t0 = time.perf_counter_ns()
            q = retargeting.retarget(ref)
            t1 = time.perf_counter_ns()
            out.append(np.asarray(q, dtype=float)[order])
            if rep:
                times.append(t1 - t0)
        if qs is None:
            qs = np.array(out)
    # FK agreement of the two models: dex's own fingertip positions vs ours, for its last solution.
    robot = retargeting.optimizer.robot
    q_pin = np.zeros(robot.dof)
    q_pin[order] = qs[-1]
    robot.compute_forward_kinematics(q_pin)
    dex_tips = np.array([robot.get_link_pose(robot.get_link_index(f"link_{4 * c + 3}.0_tip"))[:3, 3] for c in range(4)])
    wrist = robot.get_link_pose(robot.get_link_index("wrist"))[:3, 3]
    from synteleop.vector_retarget import AllegroKinematics

    ours = AllegroKinematics(read_allegro_chains()).points(qs[-1])[:, P_TIP]
    fk_check = float(np.abs((dex_tips - wrist) - ours).max())
    return _stats(times), qs, fk_check


def finger_penetration(qs: np.ndarray, models_dir: str | None = None) -> dict:
    """Least signed distance [m] between collision geometries of different fingers over postures qs (n, 16)."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from synteleop.drake_models import ALLEGRO_RIGHT_SDF, make_parser

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    make_parser(plant, models_dir).AddModels(url=ALLEGRO_RIGHT_SDF)
    plant.WeldFrames(plant.world_frame(), plant.GetBodyByName("hand_root").body_frame())
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    sg_context = scene_graph.GetMyContextFromRoot(context)
    finger_of = {}
    for c, names in enumerate(CHAIN_JOINTS):
        for name in names:
            body = plant.GetJointByName(name).child_body()
            for gid in plant.GetCollisionGeometriesForBody(body):
                finger_of[gid] = c
    joints = [plant.GetJointByName(f"joint_{i}") for i in range(16)]
    least, frames_hit, worst_frame = np.inf, 0, -1
    pair_min: dict[tuple[int, int], float] = {}
    for i, q in enumerate(qs):
        for joint, value in zip(joints, q, strict=True):
            joint.set_angle(plant_context, float(value))
        query = scene_graph.get_query_output_port().Eval(sg_context)
        frame_min = np.inf
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.05):
            a, b = finger_of.get(pair.id_A), finger_of.get(pair.id_B)
            if a is None or b is None or a == b:
                continue
            key = (min(a, b), max(a, b))
            pair_min[key] = min(pair_min.get(key, np.inf), pair.distance)
            frame_min = min(frame_min, pair.distance)
        if frame_min < 0:
            frames_hit += 1
        if frame_min < least:
            least, worst_frame = frame_min, i
    names = ("index", "middle", "ring", "thumb")
    return {
        "min_distance_m": float(least),
        "frames_penetrating": frames_hit,
        "frames": len(qs),
        "worst_frame": worst_frame,
        "pair_min_m": {f"{names[a]}-{names[b]}": float(v) for (a, b), v in sorted(pair_min.items())},
    }


def retarget_vs_dex(frames_world: np.ndarray, repeats: int = 3, penetration: bool = True) -> dict:
    """Median/p99 ms per frame and mean fingertip-vector error [m] of ours and dex-retargeting's, and the ratios."""
    hps, keep = usable_human_points(frames_world, "right")
    frames_world = np.asarray(frames_world, dtype=float)[keep]
    result: dict = {"frames": len(frames_world), "frames_rejected_invalid": int((~keep).sum()), "scaling": 1.6}
    if not len(frames_world):
        result["error"] = "no usable frames"
        return result
    chains = read_allegro_chains()
    for name in ("vector", "dexpilot"):
        stats, qs = run_ours(name, frames_world, chains, repeats)
        errors = tip_vector_errors(chains, qs, hps)
        stats["tip_vector_error_m"] = float(errors.mean())
        if penetration:
            stats["penetration"] = finger_penetration(qs)
        result[f"ours_{name}"] = stats
    # Ours in the Allegro synergy space (k coefficients instead of 16 joints; no peer does this).
    for k in (1, 2, 3, 4):
        stats, qs = run_ours("vector", frames_world, chains, repeats, synergies=k)
        stats["tip_vector_error_m"] = float(tip_vector_errors(chains, qs, hps).mean())
        result[f"ours_vector_k{k}"] = stats
    skipped = _dex_available()
    if skipped:
        result["dex"] = skipped
        return result
    for name in ("vector", "dexpilot"):
        stats, qs, fk_check = run_dex(name, hps, repeats)
        stats["tip_vector_error_m"] = float(tip_vector_errors(chains, qs, hps).mean())
        stats["fk_check_m"] = fk_check
        if penetration:
            stats["penetration"] = finger_penetration(qs)
        result[f"dex_{name}"] = stats
        ours = result[f"ours_{name}"]
        result[f"ratio_{name}"] = {
            "median_speedup": stats["median_ms"] / ours["median_ms"],
            "p99_speedup": stats["p99_ms"] / ours["p99_ms"],
            "error_ratio": ours["tip_vector_error_m"] / stats["tip_vector_error_m"],
        }
    return result


def format_table(result: dict) -> str:
    lines = [
        f"{result['frames']} frames, scaling {result['scaling']}; {result['frames_rejected_invalid']} frames "
        "rejected (NaN/inf or degenerate hand) and skipped",
        f"{'retargeter':18s} {'median ms':>10s} {'p99 ms':>8s} {'tip err mm':>11s} {'min finger dist mm':>19s}",
    ]
    keys = ("ours_vector", "dex_vector", "ours_dexpilot", "dex_dexpilot") + tuple(
        f"ours_vector_k{k}" for k in range(1, 5)
    )
    for key in keys:
        row = result.get(key)
        if not isinstance(row, dict):
            continue
        pen = row.get("penetration", {}).get("min_distance_m", float("nan"))
        lines.append(
            f"{key:18s} {row['median_ms']:10.4f} {row['p99_ms']:8.4f} "
            f"{1e3 * row['tip_vector_error_m']:11.2f} {1e3 * pen:19.2f}"
        )
    if isinstance(result.get("dex"), str):
        lines.append(result["dex"])
    if "error" in result:
        lines.append(result["error"])
    for name in ("vector", "dexpilot"):
        ratio = result.get(f"ratio_{name}")
        if ratio:
            lines.append(
                f"{name}: dex/ours median {ratio['median_speedup']:.1f}x, p99 {ratio['p99_speedup']:.1f}x; "
                f"error ours/dex {ratio['error_ratio']:.3f}"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="retarget_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--landmarks", help="npz of world landmarks (synteleop angles --save-landmarks)")
    parser.add_argument("--repeats", type=int, default=3, help="timed passes over the frames")
    parser.add_argument("--no-penetration", action="store_true", help="skip the Drake geometry check")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    result = retarget_vs_dex(load_frames(args.landmarks), args.repeats, not args.no_penetration)
    print(json.dumps(result, indent=1) if args.json else format_table(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
