"""Landmarks -> angles against the synthetic hand (ground truth) and on bad input."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from synteleop.hand_angles import InvalidLandmarksError, landmarks_to_angles, landmarks_to_angles_batch
from synteleop.joints import HUMAN_JOINT_NAMES, JOINT_INDEX
from synteleop.landmarks import image_to_metric
from synteleop.synthetic_hand import forward_kinematics, project_to_image, random_rotations, sample_postures
from synteleop.tools.roundtrip_tool import roundtrip_errors


def test_joint_names_are_the_documented_twenty():
    assert len(HUMAN_JOINT_NAMES) == 20
    assert HUMAN_JOINT_NAMES[:4] == ("thumb_cmc_rotation", "thumb_cmc_abduction", "thumb_mcp", "thumb_ip")
    assert HUMAN_JOINT_NAMES[4:8] == ("index_mcp", "index_pip", "index_dip", "index_abduction")
    assert HUMAN_JOINT_NAMES[-1] == "little_abduction"


# The README calls the synthetic hand the exact inverse (its roundtrip table: 0.000 deg without noise). Exact here
# means to floating-point rounding: the largest error over its 5000 postures is 1.1e-14 rad (`synteleop roundtrip
# --json --noise-mm 0`: max_deg 6.4e-13), so 1e-12 rad.
EXACT_RAD = 1e-12


def test_roundtrip_without_noise_is_exact():
    err, valid = roundtrip_errors(5000, 0.0, seed=0)  # the README table's run (`synteleop roundtrip`)
    assert valid.all()
    assert err.max() < EXACT_RAD, err.max()


@pytest.mark.parametrize(
    "noise_mm, median_deg, p95_deg, rejected",
    [(2.0, 4.9, 18.0, 0.0), (5.0, 13.8, 55.9, 0.0058)],
)
def test_roundtrip_with_noise_gives_the_readme_table(noise_mm, median_deg, p95_deg, rejected):
    """The README's roundtrip rows (`synteleop roundtrip`: 5000 postures per level, seed 0), to their printed digits."""
    err, valid = roundtrip_errors(5000, noise_mm / 1000.0, seed=0)
    deg = np.degrees(err[valid])
    assert np.median(deg) == pytest.approx(median_deg, abs=0.05)
    assert np.percentile(deg, 95) == pytest.approx(p95_deg, abs=0.05)
    assert 1.0 - valid.mean() == pytest.approx(rejected, abs=0.00005)


@pytest.mark.parametrize("handedness", ["right", "left"])
def test_both_hands_give_the_same_angles(handedness):
    rng = np.random.default_rng(3)
    q = sample_postures(rng, 50)
    points = forward_kinematics(q, rotation=random_rotations(rng, 50), handedness=handedness)
    angles, valid = landmarks_to_angles_batch(points, handedness)
    assert valid.all()
    np.testing.assert_allclose(angles, q, rtol=0, atol=EXACT_RAD)


def test_wrong_handedness_flips_flexion_sign():
    q = np.zeros(20)
    q[JOINT_INDEX["index_pip"]] = 1.0
    left_read_as_right = landmarks_to_angles(forward_kinematics(q, handedness="left"), "right")
    assert left_read_as_right[JOINT_INDEX["index_pip"]] == pytest.approx(-1.0, rel=0, abs=EXACT_RAD)


def test_flexion_is_positive_towards_the_palm():
    q = np.zeros(20)
    q[JOINT_INDEX["middle_mcp"]] = 0.8
    points = forward_kinematics(q)
    # Hand frame z is the palmar normal: the flexed middle PIP moves to +z.
    assert points[10, 2] > 0.02
    assert landmarks_to_angles(points)[JOINT_INDEX["middle_mcp"]] == pytest.approx(0.8, rel=0, abs=EXACT_RAD)


def test_image_landmarks_work_through_weak_perspective():
    rng = np.random.default_rng(4)
    q = sample_postures(rng, 200)
    # Hand 0.6 m in front of a 1280x720 camera (focal 1000 px): fingers up (camera -y),
    # palm towards the camera (-z), tilted by up to ~20 degrees about a random axis.
    tilt = Rotation.from_rotvec(rng.normal(0.0, 0.2, (200, 3))).as_matrix()
    rot = np.einsum("nij,jk->nik", tilt, np.diag([1.0, -1.0, -1.0]))
    cam = forward_kinematics(q, rotation=rot, translation=np.array([0.0, 0.0, 0.6]))
    norm = project_to_image(cam, 1280, 720, 1000.0)
    angles, valid = landmarks_to_angles_batch(image_to_metric(norm, 1280, 720))
    assert valid.all()
    err = np.degrees(np.abs(angles - q))
    # Perspective is not orthographic: a few degrees, not exact.
    assert np.median(err) < 3.0
    assert np.percentile(err, 95) < 12.0


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((20, 3)), "shape"),
        (np.zeros((21, 2)), "shape"),
        ("not numbers", "numeric"),
    ],
)
def test_bad_shapes_are_clear_errors(bad, message):
    with pytest.raises(InvalidLandmarksError, match=message):
        landmarks_to_angles(bad)


def test_nan_and_inf_are_rejected():
    points = forward_kinematics(np.zeros(20))
    for value in (np.nan, np.inf):
        p = points.copy()
        p[7, 1] = value
        with pytest.raises(InvalidLandmarksError, match="NaN or inf"):
            landmarks_to_angles(p)


def test_collinear_palm_is_rejected_not_garbage():
    points = forward_kinematics(np.zeros(20))
    points[5] = points[0] + 1.3 * (points[9] - points[0])  # index MCP on the wrist-middle line
    with pytest.raises(InvalidLandmarksError, match="collinear"):
        landmarks_to_angles(points)


def test_batch_marks_invalid_rows_and_keeps_the_rest():
    points = forward_kinematics(np.tile(np.linspace(0, 1, 20), (4, 1)))
    points[1, 3, 0] = np.nan
    points[2] = 0.0
    angles, valid = landmarks_to_angles_batch(points)
    assert valid.tolist() == [True, False, False, True]
    assert np.isnan(angles[1]).all() and np.isnan(angles[2]).all()
    np.testing.assert_allclose(angles[0], np.linspace(0, 1, 20), rtol=0, atol=EXACT_RAD)


def test_bad_handedness_is_an_error():
    with pytest.raises(ValueError, match="handedness"):
        landmarks_to_angles(forward_kinematics(np.zeros(20)), "both")
