"""An object spec (synteleop.object_spec) as a scene object and where the hand grasps it.

The five presets are `object_preset`'s three shapes (the published protocol's objects, with where
the hand grasps them and sim-check's finger and thumb targets). Every other object rests on the
table in its model orientation (rpy 0; z_on_table), its bounding box centred at the presets'
x, y (OBJECT_XY), and is grasped by the rule of `grasp_center_in_hand` (a sphere's clearance is the
sphere preset's, every other object's the cube preset's).
"""

import dataclasses as dc

import numpy as np

from synteleop.object_spec import PRESETS, ObjectSpec

from .config import ObjectConfig
from .scene import resting_box, visible_box

# The published protocol's objects stand here in W [m] (the experiment offsets them per trial).
OBJECT_XY = (0.55, 0.0)
PRESET_SHAPES = ("sphere", "cube", "mustard")
# Fingers (index, middle, ring: joint_1..3 etc.) closing targets of sim-check's scripted grasp [rad];
# the PD saturates at the 0.7 N m effort limit long before reaching them.
FINGER_CLOSE = (1.3, 1.2, 1.0)
SPHERE_RADIUS = 0.04  # the sphere presets' [m]
CUBE_SIZE = 0.055  # the cube presets' edge [m]


@dc.dataclass(frozen=True)
class GraspSpec:
    """Object preset and where its centre sits in the hand frame H at the grasp."""

    object: ObjectConfig
    # Object centre in H at the grasp pose [m]: x below the palm, z along the fingers.
    center_in_hand: tuple[float, float, float]
    # Where the opposed thumb's tip point goes, in H [m].
    thumb_tip_in_hand: tuple[float, float, float]
    # Finger flexion targets (MCP, PIP, DIP) [rad] of index/middle/ring, or a
    # middle-fingertip target in H [m] solved by FK (the target lies inside the
    # object so the saturated PD squeezes it).
    finger_close: tuple[float, float, float] | None = FINGER_CLOSE
    finger_tip_in_hand: tuple[float, float, float] | None = None
    hand_yaw: float = 0.0  # the top grasp's turn of the palm-down hand about z_W [rad] (arm_plan.top_rotation)


def object_preset(name: str, mu: float) -> GraspSpec:
    """The test objects of the issue; mu is the object's Coulomb friction [-]."""
    xyz = [OBJECT_XY[0], OBJECT_XY[1], 0.0]
    if name == "sphere":
        # Palm 1 mm above the top; fingertips and thumb reach below the equator.
        obj = ObjectConfig(name="sphere", shape="sphere", size=SPHERE_RADIUS, mass=0.1, mu=mu, xyz=xyz)
        return GraspSpec(obj, (0.052, 0.0, 0.105), (0.068, 0.0, 0.055))
    if name == "cube":
        # Palm 1.2 cm above the top face so the fingertips stay off the table (the
        # table's friction would pin them); the middle fingertip's target lies
        # 0.8 cm inside the cube's centre line so the saturated PD squeezes it.
        obj = ObjectConfig(name="cube", shape="cube", size=CUBE_SIZE, mass=0.1, mu=mu, xyz=xyz)
        return GraspSpec(obj, (0.05, 0.0, 0.082), (0.058, 0.0, 0.047), None, (0.055, 0.0, 0.074))
    if name == "mustard":
        # Lying on its side: its 0.09 m width vertical, its 0.052 m thickness
        # across the fingers' wrap, its length along the finger row.
        obj = ObjectConfig(
            name="mustard", shape="mustard", mu=mu, xyz=[xyz[0], xyz[1] - 0.015, 0.0], rpy_deg=[0.0, 90.0, 0.0]
        )
        return GraspSpec(obj, (0.059, 0.0, 0.082), (0.075, 0.0, 0.046))
    raise ValueError(f"unknown object {name!r}; choose from {PRESET_SHAPES}")


