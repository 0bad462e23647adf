"""Degenerate landmark frames (palm seen edge-on, NaN) through every entry point: counted and skipped (issue 13)."""

import json

import numpy as np
import pytest

from synteleop import cli
from synteleop.synthetic_hand import forward_kinematics, random_rotations, sample_postures
from synteleop.tracking import TrackResult

N_FRAMES = 12
BAD = (3, 7, 8)  # frames made degenerate (3: NaN, 7 and 8: collinear palm)


def collinear(frame: np.ndarray) -> np.ndarray:
    """The frame with its index MCP (and index chain) moved onto the wrist-middle MCP line: no hand frame."""
    out = frame.copy()
    shift = out[0] + 0.9 * (out[9] - out[0]) - out[5]
    out[5:9] += shift
    return out


def edge_on(frame: np.ndarray) -> np.ndarray:
    """The frame flattened onto the plane of its wrist->middle MCP line and palm normal (palm seen edge-on)."""
    y = frame[9] - frame[0]
    y = y / np.linalg.norm(y)
    x = frame[5] - frame[9]
    x = x - (x @ y) * y
    x = x / np.linalg.norm(x)
    rel = frame - frame[0]
    return frame - np.outer(rel @ x, x)


def world_frames(n: int = N_FRAMES, seed: int = 0) -> np.ndarray:
    """n world-landmark frames [m] of random postures in random orientations, BAD ones degenerate."""
    rng = np.random.default_rng(seed)
    frames = forward_kinematics(sample_postures(rng, n), rotation=random_rotations(rng, n))
    frames[BAD[0]] = np.nan
    frames[BAD[1]] = collinear(frames[BAD[1]])
    frames[BAD[2]] = edge_on(frames[BAD[2]])
    return frames


def track_of(world: np.ndarray) -> TrackResult:
    n = len(world)
    return TrackResult(world, np.full_like(world, np.nan), np.ones(n, bool), np.full(n, "right"), np.ones(n),
                       np.full(n, np.nan), 0, 0, 30.0)  # fmt: skip


def test_the_degenerate_frames_are_rejected_by_both_checks():
    from synteleop.hand_angles import InvalidLandmarksError, landmarks_to_angles_batch
    from synteleop.vector_retarget import human_points, usable_human_points

    frames = world_frames()
    _, valid = landmarks_to_angles_batch(frames)
    assert list(np.flatnonzero(~valid)) == list(BAD)
    hps, keep = usable_human_points(frames)
    assert list(np.flatnonzero(~keep)) == list(BAD) and hps.shape == (N_FRAMES - len(BAD), 21, 3)
    with pytest.raises(InvalidLandmarksError, match="degenerate"):
        human_points(frames[BAD[2]])


