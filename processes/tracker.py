"""Hand tracker process: camera, video file or synthetic operator -> HAND_LANDMARKS and HAND_POSE.

Channels out: HAND_LANDMARKS (hand_landmarks_t, one per frame, also when no
hand is found: tracking_state LOST), HAND_POSE (hand_pose_t, the wrist's pose
in the camera frame from the same frame, valid or with the reason it was
rejected; see synteleop.camera), SYNTELEOP_STATUS (heartbeat).
Channels in: none.

    synteleop tracker --camera 0 [--intrinsics cam.yaml]
    synteleop tracker --video hand.mp4 [--fast]
    synteleop tracker --synthetic power_grasp [--close-at 8] [--noise-mm 2] [--dropout 0.02] [--wrist-path sweep]

The camera's intrinsics come from --intrinsics (`synteleop calibrate-camera`
writes them), else from the image size (synteleop.camera.default_intrinsics);
the synthetic operator's are its own pinhole's.

MediaPipe Hands runs with one hand by default; with `max_num_hands: 2` a
second hand whose box overlaps the first (IoU above `overlap_iou`) is dropped
as spurious. Handedness is corrected for a mirrored (selfie) or ordinary
camera with --mirrored.
"""

import argparse
import dataclasses
import logging
import sys
import time

import numpy as np

from synteleop import hand_kernel
from synteleop.camera import (
    CameraIntrinsics,
    PoseEstimate,
    WristPoseConfig,
    WristPoseEstimator,
    check_image_size,
    default_intrinsics,
    load_intrinsics,
)
from synteleop.channels import Channels
from synteleop.config import ConfigError, load_config
from synteleop.landmarks import NUM_LANDMARKS
from synteleop.synthetic_operator import WRIST_PATH_NAMES
from synteleop_lcm import hand_landmarks_t, hand_pose_t

from .runtime import ProcessRuntime, SimClock, add_common_arguments, channels_of, now_utime, setup_logging

log = logging.getLogger("synteleop.tracker")