# Height of hand_root's palm plane (x_H = 0) above the object's top [m]: the cube preset's
# (0.05 - 0.0275), i.e. the palm's front face (measures.PALM_CENTER_H, x_H = 0.011) 11.5 mm above.
PALM_ABOVE_TOP = 0.0225
# Where the bounding box's centre sits along the fingers (z_H) [m]: the cube's and mustard's value.
ALONG_FINGERS = 0.082
# A sphere (a body that narrows toward the table) is grasped as the sphere preset is: hand_root's
# palm plane 12.5 mm above its collision top (the palm's front face 1 mm above its drawn top), its
# centre 0.105 m out along the fingers, so that the fingertips and the thumb close below its
# equator. With the cube's clearance a small sphere rolled out from under the closing hand (README,
# "The thumb's path: the ablation continued", objects never tuned on).
SPHERE_PALM_ABOVE_TOP = 0.0125
SPHERE_ALONG_FINGERS = 0.105
# The palm plane is never lower above the table than the preset's of the object's kind [m]: for the
# cube the clearance above its top was set so that the closing fingertips stay off the table, and
# above a lower object the same clearance brings them onto it (a 54 mm sphere: thumb and index tip
# pressed 10-20 N on the table from the start of the hold, the sphere untouched until the rise).
# (Heights of the presets' collision geometry: the cube's corner spheres touch its visual corners,
# the sphere's collision sphere is inset.)
SPHERE_COLLISION_RADIUS = SPHERE_RADIUS - ObjectConfig.collision_inset  # the sphere presets' [m]
PALM_ABOVE_TABLE = CUBE_SIZE + PALM_ABOVE_TOP
SPHERE_PALM_ABOVE_TABLE = 2.0 * SPHERE_COLLISION_RADIUS + SPHERE_PALM_ABOVE_TOP
# An object longer along the fingers (z_H) than the cube keeps its near face, the one the thumb closes
# on, where the cube's is: ALONG_FINGERS - CUBE_SIZE / 2 = 54.5 mm out along the fingers [m]. Centred
# where the cube is, a longer box's near face is nearer the palm, and the sweeping thumb struck it and
# pushed it away (the potted meat can turned, 79 mm along the fingers: the thumb met its face at
# z_H 46 mm and lost it 0.1 s later, the can 4 mm further out; with the near face at 59 mm the thumb
# met it at 58 mm and stayed on it).
NEAR_FACE_ALONG = ALONG_FINGERS - 0.5 * CUBE_SIZE
# Likewise a sphere larger than the preset keeps its nearest point along the fingers where the
# preset's is: SPHERE_ALONG_FINGERS less the preset's collision radius, 65.5 mm [m]. (Centred where the
# preset is, a 49 mm sphere rolled 13-19 mm out along the fingers while only the thumb closed, in each of
# three failed trials traced; the fingers then pressed it on the table and it squirted out in the rise.)
SPHERE_NEAR_ALONG = SPHERE_ALONG_FINGERS - SPHERE_COLLISION_RADIUS
# The top grasp's turn about z_W [rad] for an object narrower along y_W than along x_W: the fingers
# then point along +y_W and the thumb towards the robot. Either quarter turn leaves the arm's path
# the same least joint-limit margin (0.34 rad at joint 6, the box 70 x 50 x 80 mm).
QUARTER_TURN = 0.5 * np.pi


@dc.dataclass(frozen=True)
class ObjectGrasp:
    """What a trial needs of an object: its scene config and G (its body origin at the grasp) in H [m]."""

    object: ObjectConfig
    center_in_hand: tuple[float, float, float]
    hand_yaw: float = 0.0