def test_retarget_bench_counts_and_skips(tmp_path, capsys, drake_models_dir):
    from synteleop.tools import retarget_bench

    track_of(world_frames()).save(tmp_path / "lm.npz")
    args = ["--landmarks", str(tmp_path / "lm.npz"), "--repeats", "1", "--no-penetration"]
    assert retarget_bench.main(args + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames_rejected_invalid"] == len(BAD) and out["frames"] == N_FRAMES - len(BAD)
    assert np.isfinite(out["ours_vector"]["tip_vector_error_m"]) and np.isfinite(out["ours_vector_k2"]["median_ms"])
    assert retarget_bench.main(args) == 0
    assert f"{len(BAD)} frames rejected (NaN/inf or degenerate hand) and skipped" in capsys.readouterr().out


def test_angles_tool_counts_and_skips(tmp_path, capsys, drake_models_dir):
    world = world_frames()
    track_of(world).save(tmp_path / "lm.npz")
    assert cli.main(["angles", str(tmp_path / "lm.npz"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["frames_rejected_invalid"] == len(BAD)
    assert s["valid_rate"] == pytest.approx((N_FRAMES - len(BAD)) / N_FRAMES)
    assert s["valid_frames"] == N_FRAMES - len(BAD)
    assert cli.main(["angles", str(tmp_path / "lm.npz")]) == 0
    assert f"rejected (NaN/inf or degenerate hand) and skipped: {len(BAD)}" in capsys.readouterr().out


def test_roundtrip_tool_counts_and_skips(monkeypatch, capsys):
    from synteleop.tools import roundtrip_tool

    real = roundtrip_tool.forward_kinematics

    def every_third_collinear(q, **kw):
        points = real(q, **kw)
        for i in range(0, len(points), 3):
            points[i] = collinear(points[i])
        return points

    monkeypatch.setattr(roundtrip_tool, "forward_kinematics", every_third_collinear)
    assert cli.main(["roundtrip", "--samples", "30", "--noise-mm", "0", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)["noise_mm"]["0"]
    assert r["rejected_frames"] == 10 and r["max_deg"] < 1e-6


def test_bench_core_row_counts_and_skips(drake_models_dir):
    from synteleop.tools.bench import core_row

    row = core_row(world_frames(), repeats=1)
    assert row["frames_rejected_invalid"] == len(BAD)
    assert row["angles"]["median"] > 0 and row["retarget_step_k2"]["median"] > 0


def test_allegro_synergies_tool_counts_and_skips(drake_models_dir):
    from synteleop.tools.allegro_synergies_tool import retarget_frames

    postures, rejected = retarget_frames(world_frames())
    assert rejected == len(BAD) and postures.shape == (N_FRAMES - len(BAD), 16) and np.isfinite(postures).all()


@pytest.mark.parametrize("retargeter", ["direct", "vector"])
def test_retarget_core_holds_and_counts(retargeter, drake_models_dir):
    from synteleop.allegro_map import allegro_limits_from_model
    from synteleop.retarget_core import LandmarksSample, RetargetConfig, RetargetCore
    from synteleop.synergies import default_basis

    core = RetargetCore(RetargetConfig(retargeter=retargeter), default_basis(), allegro_limits_from_model())
    empty = np.zeros((21, 3))
    states = []
    for i, world in enumerate(world_frames()):
        out = core.step(LandmarksSample(i / 30.0, True, world, empty, 0, 0, "right"))
        states.append(out.state)
        assert np.isfinite(out.command).all()
    core.step(LandmarksSample(1.0, False, empty, empty, 0, 0, "right"))  # lost, not rejected
    assert core.landmarks_rejected == len(BAD)
    assert [i for i, s in enumerate(states) if s != "tracking"] == list(BAD)


def test_retarget_service_replay_counts_and_answers_every_frame(drake_models_dir):
    from synteleop.processes.tracker import landmarks_message
    from synteleop.tools.logio import Decoder, Event
    from synteleop.tools.replay import replay_retarget

    events = []
    for i, world in enumerate(world_frames()):
        utime = int(i * 1e6 / 30)
        msg = landmarks_message(i, utime, world=world, image=np.zeros((21, 3)), size=(640, 480), utime=utime)
        events.append(Event(utime, "HAND_LANDMARKS", msg.encode()))
    out, counters = replay_retarget(events, Decoder())
    assert counters["landmarks_rejected_invalid"] == len(BAD)
    assert counters["commands"] == N_FRAMES and sum(e.channel == "ALLEGRO_COMMAND" for e in out) == N_FRAMES


def test_export_counts_invalid_hand_angles(tmp_path):
    from synteleop.processes.retarget import angles_message
    from synteleop.tools.deterministic import LogWriter
    from synteleop.tools.export import build_episode

    writer = LogWriter(tmp_path / "a.lcmlog")
    for i in range(N_FRAMES):
        angles = None if i in BAD else np.full(20, 0.1)
        writer.write("HAND_ANGLES", angles_message(i * 50_000, i * 50_000, angles).encode(), i * 50_000)
    writer.close()
    episode = build_episode(tmp_path / "a.lcmlog")
    assert episode.meta["hand_angles_invalid"] == len(BAD)
    invalid = ~episode.columns["valid.observation.hand_angles"]
    assert invalid.any(axis=1).sum() == len(BAD)
    assert not episode.columns["observation.hand_angles"][invalid].any()  # filled with 0.0, never NaN


def _track_with_bad_frames(n: int) -> TrackResult:
    """The synthetic operator's open hand for n frames (world landmarks), BAD frames degenerate."""
    from synteleop.synthetic_operator import SyntheticOperator, make_script

    world = np.array([SyntheticOperator(make_script("open")).frame(i / 30.0).world for i in range(n)])
    world[BAD[0]] = np.nan
    world[BAD[1]] = collinear(world[BAD[1]])
    world[BAD[2]] = edge_on(world[BAD[2]])
    return track_of(world)


@pytest.mark.slow
def test_finger_contacts_counts_and_holds(drake_models_dir):
    from synteleop.tools.finger_contacts import format_summary, run_finger_contacts

    result = run_finger_contacts("vector", max_frames=N_FRAMES, track=_track_with_bad_frames(N_FRAMES))
    assert result["landmarks_rejected"] == len(BAD) and result["frames"] == N_FRAMES
    assert f"command held): {len(BAD)}" in format_summary(result)


@pytest.mark.slow
def test_experiment_trial_counts_degenerate_frames(monkeypatch, tmp_path, drake_models_dir):
    """run_one -> deterministic.run_trial with an operator whose every 20th tracking frame is degenerate."""
    from synteleop import synthetic_operator
    from synteleop.tools.experiment import TrialSpec, run_one

    degraded = []

    class DegradingOperator(synthetic_operator.SyntheticOperator):
        def frames(self, times):
            out = super().frames(times)
            for i in range(0, len(out), 20):
                if out[i].tracking:
                    bad = collinear(out[i].world) if i % 40 else np.full((21, 3), np.nan)
                    out[i] = synthetic_operator.RenderedFrame(bad, out[i].image, True)
                    degraded.append(i)
            return out

    monkeypatch.setattr(synthetic_operator, "SyntheticOperator", DegradingOperator)
    row = run_one(TrialSpec("cube_mu0.8", "2", 0, 7, "top_grasp", "pd", 0.002, 0.0, str(tmp_path), False))
    assert row["error"] == "" and len(degraded) > 10
    assert row["landmarks_rejected"] == len(degraded)


def test_hand_frame_study_candidate_and_decision():
    from synteleop.hand_angles import check_landmarks, landmarks_to_angles_batch
    from synteleop.tools import hand_frame_study as study

    frames = world_frames()
    assert (study.accepted(frames, "published") == check_landmarks(frames)).all()
    ok = check_landmarks(frames)
    published = study.angles_of(frames, "published")
    np.testing.assert_allclose(published[ok], landmarks_to_angles_batch(frames)[0][ok], atol=1e-12)
    # The collinear frame keeps a candidate x axis (ring and little MCPs are off the line).
    assert study.accepted(frames[BAD[1] : BAD[1] + 1], "candidate").all()
    # On the arched synthetic palm the candidate tilts the frame: the angles are not the published ones.
    diffs = study.angle_differences(frames[ok])
    assert max(j["p99"] for j in diffs["joints_deg"].values()) > study.TOLERANCE_DEG
    result = study.study(None, samples=100)
    assert result["decision"]["adopt"] is False and result["decision"]["keeps_angles"] is False
