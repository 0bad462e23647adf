"""`synteleop finger-contacts`: the real video's first frames retargeted and simulated; the output is consistent."""

import json

import pytest

from .conftest import require_shared

FRAMES = 45


@pytest.mark.shared
@pytest.mark.parametrize("retargeter", ["vector", "direct"])
def test_finger_contacts_on_the_first_frames_of_the_real_video(retargeter, capsys):
    require_shared("drake_models/package.xml")
    video = require_shared("media/human_hand_video.mp4")
    from synteleop.cli import main

    assert (
        main(
            [
                "finger-contacts",
                "--retargeter",
                retargeter,
                "--video",
                str(video),
                "--max-frames",
                str(FRAMES),
                "--json",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out.strip().splitlines()
    result = json.loads(out[-1])
    assert result["retargeter"] == retargeter
    assert result["frames"] == FRAMES
    for key in ("frames_with_contact", "max_contacts"):
        assert isinstance(result[key], int) and 0 <= result[key] <= (FRAMES if key == "frames_with_contact" else 10**6)
    assert all(isinstance(v, int) and 0 < v <= result["frames_with_contact"] for v in result["contact_pairs"].values())
    assert (result["frames_with_contact"] > 0) == (result["max_contacts"] > 0) == bool(result["contact_pairs"])
    if result["min_distance_m"] is not None:
        assert result["min_distance_m"] == min(result["pair_min_distance_m"].values())
        assert 0 <= result["min_distance_frame"] < FRAMES
        # A contact point means touching geometry (distance <= 0 up to the contact solver's slack).
        if result["frames_with_contact"]:
            assert result["min_distance_m"] < 1e-3
    assert 0 <= result["hand_tracking_error_rad"] < 1.0
    # The human-readable summary comes first.
    assert out[0].startswith(f"retargeter {retargeter}: {FRAMES} frames")
