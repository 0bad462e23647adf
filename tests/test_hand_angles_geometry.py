"""hand_angles.py: the hand frame, validity thresholds, input checks and single/batch agreement."""

import numpy as np
import pytest

from synteleop.hand_angles import (
    MIN_BONE_RATIO,
    MIN_PALM_WIDTH_RATIO,
    InvalidLandmarksError,
    check_landmarks,
    hand_frame,
    landmarks_to_angles,
    landmarks_to_angles_batch,
)
from synteleop.joints import JOINT_INDEX
from synteleop.synthetic_hand import POSTURES, forward_kinematics, random_rotations, sample_postures


def _palm():
    """Wrist at 0, middle MCP on +y, index MCP towards +x: hand frame = input frame."""
    return forward_kinematics(np.zeros(20))


def test_hand_frame_axes_follow_the_definition():
    rng = np.random.default_rng(11)
    points = rng.normal(size=(21, 3))
    R = hand_frame(points)
    y = (points[9] - points[0]) / np.linalg.norm(points[9] - points[0])
    np.testing.assert_allclose(R[:, 1], y, atol=1e-14)
    x = points[5] - points[9]
    x = x - (x @ y) * y
    np.testing.assert_allclose(R[:, 0], x / np.linalg.norm(x), atol=1e-14)
    np.testing.assert_allclose(R[:, 2], np.cross(R[:, 0], R[:, 1]), atol=1e-14)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    # Translation does not change it; a batch gives each frame's own.
    np.testing.assert_allclose(hand_frame(points + [3.0, -2.0, 1.0]), R, atol=1e-13)
    batch = np.stack([points, 2.0 * points])
    np.testing.assert_allclose(hand_frame(batch), np.stack([R, R]), atol=1e-14)


def test_the_synthetic_hand_frame_is_the_identity():
    np.testing.assert_allclose(hand_frame(_palm()), np.eye(3), atol=1e-12)


def test_angles_do_not_depend_on_where_or_how_the_hand_is_held():
    rng = np.random.default_rng(12)
    q = sample_postures(rng, 20)
    rot = random_rotations(rng, 20)
    moved = forward_kinematics(q, rotation=rot, translation=rng.normal(0, 0.5, (20, 3)))
    angles, valid = landmarks_to_angles_batch(moved)
    assert valid.all()
    np.testing.assert_allclose(angles, q, atol=1e-9)
    for i in range(0, 20, 5):
        np.testing.assert_allclose(landmarks_to_angles(moved[i]), angles[i], atol=1e-12)


def test_each_named_posture_is_read_back_exactly():
    for name, q in POSTURES.items():
        np.testing.assert_allclose(landmarks_to_angles(forward_kinematics(q)), q, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("joint", sorted(JOINT_INDEX, key=JOINT_INDEX.get))
def test_each_joint_alone_is_read_with_its_sign(joint):
    # One joint at a time, both signs, on top of a neutral spread posture: no cross-talk between angles.
    base = POSTURES["open"].copy()
    for value in (0.3, -0.2):
        q = base.copy()
        q[JOINT_INDEX[joint]] += value
        np.testing.assert_allclose(landmarks_to_angles(forward_kinematics(q)), q, atol=1e-9)


def test_mcp_flexed_near_ninety_degrees_keeps_abduction():
    q = POSTURES["open"].copy()
    for f in ("index", "middle", "ring", "little"):
        q[JOINT_INDEX[f"{f}_mcp"]] = 1.5
        q[JOINT_INDEX[f"{f}_pip"]] = 0.4
    q[JOINT_INDEX["index_abduction"]] = 0.15
    np.testing.assert_allclose(landmarks_to_angles(forward_kinematics(q)), q, atol=1e-9)


def test_a_straight_finger_with_the_mcp_straight_is_well_defined():
    q = np.zeros(20)
    q[JOINT_INDEX["middle_abduction"]] = -0.1
    out = landmarks_to_angles(forward_kinematics(q))
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out, q, atol=1e-9)


# Validity -------------------------------------------------------------------------------------------------


def _with_palm_width(ratio):
    """Synthetic palm whose index MCP lies `ratio` x (wrist-middle MCP distance) from that line."""
    p = _palm()
    length = np.linalg.norm(p[9] - p[0])
    y = (p[9] - p[0]) / length
    p[5] = p[0] + 0.9 * length * y + np.array([1.0, 0.0, 0.0]) * ratio * length
    return p