@dataclasses.dataclass
class TrackerConfig:
    """Tracker settings (MediaPipe, pacing, synthetic operator)."""

    # MediaPipe landmark model: 0 lite, 1 full.
    model_complexity: int = 1
    # Hands MediaPipe looks for; with 2, an overlapping second hand is dropped.
    max_num_hands: int = 1
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    # Intersection-over-union of image boxes above which a second hand is spurious.
    overlap_iou: float = 0.3
    # Frame rate of the synthetic operator and of cameras that do not report one [Hz].
    fps: float = 30.0
    # Synthetic operator: landmark noise [mm] (Gaussian, per coordinate), dropout probability per frame.
    noise_mm: float = 0.0
    dropout: float = 0.0
    seed: int = 0
    # Publish HAND_POSE (the wrist's pose from each frame) beside HAND_LANDMARKS.
    publish_pose: bool = True
    # The pose solve's rejection bounds and filter (synteleop.camera.WristPoseConfig).
    wrist: WristPoseConfig = dataclasses.field(default_factory=WristPoseConfig)


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of the x-y bounding boxes of two landmark sets (21, 3) in image coordinates."""
    lo_a, hi_a = a[:, :2].min(axis=0), a[:, :2].max(axis=0)
    lo_b, hi_b = b[:, :2].min(axis=0), b[:, :2].max(axis=0)
    inter = np.clip(np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b), 0.0, None).prod()
    union = (hi_a - lo_a).prod() + (hi_b - lo_b).prod() - inter
    return float(inter / union) if union > 0 else 0.0


def drop_overlapping(detections: list, iou_threshold: float) -> list:
    """Keep the best-scoring hand and any other hand that does not overlap a kept one."""
    kept = []
    for det in detections:
        if all(box_iou(det.image, k.image) <= iou_threshold for k in kept):
            kept.append(det)
    return kept


def landmarks_message(
    frame_index: int,
    capture_utime: int,
    *,
    world: np.ndarray | None,
    image: np.ndarray | None,
    handedness: str = "right",
    score: float = 1.0,
    size: tuple[int, int] = (0, 0),
    source: str = "",
    utime: int | None = None,
) -> hand_landmarks_t:
    """A HAND_LANDMARKS message; world/image None means tracking lost."""
    msg = hand_landmarks_t()
    msg.utime = now_utime() if utime is None else utime
    msg.capture_utime = capture_utime
    msg.frame_index = frame_index
    tracking = world is not None and image is not None
    msg.tracking_state = hand_landmarks_t.TRACKING if tracking else hand_landmarks_t.LOST
    msg.handedness = {"right": hand_landmarks_t.RIGHT, "left": hand_landmarks_t.LEFT}.get(
        handedness, hand_landmarks_t.UNKNOWN
    )
    msg.score = float(score) if tracking else 0.0
    msg.image_width, msg.image_height = int(size[0]), int(size[1])
    zeros = [[0.0, 0.0, 0.0] for _ in range(NUM_LANDMARKS)]
    msg.image_landmarks = np.asarray(image, dtype=float).tolist() if tracking else zeros
    msg.world_landmarks = np.asarray(world, dtype=float).tolist() if tracking else zeros
    msg.source = source
    return msg


def pose_message(estimate: PoseEstimate, msg: hand_landmarks_t) -> hand_pose_t:
    """The HAND_POSE message of one frame's pose estimate, stamped like that frame's HAND_LANDMARKS `msg`."""
    out = hand_pose_t()
    out.utime, out.capture_utime, out.frame_index = msg.utime, msg.capture_utime, msg.frame_index
    out.valid, out.reject_reason = bool(estimate.valid), estimate.reason
    out.quality, out.reprojection_px = float(estimate.quality), float(estimate.reprojection_px)
    out.p_CH = np.asarray(estimate.p_CH, dtype=float).tolist()
    out.R_CH = np.asarray(estimate.R_CH, dtype=float).tolist()
    out.num_valid, out.num_rejected = int(estimate.num_valid), int(estimate.num_rejected)
    return out


class PoseSource:
    """Each frame's HAND_LANDMARKS -> its HAND_POSE, through one WristPoseEstimator made at the first frame, when
    the image size is known (a ConfigError there if given intrinsics are for another size)."""

    def __init__(self, config: WristPoseConfig, intrinsics: CameraIntrinsics | None):
        self.config, self.intrinsics, self.estimator = config, intrinsics, None

    def __call__(self, msg: hand_landmarks_t) -> hand_pose_t:
        if self.estimator is None:
            intrinsics = self.intrinsics or default_intrinsics(msg.image_width, msg.image_height)
            check_image_size(intrinsics, msg.image_width, msg.image_height)
            self.estimator = WristPoseEstimator(intrinsics, self.config)
        tracking = msg.tracking_state == hand_landmarks_t.TRACKING
        world = np.asarray(msg.world_landmarks, dtype=float) if tracking else None
        image = np.asarray(msg.image_landmarks, dtype=float) if tracking else None
        return pose_message(self.estimator.update(msg.capture_utime * 1e-6, world, image), msg)


def _intrinsics(args) -> CameraIntrinsics | None:
    """--intrinsics FILE, or the synthetic operator's pinhole, or None (the default from the image size)."""
    if args.intrinsics:
        return load_intrinsics(args.intrinsics)
    if args.synthetic:
        from synteleop.synthetic_operator import FOCAL_PX, IMAGE_SIZE

        width, height = IMAGE_SIZE
        return CameraIntrinsics(width, height, FOCAL_PX, FOCAL_PX, width / 2.0, height / 2.0)
    return None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--camera", help="camera index (OpenCV); a video file path is played as if it were a camera")
    src.add_argument("--video", help="video file")
    src.add_argument(
        "--synthetic", help="synthetic operator script (open, fist, peace, power, pinch, power_grasp, ...)"
    )
    parser.add_argument("--fast", action="store_true", help="video/synthetic: as fast as possible instead of real time")
    parser.add_argument("--mirrored", action="store_true", help="the camera image is mirrored (selfie view)")
    parser.add_argument(
        "--close-at", type=float, default=8.0, help="synthetic *_grasp scripts: close the hand at this time [s]"
    )
    parser.add_argument("--noise-mm", type=float, help="synthetic: landmark noise sigma [mm] (overrides config)")
    parser.add_argument("--dropout", type=float, help="synthetic: probability of a lost frame (overrides config)")
    parser.add_argument("--max-frames", type=int, help="stop after this many frames")
    parser.add_argument(
        "--intrinsics",
        help="camera intrinsics YAML (synteleop calibrate-camera) for the published wrist pose; '' or absent: "
        "the synthetic operator's pinhole, or a default from the camera's image size",
    )
    parser.add_argument(
        "--wrist-path", default="still", choices=WRIST_PATH_NAMES, help="synthetic: the wrist's path in the camera"
    )
    parser.add_argument(
        "--clock",
        choices=("wall", "sim"),
        default="wall",
        help="synthetic: pace the script by the wall clock, or by the simulation's (the utime of the iiwa's status "
        "messages), so the operator keeps step with the robot on a loaded host",
    )
    parser.add_argument(
        "--start-on",
        metavar="CHANNEL",
        choices=list(Channels().names()),
        help="synthetic: show the script's first posture until the first message on CHANNEL (a field of "
        "synteleop.channels.Channels), then start the script (e.g. iiwa_command: the operator starts when the arm does)",
    )
    add_common_arguments(parser)


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    if args.camera is not None and not str(args.camera).isdigit():
        args.video, args.camera = args.camera, None
    elif args.camera is not None:
        args.camera = int(args.camera)
    config = load_config(TrackerConfig, args.config)
    if args.noise_mm is not None:
        config.noise_mm = args.noise_mm
    if args.dropout is not None:
        config.dropout = args.dropout
    try:
        poses = PoseSource(config.wrist, _intrinsics(args)) if config.publish_pose else None
    except ConfigError as exc:
        print(f"tracker: --intrinsics: {exc}", file=sys.stderr)
        return 2
    hand_kernel.warm_up()  # the compiled hand math (synthetic hand, hand frame) loads now, not on the first frame
    rt = ProcessRuntime("tracker", args.lcm_url, channels=channels_of(args), duration=args.duration)
    rt.state = "running"
    try:
        if args.synthetic:
            frames = _synthetic_frames(args, config, rt)
        else:
            frames = _camera_frames(args, config)
        period = 1.0 / config.fps
        # A live camera paces itself; on the sim clock the frames wait for the simulation's time.
        paced = not args.fast and args.camera is None and not (args.synthetic and args.clock == "sim")
        start = time.monotonic()
        for frame_index, msg_fn, frame_period in frames:
            if not rt.running or (args.max_frames is not None and frame_index >= args.max_frames):
                break
            msg = msg_fn()
            rt.lcm.publish(rt.channels.hand_landmarks, msg.encode())
            rt.count("frames")
            rt.count("tracking" if msg.tracking_state == hand_landmarks_t.TRACKING else "lost")
            if poses is not None:
                pose = poses(msg)
                rt.lcm.publish(rt.channels.hand_pose, pose.encode())
                rt.count("poses" if pose.valid else "poses_rejected")
            rt.heartbeat()
            if paced:
                delay = start + (frame_index + 1) * (frame_period or period) - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
    except ConfigError as exc:  # intrinsics of another image size than the camera's
        print(f"tracker: --intrinsics: {exc}", file=sys.stderr)
        return 2
    finally:
        rt.state = "stopped"
        rt.heartbeat(force=True)
    log.info("tracker: %d frames published (%d lost)", rt.counters["frames"], rt.counters["lost"])
    return 0


