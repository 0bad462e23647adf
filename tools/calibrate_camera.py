"""`synteleop calibrate-camera VIDEO --board COLSxROWS --square M --out cam.yaml`: a camera's intrinsics.

OpenCV's checkerboard calibration: `findChessboardCorners` on up to
`--frames` frames spread evenly over the video, `cornerSubPix` on each board
found, then `calibrateCamera` (k1, k2, p1, p2, k3). COLSxROWS counts the
board's inner corners (a board of 10 x 7 squares has 9x6). Prints the frames
used and the RMS reprojection error [px], and writes the intrinsics YAML that
`synteleop wrist --intrinsics` reads (camera.CameraIntrinsics).
"""

import argparse
import json
import re
import sys
from pathlib import Path

import cv2
import numpy as np

from synteleop.camera import CameraIntrinsics, save_intrinsics

MIN_BOARDS = 5  # boards needed for a calibration of 4 intrinsics and 5 distortion coefficients
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)


class CalibrationError(ValueError):
    """The calibration cannot be made; the message says why."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("video", help="a video of a checkerboard seen from several angles")
    parser.add_argument("--board", required=True, help="inner corners per row and column, COLSxROWS (e.g. 9x6)")
    parser.add_argument("--square", type=float, required=True, help="the squares' side [m]")
    parser.add_argument("--out", required=True, help="write the intrinsics YAML here")
    parser.add_argument("--frames", type=int, default=30, help="frames to look for the board in, spread over the video")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def parse_board(spec: str) -> tuple[int, int]:
    """'9x6' -> (9, 6): inner corners per row (columns) and per column (rows), each at least 2."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", spec or "")
    if not match or min(int(match[1]), int(match[2])) < 2:
        raise CalibrationError(f"--board {spec!r}: expected COLSxROWS inner corners, each >= 2, e.g. 9x6")
    return int(match[1]), int(match[2])


def sample_frames(path: str | Path, count: int) -> tuple[list[np.ndarray], tuple[int, int]]:
    """Up to `count` grey frames spread evenly over the video, and its (width, height)."""
    if not Path(path).is_file():
        raise CalibrationError(f"no such video: {path}")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise CalibrationError(f"OpenCV cannot open {path}")
    try:
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        wanted = set(np.unique(np.linspace(0, max(total - 1, 0), max(count, 1)).round().astype(int)).tolist())
        frames, index = [], 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if index in wanted:
                frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
            index += 1
    finally:
        cap.release()
    if not frames:
        raise CalibrationError(f"{path}: no frames could be read")
    height, width = frames[0].shape
    return frames, (width, height)


def board_points(board: tuple[int, int], square_m: float) -> np.ndarray:
    """The board's inner corners (cols * rows, 3) [m] in its own plane (z = 0), row by row."""
    cols, rows = board
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return np.hstack([grid, np.zeros((len(grid), 1))]).astype(np.float32)


def find_corners(frames: list[np.ndarray], board: tuple[int, int]) -> list[np.ndarray]:
    """Sub-pixel inner corners (n, 1, 2) of every frame where the whole board is found."""
    found = []
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
    for grey in frames:
        ok, corners = cv2.findChessboardCorners(grey, board, flags)
        if ok:
            found.append(cv2.cornerSubPix(grey, corners, (11, 11), (-1, -1), SUBPIX_CRITERIA))
    return found


def calibrate(frames: list[np.ndarray], size: tuple[int, int], board: tuple[int, int], square_m: float):
    """(CameraIntrinsics, RMS reprojection error [px], boards used) from grey frames of a checkerboard."""
    corners = find_corners(frames, board)
    if len(corners) < MIN_BOARDS:
        raise CalibrationError(
            f"the {board[0]}x{board[1]} board was found in {len(corners)} of {len(frames)} frames; "
            f"at least {MIN_BOARDS} are needed (check --board: inner corners, not squares)"
        )
    objects = [board_points(board, square_m)] * len(corners)
    rms, K, dist, _, _ = cv2.calibrateCamera(objects, corners, size, None, None)
    intr = CameraIntrinsics(size[0], size[1], float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                            [float(d) for d in np.ravel(dist)[:5]])  # fmt: skip
    return intr, float(rms), len(corners)


def run(args: argparse.Namespace) -> int:
    try:
        board = parse_board(args.board)
        if not args.square > 0:
            raise CalibrationError(f"--square {args.square}: must be a positive length [m]")
        frames, size = sample_frames(args.video, args.frames)
        intr, rms, used = calibrate(frames, size, board, args.square)
    except CalibrationError as exc:
        print(f"synteleop calibrate-camera: error: {exc}", file=sys.stderr)
        return 2
    save_intrinsics(intr, args.out)
    summary = {"frames_searched": len(frames), "frames_used": used, "rms_reprojection_px": rms,
               "width": intr.width, "height": intr.height, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx,
               "cy": intr.cy, "dist": intr.dist, "out": str(args.out)}  # fmt: skip
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"board found in {used} of {len(frames)} frames searched; RMS reprojection error {rms:.3f} px")
        print(f"fx {intr.fx:.1f}, fy {intr.fy:.1f}, cx {intr.cx:.1f}, cy {intr.cy:.1f} px; wrote {args.out}")
    return 0