def test_palm_width_threshold():
    assert MIN_PALM_WIDTH_RATIO == 0.02
    assert check_landmarks(_with_palm_width(0.021))
    assert not check_landmarks(_with_palm_width(0.019))
    with pytest.raises(InvalidLandmarksError, match="collinear"):
        landmarks_to_angles(_with_palm_width(0.019))
    landmarks_to_angles(_with_palm_width(0.021))


def test_bone_length_threshold():
    assert MIN_BONE_RATIO == 1e-3
    p = _palm()
    length = np.linalg.norm(p[9] - p[0])
    direction = (p[20] - p[19]) / np.linalg.norm(p[20] - p[19])
    for ratio, ok in ((1.1e-3, True), (0.9e-3, False), (0.0, False)):
        q = p.copy()
        q[20] = q[19] + direction * ratio * length
        assert bool(check_landmarks(q)) is ok, ratio
    # The thumb's first bone (wrist -> CMC) counts too.
    q = p.copy()
    q[1] = q[0]
    assert not check_landmarks(q)


def test_wrist_on_the_middle_mcp_is_invalid_not_a_crash():
    p = _palm()
    p[9] = p[0]
    assert not check_landmarks(p)
    with pytest.raises(InvalidLandmarksError, match="degenerate hand"):
        landmarks_to_angles(p)


def test_check_landmarks_per_frame():
    good = _palm()
    bad = good.copy()
    bad[9] = bad[0]
    nan = good.copy()
    nan[4, 2] = np.nan
    stack = np.stack([good, bad, nan, good])
    assert check_landmarks(stack).tolist() == [True, False, False, True]
    assert check_landmarks(stack.reshape(2, 2, 21, 3)).tolist() == [[True, False], [False, True]]


def test_degenerate_message_and_non_finite_message():
    p = _palm()
    p[5] = p[9]
    with pytest.raises(InvalidLandmarksError) as exc:
        landmarks_to_angles(p)
    assert str(exc.value) == (
        "degenerate hand: wrist, index MCP and middle MCP are (nearly) collinear or a bone has zero length"
    )
    p = _palm()
    p[0, 0] = -np.inf
    with pytest.raises(InvalidLandmarksError) as exc:
        landmarks_to_angles(p)
    assert str(exc.value) == "landmarks contain NaN or inf"


# Input checks -----------------------------------------------------------------------------------------------


def test_shapes_of_single_and_batch_calls():
    one = _palm()
    with pytest.raises(InvalidLandmarksError) as exc:
        landmarks_to_angles(one[None])
    assert str(exc.value) == "landmarks must have shape (21, 3), got (1, 21, 3)"
    with pytest.raises(InvalidLandmarksError) as exc:
        landmarks_to_angles_batch(one)
    assert str(exc.value) == "landmarks must have shape (n, 21, 3), got (21, 3)"
    with pytest.raises(InvalidLandmarksError) as exc:
        landmarks_to_angles_batch(np.zeros((2, 21, 4)))
    assert str(exc.value) == "landmarks must have shape (n, 21, 3), got (2, 21, 4)"
    with pytest.raises(InvalidLandmarksError) as exc:
        landmarks_to_angles(np.zeros((20, 3)))
    assert str(exc.value) == "landmarks must have shape (21, 3), got (20, 3)"
    with pytest.raises(InvalidLandmarksError) as exc:
        landmarks_to_angles(np.zeros((21, 2)))
    assert str(exc.value) == "landmarks must have shape (21, 3), got (21, 2)"


def test_non_numeric_input_names_the_cause():
    with pytest.raises(InvalidLandmarksError) as exc:
        landmarks_to_angles_batch([["a"] * 3] * 21)
    assert str(exc.value).startswith("landmarks are not numeric: could not convert string to float")
    assert isinstance(exc.value, ValueError)


def test_nested_lists_are_accepted():
    p = forward_kinematics(POSTURES["pinch"])
    np.testing.assert_allclose(landmarks_to_angles(p.tolist()), POSTURES["pinch"], atol=1e-9)
    angles, valid = landmarks_to_angles_batch([p.tolist()])
    assert valid.tolist() == [True]
    np.testing.assert_allclose(angles[0], POSTURES["pinch"], atol=1e-9)


