"""Task synergies: fitting in the Allegro's joint space, trial selection, fit-logs, the "allegro" synergy space."""

import json

import numpy as np
import pytest
from drake import lcmt_allegro_command

from synteleop import cli
from synteleop.allegro_map import allegro_limits_from_model
from synteleop.processes.retarget import command_message, synergy_message
from synteleop.retarget_core import LandmarksSample, RetargetConfig, RetargetCore
from synteleop.robot import ALLEGRO_JOINT_NAMES
from synteleop.synergies import SynergyBasis, default_basis
from synteleop.synthetic_hand import POSTURES, forward_kinematics
from synteleop.task_synergies import fit_task_synergies, posture_at, select_trials
from synteleop.tools.logio import Event, write_log
from synteleop.vector_retarget import load_allegro_basis

FPS = 30.0


@pytest.fixture(scope="module")
def limits(drake_models_dir):
    return allegro_limits_from_model()


def _plane_postures(n=40, seed=3, origin=None):
    """n postures (n, 16) on a 2-D affine plane through `origin` (random if None) and its true directions."""
    rng = np.random.default_rng(seed)
    directions = np.linalg.qr(rng.normal(size=(16, 2)))[0]
    o = rng.uniform(0.1, 0.6, 16) if origin is None else origin
    return o + rng.normal(size=(n, 2)) @ directions.T, directions, o


def _span_gap(A, B) -> float:
    """Largest part of a unit vector of span(B) outside span(A) (sine of the largest principal angle)."""
    qa, qb = np.linalg.qr(A)[0], np.linalg.qr(B)[0]
    return float(np.linalg.norm(qb - qa @ (qa.T @ qb), ord=2))


# Fitting -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("about_origin", [True, False])
def test_fit_recovers_a_two_dimensional_span(about_origin):
    X, directions, o = _plane_postures()
    basis = fit_task_synergies(X, ALLEGRO_JOINT_NAMES, o if about_origin else None)
    assert basis.cumulative_vaf[1] == pytest.approx(1.0, abs=1e-12)
    assert basis.vaf[0] > 0.3 and basis.vaf[2] < 1e-12
    assert _span_gap(basis.V[:, :2], directions) < 1e-8
    np.testing.assert_allclose(basis.mean, o if about_origin else X.mean(axis=0), atol=1e-12)
    assert basis.joint_names == ALLEGRO_JOINT_NAMES and basis.num_samples == len(X)


def test_fit_about_the_open_hand_reproduces_it_and_its_first_synergy_closes():
    rng = np.random.default_rng(5)
    open_q = np.full(16, 0.1)
    closing = np.linspace(0.5, 1.5, 16)
    X = open_q + np.outer(rng.uniform(0.8, 1.2, 30), closing) + 0.01 * rng.normal(size=(30, 16))
    basis = fit_task_synergies(X, ALLEGRO_JOINT_NAMES, open_q)
    np.testing.assert_allclose(basis.projector(1, "centred").reconstruct(open_q), open_q, atol=1e-15)
    assert abs(basis.V[:, 0] @ closing) / np.linalg.norm(closing) > 0.99
    assert basis.vaf[0] > 0.99


def test_fit_rejects_too_few_or_non_finite_postures():
    with pytest.raises(ValueError, match="n >= 2"):
        fit_task_synergies(np.zeros((1, 16)), ALLEGRO_JOINT_NAMES)
    with pytest.raises(ValueError, match="NaN"):
        fit_task_synergies(np.full((3, 16), np.nan), ALLEGRO_JOINT_NAMES)
    with pytest.raises(ValueError, match="do not vary"):
        fit_task_synergies(np.ones((3, 16)), ALLEGRO_JOINT_NAMES, np.ones(16))