def grasp_center_in_hand(lo: np.ndarray, hi: np.ndarray, sphere: bool = False) -> tuple[float, float, float]:
    """Where the body origin sits in H at the grasp, from the resting bounding box [lo, hi] (W axes,
    relative to the origin) [m]. Palm down (x_H = -z_W, y_H = y_W, z_H = x_W): the palm plane
    PALM_ABOVE_TOP above the top face but at least PALM_ABOVE_TABLE above the box's bottom (the
    table), the box centred across the hand (y_H) and ALONG_FINGERS out along them, or further for a box
    longer along them than the cube: its near face stays at NEAR_FACE_ALONG. Derived from
    the cube preset, which it reproduces exactly (0.05, 0, 0.082): the cube's clearance was set so
    the scripted top grasp's fingertips close without touching the table (the human operator's
    curling fingertips do press on it: README, "The thumb that never turns in"). For the mustard
    preset the rule gives x 0.068 (the preset: 0.059, placed lower by hand) and z 0.082 (the same).
    A `sphere` takes the sphere preset's clearances and reach instead (SPHERE_PALM_ABOVE_TOP,
    SPHERE_PALM_ABOVE_TABLE, SPHERE_ALONG_FINGERS; larger than the preset, its nearest point at
    SPHERE_NEAR_ALONG), which it reproduces for the preset's box."""
    centre = 0.5 * (np.asarray(lo, float) + np.asarray(hi, float))
    across = float(-centre[1]) + 0.0  # + 0.0: 0.0, not -0.0, for a centred box
    if sphere:
        above, along, floor = SPHERE_PALM_ABOVE_TOP, SPHERE_ALONG_FINGERS, SPHERE_PALM_ABOVE_TABLE
        half = SPHERE_COLLISION_RADIUS  # SPHERE_NEAR_ALONG = along - half
    else:
        above, along, floor, half = PALM_ABOVE_TOP, ALONG_FINGERS, PALM_ABOVE_TABLE, 0.5 * CUBE_SIZE
    above = max(above, floor - float(hi[2] - lo[2]))
    along += max(0.0, 0.5 * float(hi[0] - lo[0]) - half)  # never nearer the palm than the preset's
    return (float(hi[2] + above), across, float(along - centre[0]))


def visible_width(obj: ObjectConfig, drake_models: str = "") -> float:
    """The narrowest horizontal extent of the object's visible box [m]: how wide a hand must open to span it."""
    lo, hi = visible_box(obj, drake_models)
    return float(min(hi[0] - lo[0], hi[1] - lo[1]))


def object_config(spec: ObjectSpec) -> ObjectConfig:
    """The spec's ObjectConfig, origin at OBJECT_XY (moved later so its bounding box is centred there)."""
    v, mu, xyz = spec.values, spec.mu, [OBJECT_XY[0], OBJECT_XY[1], 0.0]
    if spec.kind == "ycb":
        return ObjectConfig(name=spec.name, shape="ycb", model=spec.name, mu=mu, xyz=xyz)
    common = dict(name=spec.kind, shape=spec.kind, mass=v["mass"], mu=mu, xyz=xyz)
    if spec.kind == "sphere":
        return ObjectConfig(size=v["r"], **common)
    if spec.kind == "box":
        return ObjectConfig(box_size=[v["x"], v["y"], v["z"]], **common)
    if spec.kind == "cylinder":
        return ObjectConfig(size=v["r"], height=v["h"], **common)
    raise ValueError(f"{spec.text!r}: no scene object for kind {spec.kind!r}")


def object_grasp(spec: ObjectSpec, drake_models: str = ""):
    """The preset's GraspSpec for the five keys, else an ObjectGrasp by the generic rule."""
    if spec.kind == "preset":
        return object_preset(*PRESETS[spec.name])
    obj = object_config(spec)
    lo, hi = resting_box(obj, drake_models)
    centre = 0.5 * (lo + hi)
    obj = dc.replace(obj, xyz=[OBJECT_XY[0] - float(centre[0]), OBJECT_XY[1] - float(centre[1]), 0.0])
    yaw = spanning_yaw(hi - lo)
    if yaw:
        lo, hi = quarter_turned_box(lo, hi)
    return ObjectGrasp(obj, grasp_center_in_hand(lo, hi, sphere=spec.kind == "sphere"), yaw)


def spanning_yaw(size) -> float:
    """The top grasp's turn about z_W [rad] for a box of extents `size` along x_W, y_W, z_W [m]: the
    fingers along its narrower horizontal extent, so that thumb and fingers span the width the
    operator preshapes for (visible_width). QUARTER_TURN if y_W is strictly the narrower, else 0."""
    return QUARTER_TURN if float(size[1]) < float(size[0]) else 0.0


def quarter_turned_box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """The box [lo, hi] (W axes) [m] in W turned by QUARTER_TURN about z_W: x' = y_W, y' = -x_W."""
    return np.array([lo[1], -hi[0], lo[2]]) + 0.0, np.array([hi[1], -lo[0], hi[2]]) + 0.0