class StartTrigger:
    """The frame index at which the synthetic operator's script starts: the first frame a start message arrived at."""

    def __init__(self, index: int | None = None):
        self.index = index  # None: not started yet

    def fire(self, index: int) -> None:
        """A start message arrived during frame `index`; only the first one counts (frame 0 included)."""
        if self.index is None:
            self.index = index

    def script_time(self, index: int, period: float) -> float:
        """Script time [s] of frame `index` at `period` seconds a frame: 0 until the start."""
        return 0.0 if self.index is None else (index - self.index) * period


def _clock_failed(clock: SimClock) -> None:
    if clock.failure:
        log.error("tracker: %s; stopping", clock.failure)
        raise SystemExit(1)


def _synthetic_frames(args, config: TrackerConfig, rt: ProcessRuntime):
    from synteleop.synthetic_operator import IMAGE_SIZE, SyntheticOperator, make_script, make_wrist_path

    op = SyntheticOperator(
        make_script(args.synthetic, close_at_s=args.close_at),
        noise_m=config.noise_mm / 1000.0,
        dropout=config.dropout,
        seed=config.seed,
        wrist=None if args.wrist_path == "still" else make_wrist_path(args.wrist_path),
    )
    period = 1.0 / config.fps
    trigger = StartTrigger(None if args.start_on else 0)
    index = 0  # the frame a start message arrives during (read by the subscription below)
    if args.start_on:
        rt.lcm.subscribe(rt.channels.names()[args.start_on], lambda _c, _d: trigger.fire(index))
    clock = SimClock(rt) if args.clock == "sim" else None
    sim_start = clock.wait_for(None) if clock is not None else None
    if clock is not None and sim_start is None:
        _clock_failed(clock)
        return
    t0 = now_utime()
    while True:
        if clock is not None:
            if clock.wait_for(sim_start + index * period) is None:
                _clock_failed(clock)
                return
        elif args.start_on:
            rt.drain(0.0)
        script_t = trigger.script_time(index, period)
        # Capture = when the frame is rendered (paced), or its nominal time in --fast mode (reproducible stamps).
        capture = t0 + int(round(index * period * 1e6)) if args.fast else now_utime()
        frame = op.frame(script_t)

        def build(frame=frame, capture=capture, index=index):
            return landmarks_message(
                index,
                capture,
                world=frame.world if frame.tracking else None,
                image=frame.image if frame.tracking else None,
                size=IMAGE_SIZE,
                source=f"synthetic:{args.synthetic}",
                utime=capture if args.fast else None,
            )

        yield index, build, period
        index += 1