def test_basis_file_round_trips_and_the_vector_retargeter_loads_it(tmp_path):
    X, _, o = _plane_postures()
    basis = fit_task_synergies(X, ALLEGRO_JOINT_NAMES, o, provenance={"name": "t", "n": len(X)})
    path = tmp_path / "b.json"
    basis.save(path)
    for loaded in (SynergyBasis.load(path), load_allegro_basis(str(path))):
        assert loaded.basis_id == basis.basis_id and loaded.provenance == {"name": "t", "n": len(X)}
        np.testing.assert_array_equal(loaded.V, basis.V)
        np.testing.assert_array_equal(loaded.mean, basis.mean)


def test_the_vector_retargeter_searches_a_fitted_basis(tmp_path, drake_models_dir):
    import dataclasses

    from synteleop.vector_retarget import VectorRetargeter, load_retarget_config, read_allegro_chains

    X, _, o = _plane_postures(origin=np.full(16, 0.3))
    path = tmp_path / "b.json"
    basis = fit_task_synergies(X, ALLEGRO_JOINT_NAMES, o)
    basis.save(path)
    chains = read_allegro_chains()
    config = dataclasses.replace(load_retarget_config(None, "vector"), synergies=2, basis_file=str(path))
    retargeter = VectorRetargeter(config, chains.lower, chains.upper, chains=chains)
    q = retargeter(forward_kinematics(POSTURES["power"]))
    expected = np.clip(basis.mean + basis.V[:, :2] @ retargeter.coefficients, chains.lower, chains.upper)
    np.testing.assert_allclose(q, expected, atol=1e-9)


# Trial selection -----------------------------------------------------------------------------------------


ROWS = [
    {"object": "sphere_mu0.8", "condition": "all", "trial": 0, "lifted": True, "error": ""},
    {"object": "sphere_mu0.8", "condition": "all", "trial": 1, "lifted": False, "error": ""},
    {"object": "sphere_mu0.8", "condition": "2", "trial": 0, "lifted": True, "error": ""},
    {"object": "mustard", "condition": "all", "trial": 0, "lifted": True, "error": ""},
    {"object": "cube_mu0.2", "condition": "all", "trial": 0, "lifted": True, "error": "RuntimeError: x"},
    {"object": "cube_mu0.8", "condition": "all", "trial": 0, "lifted": True, "error": ""},
]


def test_failed_trials_are_excluded_and_counted():
    used, counts = select_trials(ROWS, conditions=["all"])
    assert [(r["object"], r["trial"]) for r in used] == [("sphere_mu0.8", 0), ("mustard", 0), ("cube_mu0.8", 0)]
    assert counts["sphere_mu0.8"] == {"trials": 2, "lifted": 1, "used": 1}
    assert counts["cube_mu0.2"] == {"trials": 1, "lifted": 1, "used": 0}


def test_hold_out_excludes_the_named_objects():
    used, counts = select_trials(ROWS, hold_out=["mustard", "cube_mu0.8"], conditions=["all"])
    assert {r["object"] for r in used} == {"sphere_mu0.8"}
    assert "mustard" not in counts and "cube_mu0.8" not in counts
    used_all, _ = select_trials(ROWS)
    assert len(used_all) == 4


def test_posture_at_takes_the_last_command_at_or_before_t():
    times = np.array([0.0, 7.2, 7.3, 7.4])
    q = np.arange(4)[:, None] * np.ones((4, 16))
    assert posture_at(times, q, 7.3)[0] == 2
    assert posture_at(times, q, 7.35)[0] == 2
    with pytest.raises(ValueError):
        posture_at(times + 1.0, q, 0.5)


# fit-logs on synthetic logs --------------------------------------------------------------------------


def _write_trial_log(path, grasp: np.ndarray, open_q: np.ndarray) -> None:
    """A log whose ALLEGRO_COMMAND is open at 0 s, `grasp` from 5 s to 7.3 s, and 2 rad after 7.3 s."""
    events = []
    for t in np.arange(0.0, 9.0, 1 / FPS):
        q = open_q if t < 5.0 else (grasp if t <= 7.3 + 1e-9 else np.full(16, 2.0))
        msg = lcmt_allegro_command.decode(command_message(int(round(t * 1e6)), q).encode())
        events.append(Event(msg.utime, "ALLEGRO_COMMAND", msg.encode()))
    write_log(path, events)


