"""`--object SPEC`: the parser, its errors (in the CLI too), the five presets, and the new shapes in Drake."""

import dataclasses
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from synteleop.object_spec import PRESETS, ObjectSpecError, parse_object_spec, ycb_names

YCB = [
    "003_cracker_box",
    "004_sugar_box",
    "005_tomato_soup_can",
    "006_mustard_bottle",
    "009_gelatin_box",
    "010_potted_meat_can",
]
NEW = [
    "ycb:003_cracker_box",
    "ycb:005_tomato_soup_can,mu=0.5",
    "sphere:r=0.03,mu=0.8,mass=0.1",
    "box:x=0.05,y=0.06,z=0.07,mu=0.8,mass=0.1",
    "cylinder:r=0.03,h=0.12,mu=0.8,mass=0.1",
]
SYNTELEOP = Path(sys.executable).with_name("synteleop")


@pytest.mark.parametrize(
    "text, kind, name, values",
    [
        ("ycb:003_cracker_box", "ycb", "003_cracker_box", {}),
        ("ycb:004_sugar_box,mu=0.4", "ycb", "004_sugar_box", {"mu": 0.4}),
        ("sphere:r=0.03,mu=0.8,mass=0.1", "sphere", "", {"r": 0.03, "mu": 0.8, "mass": 0.1}),
        (
            "box:mass=2,z=0.07,y=6e-2, x=0.05 ,mu=0.3",
            "box",
            "",
            {"x": 0.05, "y": 0.06, "z": 0.07, "mu": 0.3, "mass": 2.0},
        ),
        ("cylinder:r=0.03,h=0.12,mu=1,mass=0.25", "cylinder", "", {"r": 0.03, "h": 0.12, "mu": 1.0, "mass": 0.25}),
    ],
)
def test_every_kind_parses(text, kind, name, values):
    spec = parse_object_spec(text, YCB)
    assert (spec.text, spec.kind, spec.name, spec.values) == (text, kind, name, values)
    assert spec.mu == values.get("mu", -1.0)
    # The canonical form parses back to the same object, and the seed stream follows it.
    again = parse_object_spec(spec.canonical(), YCB)
    assert (again.kind, again.name, again.values) == (kind, name, values)
    assert spec.seed_index == again.seed_index == len(PRESETS) + zlib.crc32(spec.canonical().encode())


def test_seed_streams_of_new_objects_differ_from_the_presets_and_each_other():
    indices = [parse_object_spec(t).seed_index for t in NEW]
    assert len(set(indices)) == len(NEW)
    assert min(indices) >= len(PRESETS)
    # Same object, other spelling: same stream; another object: another.
    assert parse_object_spec("box:y=0.06,x=5e-2,z=0.070,mass=0.1,mu=0.8").seed_index == indices[3]


@pytest.mark.parametrize(
    "text, field",
    [
        ("cone:r=0.03", "unknown kind 'cone'"),
        ("cube", "unknown kind 'cube'"),
        ("box:x=0.05", "missing keys y, z, mu, mass"),
        ("sphere:r=0.03,mu=0.8", "missing key mass"),
        ("sphere:r=0.03,mu=0.8,mass=0.1,colour=2", "unknown key 'colour'"),
        ("ycb:003_cracker_box,mass=1", "unknown key 'mass'"),
        ("box:x=0.05,y=wide,z=0.05,mu=0.8,mass=0.1", "y='wide' is not a number"),
        ("cylinder:r=0.03,h=0,mu=0.8,mass=0.1", "h=0 must be a finite number > 0"),
        ("cylinder:r=0.03,h=0.1,mu=-0.8,mass=0.1", "mu=-0.8 must be a finite number > 0"),
        ("sphere:r=inf,mu=0.8,mass=0.1", "r=inf must be a finite number > 0"),
        ("sphere:r=0.03,r=0.04,mu=0.8,mass=0.1", "key 'r' given twice"),
        ("sphere:r0.03,mu=0.8,mass=0.1", "field 'r0.03' is not KEY=VALUE"),
        ("ycb:", "ycb needs a model name"),
        ("ycb:001_chips_can", "unknown ycb model '001_chips_can'; available: " + ", ".join(YCB)),
    ],
)
def test_bad_spec_names_the_field(text, field):
    with pytest.raises(ObjectSpecError) as err:
        parse_object_spec(text, YCB)
    message = str(err.value)
    assert field in message and "\n" not in message and repr(text) in message