@pytest.mark.parametrize("spelling", ["left", "LEFT", " Left ", "left\n"])
def test_handedness_is_case_and_space_insensitive(spelling):
    q = POSTURES["peace"]
    points = forward_kinematics(q, handedness="left")
    np.testing.assert_allclose(landmarks_to_angles(points, spelling), q, atol=1e-9)
    angles, valid = landmarks_to_angles_batch(points[None], spelling)
    np.testing.assert_allclose(angles[0], q, atol=1e-9)


def test_right_is_the_default_and_left_mirrors():
    q = POSTURES["peace"]
    right = forward_kinematics(q)
    np.testing.assert_array_equal(landmarks_to_angles(right), landmarks_to_angles(right, "Right"))
    angles, _ = landmarks_to_angles_batch(right[None])
    np.testing.assert_allclose(angles[0], q, atol=1e-9)
    # A right hand read as left is not the same posture.
    assert not np.allclose(landmarks_to_angles(right, "left"), q, atol=1e-3)
    assert not np.allclose(landmarks_to_angles_batch(right[None], "left")[0][0], q, atol=1e-3)


def test_bad_handedness_message():
    with pytest.raises(ValueError) as exc:
        landmarks_to_angles_batch(_palm()[None], "ambi")
    assert str(exc.value) == "handedness must be 'right' or 'left', got 'ambi'"


def test_a_batch_with_no_valid_row_is_all_nan():
    angles, valid = landmarks_to_angles_batch(np.zeros((3, 21, 3)))
    assert angles.shape == (3, 20) and valid.tolist() == [False] * 3
    assert np.isnan(angles).all()
    angles, valid = landmarks_to_angles_batch(np.zeros((0, 21, 3)))
    assert angles.shape == (0, 20) and valid.shape == (0,)


# Thresholds whatever the pose; no floating-point warnings ---------------------------------------------------


def test_palm_width_is_measured_from_the_middle_mcp_wherever_the_hand_is():
    # Far from the origin, with the middle finger flexed (its PIP off the wrist-middle MCP line).
    q = np.zeros(20)
    q[JOINT_INDEX["middle_mcp"]] = 0.8
    for ratio, ok in ((0.019, False), (0.021, True)):
        p = forward_kinematics(q)
        length = np.linalg.norm(p[9] - p[0])
        p[5] = p[0] + 0.9 * (p[9] - p[0]) + np.array([ratio * length, 0.0, 0.0])
        assert bool(check_landmarks(p + np.array([0.4, -0.3, 0.7]))) is ok, ratio


def test_an_index_mcp_exactly_at_the_width_threshold_counts_as_collinear():
    # "Within this fraction" of the wrist-middle MCP distance: the threshold itself is within.
    p = _palm()  # wrist at 0, middle MCP exactly on +y
    length = p[9, 1]
    assert p[0].tolist() == [0.0, 0.0, 0.0] and p[9, 0] == 0.0 and p[9, 2] == 0.0
    p[5] = [MIN_PALM_WIDTH_RATIO * length, 0.9 * length, 0.0]
    assert not check_landmarks(p)
    p[5, 0] = np.nextafter(p[5, 0], 1.0)
    assert check_landmarks(p)


def test_degenerate_and_right_angle_hands_raise_no_floating_point_warnings():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Wrist on the middle MCP: 0 / 0 inside the validity check.
        p = _palm()
        p[9] = p[0]
        assert not check_landmarks(p)
        assert not landmarks_to_angles_batch(p[None])[1][0]
        # Index MCP flexed exactly 90 degrees in an axis-aligned hand: the proximal phalanx has no
        # component in the palm (0 / 0 in the projected axis), the PIP/DIP hinge gives the axis.
        q = np.zeros(20)
        q[JOINT_INDEX["index_mcp"]] = np.pi / 2
        q[JOINT_INDEX["index_pip"]] = 0.6
        q[JOINT_INDEX["index_dip"]] = 0.3
        p = forward_kinematics(q)
        p[6, :2] = p[5, :2]  # exactly above the MCP (FK leaves ~1e-17 of cos(pi/2))
        out = landmarks_to_angles(p)
    np.testing.assert_allclose(out, q, atol=1e-9)