def _camera_frames(args, config: TrackerConfig):
    import cv2

    from synteleop.tracking import MediaPipeHandTracker

    cap = cv2.VideoCapture(args.camera if args.camera is not None else str(args.video))
    if not cap.isOpened():
        raise SystemExit(
            f"tracker: cannot open {'camera ' + str(args.camera) if args.camera is not None else args.video}"
        )
    fps = cap.get(cv2.CAP_PROP_FPS) or config.fps
    source = f"camera:{args.camera}" if args.camera is not None else f"video:{args.video}"
    tracker = MediaPipeHandTracker(
        model_complexity=config.model_complexity,
        max_num_hands=config.max_num_hands,
        min_detection_confidence=config.min_detection_confidence,
        min_tracking_confidence=config.min_tracking_confidence,
        mirrored=args.mirrored,
    )
    try:
        index = 0
        while True:
            ok, image = cap.read()
            if not ok:
                return
            capture = now_utime()
            found = drop_overlapping(tracker.process(image), config.overlap_iou)
            best = found[0] if found else None
            size = (image.shape[1], image.shape[0])

            def build(best=best, capture=capture, index=index, size=size):
                if best is None:
                    return landmarks_message(index, capture, world=None, image=None, size=size, source=source)
                return landmarks_message(
                    index, capture, world=best.world, image=best.image, handedness=best.handedness,
                    score=best.score, size=size, source=source,
                )  # fmt: skip

            yield index, build, 1.0 / fps
            index += 1
    finally:
        cap.release()
        tracker.close()
