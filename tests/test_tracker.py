"""The synthetic tracker's start trigger (--start-on): the first start message fixes the script's frame 0."""

import pytest

from synteleop.processes.tracker import StartTrigger

PERIOD = 1.0 / 30.0  # [s] a frame


def test_a_start_at_frame_0_is_kept():
    trigger = StartTrigger()
    trigger.fire(0)
    trigger.fire(3)  # the start channel keeps publishing
    assert trigger.index == 0
    assert trigger.script_time(5, PERIOD) == pytest.approx(5 * PERIOD)


def test_the_script_waits_for_the_first_start():
    trigger = StartTrigger()
    assert trigger.script_time(7, PERIOD) == 0.0
    trigger.fire(7)
    trigger.fire(8)
    assert trigger.script_time(7, PERIOD) == 0.0
    assert trigger.script_time(10, PERIOD) == pytest.approx(3 * PERIOD)


def test_without_start_on_the_script_starts_at_frame_0():
    assert StartTrigger(0).script_time(4, PERIOD) == pytest.approx(4 * PERIOD)


# ---------------------------------------------------------------- HAND_POSE from the synthetic camera


def test_the_sweep_path_starts_at_rest_and_moves_within_its_bounds():
    import numpy as np

    from synteleop.synthetic_operator import P_CAMERA_WRIST, R_CAMERA_HAND, make_wrist_path

    sweep = make_wrist_path("sweep", period_s=8.0)
    R0, p0 = sweep(0.0)
    assert np.allclose(R0, R_CAMERA_HAND) and np.allclose(p0, P_CAMERA_WRIST)
    offsets = np.array([sweep(t)[1] - P_CAMERA_WRIST for t in np.linspace(0.0, 8.0, 161)])
    assert np.allclose(np.abs(offsets).max(axis=0), [0.08, 0.05, 0.10], atol=2e-3)
    with pytest.raises(ValueError, match="unknown wrist path"):
        make_wrist_path("zigzag")


def test_the_tracker_publishes_the_synthetic_wrist_pose(lcm_url):
    """`synteleop tracker --synthetic open --wrist-path sweep`: one HAND_POSE per HAND_LANDMARKS frame, stamped
    like it, valid, and on the rendered path (noise-free landmarks; the filter's lag bounds the error)."""
    import subprocess
    import sys

    import numpy as np

    from synteleop.synthetic_operator import make_wrist_path
    from synteleop_lcm import hand_landmarks_t, hand_pose_t

    from .conftest import BackgroundLcm, stop_process, wait_until

    frames = 150
    bus = BackgroundLcm(lcm_url)
    poses, landmarks = [], []
    bus._lcm.subscribe("HAND_POSE", lambda _c, d: poses.append(hand_pose_t.decode(d)))
    bus._lcm.subscribe("HAND_LANDMARKS", lambda _c, d: landmarks.append(hand_landmarks_t.decode(d)))
    bus.start()
    argv = [sys.executable, "-m", "synteleop.cli", "tracker", "--lcm-url", lcm_url, "--synthetic", "open",
            "--wrist-path", "sweep", "--max-frames", str(frames)]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert wait_until(lambda: proc.poll() is not None, 60), "tracker did not finish"
        assert proc.returncode == 0, proc.stdout.read()
        assert wait_until(lambda: len(poses) >= frames and len(landmarks) >= frames, 10), (len(poses), len(landmarks))
    finally:
        stop_process(proc)
        bus.close()
    assert [p.frame_index for p in poses] == [m.frame_index for m in landmarks] == list(range(frames))
    assert all(p.capture_utime == m.capture_utime for p, m in zip(poses, landmarks, strict=True))
    assert all(p.valid and p.reject_reason == "" for p in poses), {p.reject_reason for p in poses}
    sweep = make_wrist_path("sweep")
    t0 = poses[0].capture_utime
    # Frame i renders script time i / 30 s (paced); compare against the path at that time.
    errors = [np.linalg.norm(np.array(p.p_CH) - sweep(i / 30.0)[1]) for i, p in enumerate(poses)]
    assert np.median(errors) < 0.01, np.median(errors)
    travel = np.ptp([p.p_CH for p in poses], axis=0)
    assert travel[0] > 0.1, travel  # the sweep's 16 cm left-right travel is seen
    assert t0 > 0


def test_a_missing_intrinsics_file_is_one_line_and_exit_2(capsys):
    from synteleop import cli

    assert cli.main(["tracker", "--synthetic", "open", "--intrinsics", "/no/such/cam.yaml", "--max-frames", "1"]) == 2
    assert "tracker: --intrinsics: /no/such/cam.yaml: no such intrinsics file" in capsys.readouterr().err


def test_intrinsics_of_another_image_size_are_one_line_and_exit_2(tmp_path, capsys, lcm_url):
    """The synthetic camera is 640x480: a 1280x720 calibration would scale every landmark wrongly."""
    from synteleop import cli
    from synteleop.camera import CameraIntrinsics, save_intrinsics

    path = tmp_path / "hd.yaml"
    save_intrinsics(CameraIntrinsics(1280, 720, 900.0, 900.0, 640.0, 360.0, []), path)
    args = ["tracker", "--synthetic", "open", "--intrinsics", str(path), "--max-frames", "3", "--fast",
            "--lcm-url", lcm_url]  # fmt: skip
    assert cli.main(args) == 2
    assert "tracker: --intrinsics: intrinsics are for 1280x720, the input is 640x480" in capsys.readouterr().err