def test_parser_needs_no_drake():
    code = "import sys; from synteleop.object_spec import parse_object_spec as p; p('ycb:x'); p('box:x=1,y=1,z=1,mu=1,mass=1'); print(sorted(m for m in sys.modules if m.split('.')[0] in ('pydrake', 'drake')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_ycb_names_lists_the_folder(drake_models_dir):
    assert ycb_names(drake_models_dir) == YCB


@pytest.mark.parametrize(
    "argv, field",
    [
        (["--object", "box:x=0.05"], "missing keys y, z, mu, mass"),
        (["--object", "cube_mu0.8", "--object", "ycb:nope"], "unknown ycb model 'nope'; available: 003_cracker_box"),
        (["--objects", "cube_mu0.8", "--object", "torus:r=1"], "unknown kind 'torus'"),
        (["--object", "cube_mu0.8", "--object-set", "Z"], "unknown object set 'Z'; known: A, B, C, D, E, F, G"),
    ],
)
def test_cli_bad_spec_exits_2_with_one_line_before_any_trial(tmp_path, argv, field):
    out = tmp_path / "exp"
    cmd = [str(SYNTELEOP), "experiment", *argv, "--conditions", "all", "--trials", "1", "--jobs", "1",
           "--operator", "top_grasp", "--no-logs", "--json", "--out", str(out)]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0], done.stderr
    assert done.stdout == "" and not out.exists()  # no trial, no progress bar, no output folder


def test_the_five_keys_are_the_unchanged_presets():
    from synteleop.sim.objects import object_preset
    from synteleop.tools.experiment import OBJECTS, object_setup, trial_rng

    assert list(OBJECTS) == ["sphere_mu0.2", "sphere_mu0.8", "cube_mu0.2", "cube_mu0.8", "mustard"]
    for index, (key, (shape, mu)) in enumerate(OBJECTS.items()):
        spec = parse_object_spec(key)
        assert (spec.kind, spec.seed_index, spec.mu) == ("preset", index, mu)
        assert object_setup(key) == object_preset(shape, mu)
        # The trial draws as before --object: stream [seed, position in OBJECTS, trial].
        ref = np.random.default_rng([3, index, 2]).uniform(-1, 1, 4)
        assert np.array_equal(trial_rng(3, key, 2).uniform(-1, 1, 4), ref)
    assert object_setup("cube_mu0.8").center_in_hand == (0.05, 0.0, 0.082)
    assert object_setup("mustard").object.rpy_deg == [0.0, 90.0, 0.0]


