"""`synteleop calibrate-camera` on a checkerboard video rendered through known intrinsics."""

import json

import cv2
import numpy as np
import pytest

from synteleop import cli
from synteleop.camera import CameraIntrinsics, load_intrinsics
from synteleop.hand_pose import exp_rotation

TRUE = CameraIntrinsics(640, 480, 600.0, 606.0, 323.0, 236.0, [])
BOARD = (9, 6)  # inner corners
SQUARE_M = 0.025
SQUARE_PX, MARGIN_PX = 40, 40
# Tolerances of the recovered focal lengths and principal point [px] (0.3 % and 0.6 % of the image width).
FOCAL_TOL_PX, CENTRE_TOL_PX = 2.0, 4.0


def board_image() -> np.ndarray:
    """A (rows+1) x (cols+1) squares checkerboard with a white margin, 8-bit grey."""
    cols, rows = BOARD[0] + 1, BOARD[1] + 1
    img = np.full((rows * SQUARE_PX + 2 * MARGIN_PX, cols * SQUARE_PX + 2 * MARGIN_PX), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                y, x = MARGIN_PX + r * SQUARE_PX, MARGIN_PX + c * SQUARE_PX
                img[y : y + SQUARE_PX, x : x + SQUARE_PX] = 0
    return img


def render_board_video(path, poses: int = 10, seed: int = 0) -> None:
    """The board at 0.45-0.6 m, tilted up to 35 degrees, through TRUE, one frame per pose (MJPG .avi)."""
    rng = np.random.default_rng(seed)
    board = board_image()
    s = SQUARE_M / SQUARE_PX
    # Board pixels -> board plane [m], centred on the board.
    centre = np.array(board.shape[::-1]) / 2.0
    A = np.array([[s, 0, -centre[0] * s], [0, s, -centre[1] * s], [0, 0, 1.0]])
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (TRUE.width, TRUE.height))
    for _ in range(poses):
        w = rng.normal(size=3)
        R = exp_rotation(w / np.linalg.norm(w) * rng.uniform(0.2, 0.6))
        t = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), rng.uniform(0.45, 0.6)])
        H = TRUE.camera_matrix() @ np.column_stack([R[:, 0], R[:, 1], t]) @ A
        frame = cv2.warpPerspective(board, H, (TRUE.width, TRUE.height), flags=cv2.INTER_LINEAR, borderValue=128)
        writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
    writer.release()


@pytest.fixture(scope="module")
def board_video(tmp_path_factory):
    path = tmp_path_factory.mktemp("calib") / "board.avi"
    render_board_video(path)
    return path


def test_calibration_recovers_the_intrinsics(board_video, tmp_path, capsys):
    out = tmp_path / "cam.yaml"
    args = ["calibrate-camera", str(board_video), "--board", "9x6", "--square", str(SQUARE_M), "--out", str(out)]
    assert cli.main([*args, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames_used"] >= 8 and summary["rms_reprojection_px"] < 0.5
    intr = load_intrinsics(out)
    assert (intr.width, intr.height) == (TRUE.width, TRUE.height)
    assert intr.fx == pytest.approx(TRUE.fx, abs=FOCAL_TOL_PX)
    assert intr.fy == pytest.approx(TRUE.fy, abs=FOCAL_TOL_PX)
    assert intr.cx == pytest.approx(TRUE.cx, abs=CENTRE_TOL_PX)
    assert intr.cy == pytest.approx(TRUE.cy, abs=CENTRE_TOL_PX)
    assert len(intr.dist) == 5


@pytest.mark.parametrize("spec", ["9by6", "9x", "1x6", ""])
def test_bad_board_spec_is_one_line_naming_it(board_video, tmp_path, capsys, spec):
    args = [
        "calibrate-camera",
        str(board_video),
        "--board",
        spec,
        "--square",
        "0.025",
        "--out",
        str(tmp_path / "c.yaml"),
    ]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--board {spec!r}" in err


def test_too_few_boards_and_missing_video(board_video, tmp_path, capsys):
    out = str(tmp_path / "c.yaml")
    assert cli.main(["calibrate-camera", str(board_video), "--board", "7x4", "--square", "0.025", "--out", out]) == 2
    assert "found in 0 of" in capsys.readouterr().err
    assert cli.main(["calibrate-camera", str(tmp_path / "none.mp4"), "--board", "9x6", "--square", "0.025",
                     "--out", out]) == 2  # fmt: skip
    assert "no such video" in capsys.readouterr().err
