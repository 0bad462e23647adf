"""A reduced sweep of the grasp-and-lift experiment: result files and their consistency (not the rates)."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from synteleop import cli
from synteleop.tools.experiment import OBJECTS, TrialSpec, run_one, wilson

from .conftest import require_shared

# Two of the five objects (a primitive and the YCB mesh) keep the suite short; the files' consistency is the same.
SWEEP = ["sphere_mu0.8", "mustard"]
assert set(SWEEP) <= set(OBJECTS)


def test_wilson_interval_known_values():
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)
    assert wilson(0, 10)[0] == pytest.approx(0.0, abs=1e-12) and wilson(10, 10)[1] == pytest.approx(1.0, abs=1e-12)


@pytest.mark.slow
def test_reduced_sweep_writes_consistent_results(tmp_path, capsys, drake_models_dir):
    require_shared("data/synergies/west_hogan_2024/X_R2G_bySubject.mat")
    out = tmp_path / "exp"
    code = cli.main(["experiment", "--objects", ",".join(SWEEP), "--conditions", "all,2", "--trials", "2",
                     "--jobs", "2", "--out", str(out), "--json"])  # fmt: skip
    assert code == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(last) == {"lift_rate", "grasp_rate", "wall_time_s", "cpu_time_s", "errors", "landmarks_rejected"}
    assert last["errors"] == 0 and last["landmarks_rejected"] == 0
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == len(SWEEP) * 2 * 2
    assert not any(r["error"] for r in rows), [r["error"] for r in rows if r["error"]]
    for obj in SWEEP:
        for cond in ("all", "2"):
            sel = [r for r in rows if r["object"] == obj and r["condition"] == cond]
            assert len(sel) == 2
            assert last["lift_rate"][obj][cond] == pytest.approx(np.mean([r["lifted"] == "True" for r in sel]))
            assert last["grasp_rate"][obj][cond] == pytest.approx(np.mean([r["grasped"] == "True" for r in sel]))
        # Paired design: every condition of a trial sees the same movement and object offset.
        for i in range(2):
            pair = [r for r in rows if r["object"] == obj and r["trial"] == str(i)]
            assert len({(r["movement"], r["offset_x_m"], r["offset_y_m"]) for r in pair}) == 1
    summary = json.loads((out / "results.json").read_text())["summary"]
    # CPU time: each trial's own (simulating 10.8 s takes well over 0.1 s of CPU), summed into the sweep's.
    cpu = [float(r["cpu_time_s"]) for r in rows]
    assert all(0.1 < c for c in cpu), cpu
    assert last["cpu_time_s"] == pytest.approx(sum(cpu)) and summary["cpu_time_s"] == pytest.approx(sum(cpu))
    # The pool's workers ran with mimalloc preloaded (tools/allocator.py), and the summary says so.
    assert {r["allocator"] for r in rows} == {"mimalloc"} and summary["allocators"] == {"mimalloc": len(rows)}
    for t in summary["table"]:
        rate = t["lifted"] / t["n"]
        assert t["lift_ci"][0] <= rate <= t["lift_ci"][1]
    assert len((out / "summary.md").read_text().strip().splitlines()) == 2 + len(SWEEP) * 2
    for name in ("heatmap.png", "heatmap_grasp.png", "traces.png", "reconstruction.png"):
        assert (out / name).stat().st_size > 10_000, name
    import lcm

    for r in rows:
        channels = {e.channel for e in lcm.EventLog(r["log"], "r")}
        assert {"HAND_LANDMARKS", "ALLEGRO_COMMAND", "IIWA_COMMAND"} <= channels
        # The trial logs carry the simulation's status, the contact summary included, as a live log does.
        assert {"IIWA_STATUS", "ALLEGRO_STATUS", "OBJECT_STATE", "CONTACT_SUMMARY"} <= channels
    # The default operator closes the loop: it ends at or beyond the recorded amplitude.
    assert {r["feedback"] for r in rows} == {"visual"}
    assert {r["map"] for r in rows} == {"coupled"}  # the human operator's default map
    assert all(float(r["operator_amplitude"]) >= 1.0 for r in rows)


@pytest.mark.slow
def test_same_seed_same_trial(tmp_path, drake_models_dir):
    """A trial on a new build and the same trial on the worker's reused (reset) simulation, after a
    trial with another object offset, are bit-identical."""
    from synteleop.tools import experiment

    spec = TrialSpec("cube_mu0.8", "2", 0, 7, "top_grasp", "pd", 0.002, 0.01, str(tmp_path), False)
    other = TrialSpec("cube_mu0.8", "2", 1, 7, "top_grasp", "pd", 0.002, 0.01, str(tmp_path), False)
    experiment._SIMULATIONS.clear()
    a = run_one(spec)
    c = run_one(other)
    assert c["offset_x_m"] != a["offset_x_m"] and c["trace"] != a["trace"]
    b = run_one(spec)
    assert len(experiment._SIMULATIONS) == 1  # b ran on the reused simulation
    for key in ("grasped", "lifted", "lift_height_m", "max_object_speed", "offset_x_m"):
        assert a[key] == b[key], key
    assert a["trace"] == b["trace"]


def test_the_default_map_is_the_one_the_operator_was_made_for():
    """Sequenced for the human glove movements, published for the scripted grasps designed through it."""
    from synteleop.tools.experiment import default_map

    assert default_map("human") == "coupled"
    assert {default_map(o) for o in ("top_grasp", "power_grasp", "pinch_grasp")} == {"published"}


def test_the_operator_chooses_a_movement_that_ends_open_enough_for_the_object(tmp_path, drake_models_dir):
    """Rule 7: with choose_by_size the closed-loop operator plays one of the drawn subject's movements whose hand
    ends at least as open as the object is wide; open loop (the published protocol) and without the rule, the
    draw is the one it always was."""
    import dataclasses

    from synteleop import shared
    from synteleop.sim.objects import visible_width
    from synteleop.tools import experiment as E

    require_shared("data/synergies/west_hogan_2024/X_R2G_bySubject.mat")
    movements = E._movements(str(shared.west_hogan_file("X_R2G_bySubject.mat")))
    apertures = E._apertures(movements)
    cube = E.object_setup("cube_mu0.8").object
    width = visible_width(cube, str(drake_models_dir))
    assert width == pytest.approx(0.055)
    for subject in range(movements.shape[0]):
        chosen = E._sized_movements(movements, subject, cube)
        assert chosen and all(apertures[subject, k] >= width for k in chosen)
        assert len(chosen) < movements.shape[1] or apertures[subject].min() >= width
    wide = dataclasses.replace(cube, shape="box", box_size=[0.5, 0.5, 0.05])  # wider than any recorded hand opens
    assert E._sized_movements(movements, 0, wide) == list(range(movements.shape[1]))

    def drawn(feedback, operator_config=""):
        spec = TrialSpec("cube_mu0.8", "all", 0, 0, "human", "pd", 0.002, 0.01, "", False, map_file="sequenced",
                         feedback=feedback, operator_config=operator_config)  # fmt: skip
        rng = E.trial_rng(spec.seed, spec.object_key, spec.index)
        return E._trial_operator(spec, rng, 4.2, 1, cube)[1]

    from synteleop.config import packaged

    without = tmp_path / "operator_without_rules_7_and_8.yaml"
    text = Path(packaged(E.OPERATOR_CONFIG)).read_text()
    for rule in ("choose_by_size", "choose_opposed"):
        assert f"{rule}: true" in text
        text = text.replace(f"{rule}: true", f"{rule}: false")
    without.write_text(text)
    assert drawn("visual", str(without)) == drawn("none")
    chosen = drawn("visual")
    s, m = (int(v) for v in chosen[1:].split("m"))
    assert m in E._sized_movements(movements, s, cube) and apertures[s, m] >= width


def test_the_operator_plays_only_movements_whose_thumb_turns_toward_opposition():
    """Rule 8: with choose_opposed, of rule 7's movements only those whose thumb CMC rotation ends more than
    opposed_rad beyond its start are played; rule 7's alone where none passes both; without the rule, rule 7's."""
    import dataclasses

    from synteleop import shared
    from synteleop.tools import experiment as E

    require_shared("data/synergies/west_hogan_2024/X_R2G_bySubject.mat")
    movements = E._movements(str(shared.west_hogan_file("X_R2G_bySubject.mat")))
    config = E._operator_config(TrialSpec("sphere_mu0.2", "all", 0, 0, "human", "pd", 0.002, 0.01, "", False))
    assert config.choose_by_size and config.choose_opposed and config.opposed_rad == pytest.approx(0.05)
    turns = E._thumb_turns(movements)
    assert sorted(map(tuple, np.argwhere(turns <= config.opposed_rad).tolist())) == [(6, 10), (6, 13), (6, 15), (6, 19)]
    sphere = E.object_setup("sphere_mu0.2").object
    for subject in range(movements.shape[0]):
        sized = E._sized_movements(movements, subject, sphere)
        chosen = E._chosen_movements(movements, subject, sphere, config)
        assert chosen == [k for k in sized if turns[subject, k] > config.opposed_rad]
    assert E._chosen_movements(movements, 6, sphere, config) == [2, 7, 12, 17]
    off = dataclasses.replace(config, choose_opposed=False)
    assert E._chosen_movements(movements, 6, sphere, off) == [2, 7, 10, 12, 13, 15, 17, 19]
    never = dataclasses.replace(config, opposed_rad=10.0)  # no recorded thumb turns this far
    assert E._chosen_movements(movements, 6, sphere, never) == E._sized_movements(movements, 6, sphere)
    neither = dataclasses.replace(config, choose_by_size=False, choose_opposed=False)
    assert E._chosen_movements(movements, 6, sphere, neither) == list(range(movements.shape[1]))
