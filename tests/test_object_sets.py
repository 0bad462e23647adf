"""`--object-set NAME`: the packaged sets, their draws, bad set files, and the experiment's use of them."""

import argparse

import pytest

from synteleop.config import ConfigError
from synteleop.object_sets import ObjectDraw, drawn_specs, load_object_sets, set_specs
from synteleop.object_spec import parse_object_spec

# The README's tables of set C (every object) and set E (every sphere), as those runs gave them.
SET_C = [
    "ycb:010_potted_meat_can,mu=0.5",
    "box:x=0.057,y=0.073,z=0.063,mu=0.5,mass=0.18",
    "sphere:r=0.031,mu=0.57,mass=0.18",
    "sphere:r=0.041,mu=0.46,mass=0.11",
    "sphere:r=0.032,mu=0.77,mass=0.08",
    "sphere:r=0.044,mu=0.54,mass=0.09",
    "sphere:r=0.026,mu=0.76,mass=0.14",
    "box:x=0.057,y=0.058,z=0.044,mu=0.58,mass=0.09",
    "box:x=0.079,y=0.051,z=0.069,mu=0.34,mass=0.12",
    "sphere:r=0.048,mu=0.74,mass=0.18",
    "sphere:r=0.030,mu=0.47,mass=0.11",
    "box:x=0.086,y=0.065,z=0.045,mu=0.42,mass=0.14",
]
SET_E = [
    "sphere:r=0.047,mu=0.54,mass=0.09",
    "sphere:r=0.041,mu=0.62,mass=0.19",
    "sphere:r=0.045,mu=0.72,mass=0.12",
    "sphere:r=0.041,mu=0.54,mass=0.07",
    "sphere:r=0.044,mu=0.67,mass=0.15",
    "sphere:r=0.044,mu=0.56,mass=0.11",
    "sphere:r=0.045,mu=0.41,mass=0.17",
    "sphere:r=0.042,mu=0.61,mass=0.15",
]
# Set G as the README's per-object table gives it (drawn and committed before it was run).
SET_G = [
    "ycb:006_mustard_bottle,mu=0.32",
    "box:x=0.067,y=0.047,z=0.076,mu=0.31,mass=0.18",
    "box:x=0.088,y=0.084,z=0.050,mu=0.51,mass=0.12",
    "sphere:r=0.025,mu=0.44,mass=0.11",
    "box:x=0.064,y=0.062,z=0.087,mu=0.78,mass=0.18",
    "sphere:r=0.050,mu=0.6,mass=0.19",
    "sphere:r=0.028,mu=0.36,mass=0.16",
    "sphere:r=0.039,mu=0.47,mass=0.1",
    "box:x=0.042,y=0.054,z=0.063,mu=0.53,mass=0.13",
    "sphere:r=0.035,mu=0.45,mass=0.11",
    "sphere:r=0.040,mu=0.59,mass=0.06",
    "sphere:r=0.046,mu=0.34,mass=0.13",
]
# Objects the README names in sets B, D and F (the per-object tables and the grasp_s screen).
NAMED = {
    "B": ["ycb:006_mustard_bottle", "sphere:r=0.049,mu=0.53,mass=0.19", "cylinder:r=0.035,h=0.092,mu=0.32,mass=0.05"],
    "D": ["ycb:003_cracker_box,mu=0.63", "cylinder:r=0.028,h=0.081,mu=0.33,mass=0.16",
          "cylinder:r=0.034,h=0.041,mu=0.58,mass=0.16", "cylinder:r=0.040,h=0.127,mu=0.32,mass=0.1"],
    "F": ["ycb:006_mustard_bottle,mu=0.68"],
}  # fmt: skip


def test_the_packaged_sets_are_the_readmes():
    sets = load_object_sets()
    assert list(sets) == ["A", "B", "C", "D", "E", "F", "G"]
    assert set_specs("C", sets) == SET_C
    assert set_specs("E", sets) == SET_E
    for name, named in NAMED.items():
        specs = set_specs(name, sets)
        assert len(specs) == 12 and set(named) <= set(specs), name
    assert set_specs("G", sets) == SET_G
    assert len(set_specs("A", sets)) == 12
    for name in sets:
        specs = set_specs(name, sets)
        assert len(set(specs)) == len(specs), name
        for text in specs:
            parse_object_spec(text)  # raises on a malformed spec


def test_a_draw_is_its_seed_and_ranges():
    draw = ObjectDraw(seed=3, count=40)
    assert drawn_specs(draw) == drawn_specs(ObjectDraw(seed=3, count=40))
    assert drawn_specs(draw) != drawn_specs(ObjectDraw(seed=4, count=40))
    kinds = {parse_object_spec(t).kind for t in drawn_specs(draw)}
    assert kinds == {"sphere", "box", "cylinder"}
    for text in drawn_specs(draw):
        spec = parse_object_spec(text)
        assert 0.3 <= spec.values["mu"] <= 0.8 and 0.05 <= spec.values["mass"] <= 0.2
        if spec.kind == "sphere":
            assert 0.025 <= spec.values["r"] <= 0.05
    only = drawn_specs(ObjectDraw(seed=3, count=5, shapes=["sphere"], sphere_r=[0.0405, 0.05]))
    assert all(0.040 <= parse_object_spec(t).values["r"] <= 0.05 for t in only)
    ycb = drawn_specs(ObjectDraw(seed=3, count=1, ycb_models=["003_cracker_box"]))
    assert ycb[0].startswith("ycb:003_cracker_box,mu=") and len(ycb) == 2


def test_unknown_set_names_the_known_ones():
    with pytest.raises(ConfigError, match=r"unknown object set 'Z'; known: A, B, C, D, E, F, G"):
        set_specs("Z")


@pytest.mark.parametrize(
    "text, message",
    [
        # A flow list splits a ycb spec at its comma: the stray "mu=0.5" is named.
        ("sets:\n  X:\n    specs: [ycb:010_potted_meat_can,mu=0.5]\n", "unknown kind 'mu=0.5'"),
        ("sets:\n  X:\n    draw: {seed: 1, count: 2, sphere_r: [0.05, 0.02]}\n", "set 'X': draw.sphere_r"),
        ("sets:\n  X:\n    draw: {seed: 1, count: 2, shapes: [cone]}\n", "set 'X': draw.shapes"),
        ("sets:\n  X:\n    about: nothing in it\n", "set 'X': a set needs specs or draw.count"),
        ("sets:\n  X:\n    spec: [cube_mu0.2]\n", "spec"),
    ],
)
def test_a_bad_set_file_names_the_file_and_the_fault(tmp_path, text, message):
    path = tmp_path / "sets.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="sets.yaml") as caught:
        load_object_sets(path)
    assert message in str(caught.value)


def test_the_experiment_runs_a_set_after_the_given_objects(monkeypatch, tmp_path):
    from synteleop.tools import experiment

    seen = []

    def stop(specs, *_args):
        seen.extend(specs)
        raise SystemExit(0)

    monkeypatch.setattr(experiment, "_run_all", stop)
    parser = argparse.ArgumentParser()
    experiment.add_arguments(parser)
    args = parser.parse_args(["--object", "cube_mu0.2", "--object-set", "E", "--conditions", "all", "--trials", "1",
                              "--no-logs", "--out", str(tmp_path)])  # fmt: skip
    with pytest.raises(SystemExit):
        experiment.run(args)
    assert [s.object_key for s in seen] == ["cube_mu0.2", *SET_E]