def test_fit_logs_uses_the_lifted_trials_grasp_postures(tmp_path, capsys):
    X, directions, open_q = _plane_postures(n=8, seed=7)
    rows, logs = [], []
    for i, q in enumerate(X):
        obj = ["sphere_mu0.8", "mustard"][i % 2]
        log = tmp_path / "logs" / f"{obj}_all_{i:03d}.lcmlog"
        _write_trial_log(log, q, open_q)
        rows.append({"object": obj, "condition": "all", "trial": i, "lifted": i != 2, "error": "",
                     "log": f"elsewhere/logs/{log.name}"})  # fmt: skip
        logs.append(str(log))
    (tmp_path / "results.json").write_text(json.dumps({"trials": rows}))
    out = tmp_path / "basis.json"
    assert cli.main(["synergies", "fit-logs", *logs, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "sphere_mu0.8          4      3     3" in printed and "mustard               4      4     4" in printed
    basis = SynergyBasis.load(out)
    assert basis.num_samples == 7 and basis.provenance["n"] == 7
    assert basis.cumulative_vaf[1] == pytest.approx(1.0, abs=1e-9)
    assert _span_gap(basis.V[:, :2], directions) < 1e-6
    np.testing.assert_allclose(basis.mean, open_q)
    assert {e["log"] for e in basis.provenance["logs"]} == {p.split("/")[-1] for j, p in enumerate(logs) if j != 2}
    # Every log of the folder: recorded as the folder's glob; a subset: as the paths given.
    assert basis.provenance["command"].startswith(f"synteleop synergies fit-logs {tmp_path / 'logs'}/*.lcmlog --")

    held = tmp_path / "held.json"
    assert cli.main(["synergies", "fit-logs", *logs, "--hold-out", "mustard", "--out", str(held)]) == 0
    assert {e["object"] for e in SynergyBasis.load(held).provenance["logs"]} == {"sphere_mu0.8"}
    some = tmp_path / "some.json"
    assert cli.main(["synergies", "fit-logs", *logs[:3], "--out", str(some)]) == 0
    assert (
        SynergyBasis.load(some).provenance["command"].startswith(f"synteleop synergies fit-logs {' '.join(logs[:3])} ")
    )
    assert SynergyBasis.load(held).num_samples == 3


def test_fit_logs_without_results_is_a_one_line_error(tmp_path, capsys):
    log = tmp_path / "a.lcmlog"
    _write_trial_log(log, np.ones(16), np.zeros(16))
    assert cli.main(["synergies", "fit-logs", str(log)]) == 2
    err = capsys.readouterr().err.strip()
    assert "results.json" in err and len(err.splitlines()) == 1


# The "allegro" synergy space -----------------------------------------------------------------------------


def _samples(posture="power", n=90):
    w = forward_kinematics(POSTURES[posture])
    return [LandmarksSample(i / FPS, True, w, np.zeros((21, 3)), 0, 0, "right") for i in range(n)]


def _core(limits, tmp_path, basis=None, k=0):
    if basis is None:
        return RetargetCore(RetargetConfig(k=k), default_basis(), limits)
    path = tmp_path / "allegro.json"
    basis.save(path)
    config = RetargetConfig(k=k, synergy_space="allegro", allegro_basis=str(path))
    return RetargetCore(config, default_basis(), limits)


def _basis(mean, V):
    r = V.shape[1]
    return SynergyBasis(ALLEGRO_JOINT_NAMES, mean, V, np.full(r, 1 / r), True, 10, {"name": "test"})


def test_allegro_space_with_all_synergies_is_the_direct_map(limits, tmp_path):
    V = np.linalg.qr(np.random.default_rng(2).normal(size=(16, 16)))[0]
    basis = _basis(np.random.default_rng(4).uniform(0, 1, 16), V)
    reference = [o.command for o in map(_core(limits, tmp_path).step, _samples())]
    allegro = [o.command for o in map(_core(limits, tmp_path, basis, 16).step, _samples())]
    np.testing.assert_allclose(allegro, reference, atol=1e-9)


def test_allegro_space_with_one_synergy_lands_on_the_line(limits, tmp_path):
    human = _core(limits, tmp_path)
    open_q, fist_q, power_q = (human.allegro_map(POSTURES[p]) for p in ("open", "fist", "power"))
    d = (fist_q - open_q) / np.linalg.norm(fist_q - open_q)
    core = _core(limits, tmp_path, _basis(open_q, d[:, None]), 1)
    outs = [core.step(s) for s in _samples("power")]
    cmd = outs[-1].command
    t = d @ (power_q - open_q)
    np.testing.assert_allclose(cmd, open_q + t * d, atol=1e-4)
    assert np.linalg.norm((cmd - open_q) - d * (d @ (cmd - open_q))) < 1e-4
    assert outs[-1].coefficients.shape == (1,) and outs[-1].coefficients[0] == pytest.approx(t)
    assert outs[-1].residual == pytest.approx(np.linalg.norm(power_q - (open_q + t * d)))


def test_allegro_space_clamps_to_the_joint_limits(limits, tmp_path):
    far = _basis(limits.upper + 1.0, np.eye(16)[:, :1])
    core = _core(limits, tmp_path, far, 1)
    outs = [core.step(s) for s in _samples()]
    cmds = np.array([o.command for o in outs])
    assert np.all(cmds <= limits.upper) and np.all(cmds >= limits.lower)
    np.testing.assert_allclose(cmds[-1, 1:], limits.upper[1:], atol=1e-6)
    mapped = core.allegro_map(POSTURES["power"])
    target = np.clip(core.projector.reconstruct(mapped), limits.lower, limits.upper)
    assert outs[-1].residual == pytest.approx(np.linalg.norm(mapped - target))


def test_synergy_state_names_the_allegro_basis(limits, tmp_path):
    basis = _basis(np.zeros(16), np.eye(16)[:, :2])
    core = _core(limits, tmp_path, basis, 2)
    out = core.step(_samples(n=1)[0])
    msg = synergy_message(0, 0, core, out)
    assert msg.basis_id == basis.basis_id != default_basis().basis_id
    assert msg.k == 2 and msg.num_coefficients == 2
    assert synergy_message(0, 0, _core(limits, tmp_path), out).basis_id == default_basis().basis_id


def test_allegro_space_config_errors(limits, tmp_path):
    with pytest.raises(ValueError, match="synergy_space"):
        RetargetCore(RetargetConfig(synergy_space="robot"), default_basis(), limits)
    with pytest.raises(ValueError, match="needs allegro_basis"):
        RetargetCore(RetargetConfig(synergy_space="allegro"), default_basis(), limits)
    path = tmp_path / "two.json"
    _basis(np.zeros(16), np.eye(16)[:, :2]).save(path)
    with pytest.raises(ValueError, match="2 synergies, k = 3"):
        RetargetCore(RetargetConfig(k=3, synergy_space="allegro", allegro_basis=str(path)), default_basis(), limits)
    core = RetargetCore(RetargetConfig(k=2, synergy_space="allegro", allegro_basis=str(path)), default_basis(), limits)
    with pytest.raises(ValueError, match="direct retargeter"):
        core.set_retargeter("vector")


@pytest.mark.parametrize(
    "extra, message",
    [(["--synergy-space", "robot"], "synergy_space must be one of"),
     (["--synergy-space", "allegro", "--basis", "/no/such/basis.json"], "no such file"),
     (["--synergy-space", "allegro"], "needs --basis")],
)  # fmt: skip
def test_experiment_rejects_a_bad_synergy_space_before_any_trial(tmp_path, capsys, extra, message):
    out = tmp_path / "exp"
    code = cli.main(["experiment", "--objects", "sphere_mu0.8", "--trials", "1", "--jobs", "1", "--out", str(out),
                     *extra])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1
    assert not out.exists()