def test_grasp_rule_uses_only_the_resting_box(drake_models_dir):
    from synteleop.sim.objects import (
        ALONG_FINGERS,
        CUBE_SIZE,
        NEAR_FACE_ALONG,
        PALM_ABOVE_TABLE,
        PALM_ABOVE_TOP,
        SPHERE_ALONG_FINGERS,
        SPHERE_NEAR_ALONG,
        SPHERE_PALM_ABOVE_TABLE,
        SPHERE_PALM_ABOVE_TOP,
        grasp_center_in_hand,
        object_grasp,
    )
    from synteleop.sim.scene import resting_box
    from synteleop.tools.experiment import object_setup

    # The rule reproduces the cube preset from the cube's box.
    cube = object_setup("cube_mu0.8")
    assert grasp_center_in_hand(*resting_box(cube.object)) == pytest.approx(cube.center_in_hand, abs=1e-12)
    # ... and, for a sphere, the sphere preset from its box; other spheres keep its clearance and reach.
    preset = object_setup("sphere_mu0.2")
    assert grasp_center_in_hand(*resting_box(preset.object), sphere=True) == pytest.approx(
        preset.center_in_hand, abs=1e-12
    )
    big = object_grasp(parse_object_spec("sphere:r=0.045,mu=0.5,mass=0.08"))
    top = resting_box(big.object)[1][2]
    # Larger than the preset, its nearest point along the fingers stays where the preset's is.
    assert big.center_in_hand == pytest.approx((top + SPHERE_PALM_ABOVE_TOP, 0.0, SPHERE_NEAR_ALONG + top))
    assert big.center_in_hand[0] == pytest.approx(0.057)  # its collision top 44.5 mm up
    assert (SPHERE_NEAR_ALONG, big.center_in_hand[2]) == pytest.approx((0.0655, 0.110))
    same = object_grasp(parse_object_spec("sphere:r=0.04,mu=0.5,mass=0.08"))
    assert same.center_in_hand[2] == SPHERE_ALONG_FINGERS
    assert SPHERE_PALM_ABOVE_TOP < PALM_ABOVE_TOP
    box = object_grasp(parse_object_spec("box:x=0.05,y=0.06,z=0.07,mu=0.8,mass=0.1"))
    assert box.center_in_hand == pytest.approx((0.035 + PALM_ABOVE_TOP, 0.0, ALONG_FINGERS))
    # Lower than the preset of its kind, an object is grasped with the palm as high above the table
    # as the preset's (body origin at mid-height here, so the table is half the height below it).
    assert (PALM_ABOVE_TABLE, SPHERE_PALM_ABOVE_TABLE) == pytest.approx((0.0775, 0.0915))
    low_sphere = object_grasp(parse_object_spec("sphere:r=0.027,mu=0.5,mass=0.08"))
    assert low_sphere.center_in_hand == pytest.approx((SPHERE_PALM_ABOVE_TABLE - 0.0265, 0.0, SPHERE_ALONG_FINGERS))
    low_box = object_grasp(parse_object_spec("box:x=0.05,y=0.06,z=0.035,mu=0.8,mass=0.1"))
    assert low_box.center_in_hand == pytest.approx((PALM_ABOVE_TABLE - 0.0175, 0.0, ALONG_FINGERS))
    assert low_box.center_in_hand[0] - 0.0175 == pytest.approx(0.0425)  # the palm plane 42.5 mm above its top
    # Longer along the fingers than the cube, a box keeps its near face (the thumb's) where the cube's is,
    # turned or not; up to the cube's length, its centre stays exactly where the cube's is.
    assert NEAR_FACE_ALONG == pytest.approx(0.0545)
    for text in ("box:x=0.09,y=0.1,z=0.05,mu=0.8,mass=0.1", "box:x=0.1,y=0.09,z=0.05,mu=0.8,mass=0.1"):
        assert object_grasp(parse_object_spec(text)).center_in_hand[2] - 0.045 == pytest.approx(NEAR_FACE_ALONG)
    for length in (0.04, CUBE_SIZE):
        short = object_grasp(parse_object_spec(f"box:x={length},y=0.06,z=0.05,mu=0.8,mass=0.1"))
        assert short.center_in_hand[2] == ALONG_FINGERS
    # An off-centre model (the mustard's collision box sits 15 mm along its y): the box, not the
    # body origin, is centred at the presets' place and under the hand.
    mustard = object_grasp(parse_object_spec("ycb:006_mustard_bottle"), str(drake_models_dir))
    lo, hi = resting_box(mustard.object, str(drake_models_dir))
    centre_W = np.asarray(mustard.object.xyz[:2]) + 0.5 * (lo + hi)[:2]
    assert centre_W == pytest.approx([0.55, 0.0], abs=1e-9) and abs(0.5 * (lo + hi)[1]) > 0.01
    above = max(PALM_ABOVE_TOP, PALM_ABOVE_TABLE - (hi - lo)[2])  # its collision box: 53 mm high
    along = NEAR_FACE_ALONG + 0.5 * (hi - lo)[0] - 0.5 * (lo + hi)[0]  # 91 mm along the fingers
    assert mustard.center_in_hand == pytest.approx((hi[2] + above, -0.5 * (lo + hi)[1], along))
    assert mustard.center_in_hand[2] == pytest.approx(0.100, abs=1e-4)


def test_resting_box_follows_the_orientation():
    from synteleop.sim.config import ObjectConfig
    from synteleop.sim.scene import resting_box

    upright = ObjectConfig(shape="cylinder", size=0.03, height=0.12)
    lo, hi = resting_box(upright)
    assert hi == pytest.approx([0.03, 0.03, 0.06]) and lo == pytest.approx(-hi)
    lying = dataclasses.replace(upright, rpy_deg=[90.0, 0.0, 0.0])
    assert resting_box(lying)[1] == pytest.approx([0.03, 0.06, 0.03])
    tilted = ObjectConfig(shape="box", box_size=[0.1, 0.02, 0.02], rpy_deg=[0.0, 0.0, 45.0])
    # Yawed 45 deg, the collision geometry's reach is the inset box's corner (0.0495, 0.0095), not
    # the visual corner's: the corner spheres round it off.
    inset_corner = (0.05 - 0.0005) + (0.01 - 0.0005)
    assert resting_box(tilted)[1][:2] == pytest.approx([inset_corner / np.sqrt(2)] * 2)


