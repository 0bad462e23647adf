"""`synteleop finger-contacts`: the real video retargeted and simulated; finger-finger contacts as the README states.

The README (Benchmarks): in the simulation, over the whole video at 30 fps, no `vector` or `dexpilot` frame
brings two fingers into contact (least distance 2.62 and 1.57 mm, index-middle); the direct map does, in 8
frames (index-thumb, 0.10 mm deep).
"""

import json
import os

import pytest

from .conftest import require_shared

FRAMES = 45


def _check_consistent(result: dict, frames: int) -> None:
    """The summary's fields agree with each other."""
    assert result["frames"] == frames
    assert isinstance(result["frames_with_contact"], int) and isinstance(result["max_contacts"], int)
    assert 0 <= result["frames_with_contact"] <= frames
    assert all(isinstance(v, int) and 0 < v <= result["frames_with_contact"] for v in result["contact_pairs"].values())
    assert (result["frames_with_contact"] > 0) == (result["max_contacts"] > 0) == bool(result["contact_pairs"])
    # Every hand link has collision geometry within 5 cm of another finger's in the open hand: distances exist.
    assert result["min_distance_m"] == min(result["pair_min_distance_m"].values())
    assert 0 <= result["min_distance_frame"] < frames
    if result["frames_with_contact"]:
        # A contact point means touching geometry (distance <= 0 up to the contact solver's slack).
        assert result["min_distance_m"] < 1e-3
    # The simulated hand follows its commands (measured over the whole video: 0.013-0.034 rad mean error).
    assert 0 < result["hand_tracking_error_rad"] < 0.1


@pytest.mark.shared
@pytest.mark.parametrize("retargeter", ["vector", "direct"])
def test_finger_contacts_on_the_first_frames_of_the_real_video(retargeter, capsys):
    require_shared("drake_models/package.xml")
    video = require_shared("media/human_hand_video.mp4")
    from synteleop.cli import main

    argv = ["finger-contacts", "--retargeter", retargeter, "--video", str(video), "--max-frames", str(FRAMES)]
    assert main([*argv, "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    result = json.loads(out[-1])
    assert result["retargeter"] == retargeter
    _check_consistent(result, FRAMES)
    if retargeter == "vector":
        assert result["frames_with_contact"] == 0 and result["min_distance_m"] > 0
    # The human-readable summary comes first, with the same figures.
    assert out[0] == f"retargeter {retargeter}: {FRAMES} frames at 30 fps"
    assert out[1].startswith(f"frames with finger-finger contact: {result['frames_with_contact']} ")


@pytest.fixture(scope="module")
def video_track():
    """The whole real video tracked once (or the npz that $SYNTELEOP_VIDEO_LANDMARKS names)."""
    from synteleop.tracking import TrackResult, track_video

    path = os.environ.get("SYNTELEOP_VIDEO_LANDMARKS")
    if path and os.path.exists(path):
        return TrackResult.load(path)
    return track_video(require_shared("media/human_hand_video.mp4"))


@pytest.mark.slow
@pytest.mark.shared
@pytest.mark.parametrize("retargeter", ["vector", "dexpilot", "direct"])
def test_finger_contacts_over_the_whole_video(retargeter, video_track):
    require_shared("drake_models/package.xml")
    from synteleop.tools.finger_contacts import run_finger_contacts

    result = run_finger_contacts(retargeter, track=video_track)
    print(json.dumps(result))
    _check_consistent(result, video_track.frames)
    assert video_track.frames == 621
    if retargeter == "direct":
        # The control: the same check does find contacts, where the direct map puts index and thumb together.
        assert result["frames_with_contact"] > 0
        assert set(result["contact_pairs"]) == {"index-thumb"}
        assert result["min_distance_m"] < 0
    else:
        # The README's claim: no frame of the optimisation retargeters brings two fingers into contact.
        assert result["frames_with_contact"] == 0, result["contact_pairs"]
        assert result["contact_pairs"] == {}
        assert result["min_distance_m"] > 0