def _settle(obj, times=(1.0, 1.5)):
    """The object alone on the table: its initial pose and its poses at `times` [s]."""
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from synteleop.sim.config import load_sim_config
    from synteleop.sim.scene import add_object, add_table

    config = load_sim_config()
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.002, discrete_contact_approximation="sap"), builder)
    _, body, X0 = add_object(plant, obj, config, add_table(plant, config))
    plant.Finalize()
    simulator = Simulator(builder.Build())
    context = plant.GetMyContextFromRoot(simulator.get_context())
    poses = []
    for t in times:
        simulator.AdvanceTo(t)
        poses.append(plant.EvalBodyPoseInWorld(context, body))
    return X0, poses


def _angle(X_a, X_b) -> float:
    return (X_a.rotation().inverse() @ X_b.rotation()).ToAngleAxis().angle()


@pytest.mark.parametrize("text", NEW + ["ycb:" + n for n in YCB if n not in ("003_cracker_box", "005_tomato_soup_can")])
def test_new_object_starts_on_the_table_and_stays(text):
    from synteleop.sim.objects import object_grasp
    from synteleop.sim.scene import resting_box

    obj = object_grasp(parse_object_spec(text)).object
    X0, (X1, X2) = _settle(obj)
    # Placed with its lowest collision point on the table top (z = 0), its box centred at the presets' x, y.
    lo, hi = resting_box(obj)
    assert X0.translation()[2] == pytest.approx(-lo[2], abs=1e-12) and -lo[2] > 0.005
    assert X0.translation()[:2] + 0.5 * (lo + hi)[:2] == pytest.approx([0.55, 0.0], abs=1e-9)
    # By 1 s it has not rolled, tipped or sunk more than point contact sinks it (the soup can's
    # cylinder lying on the table: 2.4 mm), and from 1 s to 1.5 s it stays put. (Its pose, not
    # Drake's reported velocity: for that can's cylinder-box point contact the velocity stays at
    # ~7 mm/s while the pose does not move.)
    moved = X1.translation() - X0.translation()
    assert np.linalg.norm(moved[:2]) < 1e-3 and -3e-3 < moved[2] <= 1e-6, moved
    assert _angle(X0, X1) < 0.01
    assert np.linalg.norm(X2.translation() - X1.translation()) < 5e-5 and _angle(X1, X2) < 1e-3


def test_new_shapes_build_in_the_robot_scene(drake_models_dir):
    from synteleop.drake_models import ycb_sdf
    from synteleop.sim.config import load_sim_config
    from synteleop.sim.objects import object_grasp
    from synteleop.sim.server import build_simulation

    config = load_sim_config()
    config.drake_models = str(drake_models_dir)
    objects = []
    for k, text in enumerate(["ycb:003_cracker_box", "ycb:004_sugar_box,mu=0.5", NEW[3], NEW[4]]):
        obj = object_grasp(parse_object_spec(text)).object
        objects.append(dataclasses.replace(obj, xyz=[0.45 + 0.15 * (k % 2), -0.3 + 0.2 * k, 0.0]))
    config.objects = objects
    server = build_simulation(config, command_source="queue")
    plant, inspector = server.plant, server.handles.scene_graph.model_inspector()
    assert set(server.handles.objects) == {"003_cracker_box", "004_sugar_box", "box", "cylinder"}
    assert plant.get_body(server.handles.object_bodies["003_cracker_box"].index()).default_mass() == 0.411
    assert plant.GetModelInstanceName(server.handles.objects["004_sugar_box"]) == "004_sugar_box"
    assert ycb_sdf("004_sugar_box").endswith("ycb/004_sugar_box.sdf")

    def frictions(name):
        ids = plant.GetCollisionGeometriesForBody(server.handles.object_bodies[name])
        props = [inspector.GetProximityProperties(g).GetProperty("material", "coulomb_friction") for g in ids]
        return {(f.static_friction(), f.dynamic_friction()) for f in props}

    assert frictions("003_cracker_box") == {(1.0, 1.0)}  # the model's (Drake's default)
    assert frictions("004_sugar_box") == {(0.5, 0.5)}
    assert frictions("box") == frictions("cylinder") == {(0.8, 0.8)}
    box = server.handles.object_bodies["box"]
    assert plant.get_body(box.index()).default_mass() == 0.1
    names = [
        inspector.GetName(g) for g in plant.GetCollisionGeometriesForBody(server.handles.object_bodies["cylinder"])
    ]
    assert sum("_rim_" in n for n in names) == 16
    z0 = {o.name: server.object_pose(o.name).translation()[2] for o in objects}
    server.advance_to(0.05, [])
    for name, z in z0.items():
        assert z > 0.005 and server.object_pose(name).translation()[2] == pytest.approx(z, abs=1e-3), name
