"""Build the MultibodyPlant + SceneGraph of the scene: iiwa14, Allegro right hand, table, objects.

Frames: W world (z up, origin at the iiwa base); L7 `iiwa_link_7`; H the
Allegro `hand_root`. The hand is welded with X_L7H from `MountConfig`.
Joints are always addressed by name: `IIWA_JOINT_NAMES` (iiwa_joint_1..7) and
`ALLEGRO_JOINT_NAMES` (joint_0..joint_15: index 0-3, middle 4-7, ring 8-11,
thumb 12-15) are the orders used on every port and in every LCM message. The
plant's own position order for the Allegro is different (0-3, 12-15, 4-11),
which is why nothing here indexes the plant by number.
"""

from __future__ import annotations

import dataclasses as dc
import functools
import logging

import numpy as np

from synteleop.drake_models import ALLEGRO_RIGHT_SDF, IIWA14_URDF, MUSTARD_SDF, make_parser, ycb_sdf
from synteleop.robot import ALLEGRO_JOINT_NAMES, ARM_FLANGE_FRAME, HAND_FRAME, IIWA_JOINT_NAMES

from .config import ObjectConfig, SimConfig

log = logging.getLogger(__name__)

# Object shapes given by a model file, and those placed on the table from their collision geometry.
MODEL_SHAPES = ("mustard", "ycb")
NEW_SHAPES = ("box", "cylinder", "ycb")
# Rim spheres per end of a cylinder (like a cube's corner spheres: stable resting contact points).
RIM_SPHERES = 8


@dc.dataclass
class SceneHandles:
    """What the rest of the simulation needs from the built plant."""

    plant: object
    scene_graph: object
    iiwa: object  # ModelInstanceIndex
    hand: object  # ModelInstanceIndex
    objects: dict[str, object]  # name -> ModelInstanceIndex
    object_bodies: dict[str, object]  # name -> RigidBody
    X_L7H: object  # RigidTransform
    table_top_z: float


def mount_transform(config: SimConfig):
    """X_L7H, the pose of hand_root H in iiwa_link_7 from the config."""
    from pydrake.math import RigidTransform, RollPitchYaw

    return RigidTransform(RollPitchYaw(np.radians(config.mount.rpy_deg)), np.asarray(config.mount.xyz, float))


def add_robot(plant, config: SimConfig):
    """Add iiwa14 (welded to W at its base) and the Allegro right hand (welded to L7).

    Returns (iiwa, hand, X_L7H).
    """
    parser = make_parser(plant, config.drake_models or None)
    (iiwa,) = parser.AddModels(url=IIWA14_URDF)
    (hand,) = parser.AddModels(url=ALLEGRO_RIGHT_SDF)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", iiwa))
    X_L7H = mount_transform(config)
    plant.WeldFrames(plant.GetFrameByName(ARM_FLANGE_FRAME, iiwa), plant.GetFrameByName(HAND_FRAME, hand), X_L7H)
    return iiwa, hand, X_L7H


def _object_rest_height(obj: ObjectConfig, drake_models: str = "") -> float:
    """Height of the body origin above the table when resting in its configured rpy [m]."""
    from pydrake.math import RollPitchYaw, RotationMatrix

    if obj.shape in NEW_SHAPES:
        return -resting_box(obj, drake_models)[0][2]
    if obj.shape == "sphere":
        return obj.size - obj.collision_inset
    R = RotationMatrix(RollPitchYaw(np.radians(obj.rpy_deg))).matrix()
    if obj.shape == "cube":
        h = 0.5 * obj.size
        corners = np.array([[sx, sy, sz] for sx in (-h, h) for sy in (-h, h) for sz in (-h, h)])
    else:
        # The mustard file's 8 contact points (its collision box corners, cap excluded).
        corners = np.array(
            [[sx * 0.0455, y, sz * 0.0266] for sx in (-1, 1) for y in (0.09315, -0.06315) for sz in (-1, 1)]
        )
    return float(-(corners @ R.T)[:, 2].min())


def add_object(plant, obj: ObjectConfig, config: SimConfig, table_top_z: float):
    """Add one free object; returns (model instance, body, X_WO initial pose)."""
    from pydrake.math import RigidTransform, RollPitchYaw

    instance, body = _add_object_body(plant, obj, config.drake_models)
    xyz = np.asarray(obj.xyz, float).copy()
    if obj.z_on_table:
        xyz[2] = table_top_z + _object_rest_height(obj, config.drake_models)
    X_WO = RigidTransform(RollPitchYaw(np.radians(obj.rpy_deg)), xyz)
    plant.SetDefaultFloatingBaseBodyPose(body, X_WO)
    return instance, body, X_WO


def _add_object_body(plant, obj: ObjectConfig, drake_models: str):
    """The object's model instance and body with its inertia and geometry (pose not set)."""
    from pydrake.multibody.plant import CoulombFriction

    if obj.shape not in MODEL_SHAPES and not obj.mu >= 0:
        raise ValueError(f"object {obj.name}: mu must be >= 0, got {obj.mu}")
    friction = CoulombFriction(max(obj.mu, 0.0), max(obj.mu, 0.0))
    if obj.shape in MODEL_SHAPES:
        url = MUSTARD_SDF if obj.shape == "mustard" else ycb_sdf(obj.model)
        parser = make_parser(plant, drake_models or None, auto_renaming=True)
        (instance,) = parser.AddModels(url=url)
        plant.RenameModelInstance(instance, obj.name)
        if obj.shape == "mustard":
            return instance, plant.GetBodyByName("base_link_mustard", instance)
        (index,) = plant.GetBodyIndices(instance)
        return instance, plant.get_body(index)
    instance = plant.AddModelInstance(obj.name)
    adders = {"sphere": _add_sphere, "cube": _add_cube, "box": _add_box, "cylinder": _add_cylinder}
    if obj.shape not in adders:
        raise ValueError(f"object {obj.name}: unknown shape {obj.shape!r}")
    return instance, adders[obj.shape](plant, obj, instance, friction)


def _add_sphere(plant, obj: ObjectConfig, instance, friction):
    from pydrake.geometry import Sphere
    from pydrake.math import RigidTransform
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    r = obj.size
    inertia = UnitInertia.SolidSphere(r)
    body = plant.AddRigidBody(obj.name, instance, SpatialInertia(obj.mass, np.zeros(3), inertia))
    plant.RegisterVisualGeometry(body, RigidTransform(), Sphere(r), obj.name + "_visual", [0.8, 0.3, 0.2, 1.0])
    plant.RegisterCollisionGeometry(body, RigidTransform(), Sphere(r - obj.collision_inset), obj.name, friction)
    return body


def _add_cube(plant, obj: ObjectConfig, instance, friction):
    from pydrake.geometry import Box
    from pydrake.math import RigidTransform
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    s = obj.size
    inertia = UnitInertia.SolidCube(s)
    body = plant.AddRigidBody(obj.name, instance, SpatialInertia(obj.mass, np.zeros(3), inertia))
    plant.RegisterVisualGeometry(body, RigidTransform(), Box(s, s, s), obj.name + "_visual", [0.2, 0.4, 0.8, 1.0])
    _register_box_collision(plant, body, obj, (s, s, s), friction)
    return body


def _add_box(plant, obj: ObjectConfig, instance, friction):
    """A box of edge lengths obj.box_size [m] along its body x, y, z (its origin at the centre)."""
    from pydrake.geometry import Box
    from pydrake.math import RigidTransform
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    size = [float(v) for v in obj.box_size]
    if len(size) != 3 or not min(size) > 2 * max(obj.corner_radius, obj.collision_inset):
        raise ValueError(f"object {obj.name}: box_size must be 3 edges > 2 corner radii, got {obj.box_size}")
    inertia = UnitInertia.SolidBox(*size)
    body = plant.AddRigidBody(obj.name, instance, SpatialInertia(obj.mass, np.zeros(3), inertia))
    plant.RegisterVisualGeometry(body, RigidTransform(), Box(*size), obj.name + "_visual", [0.2, 0.6, 0.4, 1.0])
    _register_box_collision(plant, body, obj, size, friction)
    return body


def _register_box_collision(plant, body, obj: ObjectConfig, size, friction) -> None:
    """An inset box plus eight corner spheres touching the visual corners (stable resting contact)."""
    from pydrake.geometry import Box, Sphere
    from pydrake.math import RigidTransform

    cx, cy, cz = (e - 2 * obj.collision_inset for e in size)
    plant.RegisterCollisionGeometry(body, RigidTransform(), Box(cx, cy, cz), obj.name + "_box", friction)
    hx, hy, hz = (0.5 * e - obj.corner_radius for e in size)
    for i, corner in enumerate([(sx, sy, sz) for sx in (-hx, hx) for sy in (-hy, hy) for sz in (-hz, hz)]):
        plant.RegisterCollisionGeometry(
            body, RigidTransform(corner), Sphere(obj.corner_radius), f"{obj.name}_corner_{i}", friction
        )


def _add_cylinder(plant, obj: ObjectConfig, instance, friction):
    """A cylinder of radius obj.size and length obj.height [m] along its body z, origin at the centre:
    an inset cylinder plus RIM_SPHERES spheres on each end's rim touching the visual edge."""
    from pydrake.geometry import Cylinder, Sphere
    from pydrake.math import RigidTransform
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    r, length, cr = obj.size, obj.height, obj.corner_radius
    if not (r > 2 * cr and length > 2 * cr and min(r, length) > 2 * obj.collision_inset):
        raise ValueError(f"object {obj.name}: cylinder radius and height must exceed 2 rim radii, got {r}, {length}")
    inertia = UnitInertia.SolidCylinder(r, length, np.array([0.0, 0.0, 1.0]))
    body = plant.AddRigidBody(obj.name, instance, SpatialInertia(obj.mass, np.zeros(3), inertia))
    plant.RegisterVisualGeometry(
        body, RigidTransform(), Cylinder(r, length), obj.name + "_visual", [0.7, 0.6, 0.2, 1.0]
    )
    inner = Cylinder(r - obj.collision_inset, length - 2 * obj.collision_inset)
    plant.RegisterCollisionGeometry(body, RigidTransform(), inner, obj.name + "_cylinder", friction)
    angles = 2 * np.pi * np.arange(RIM_SPHERES) / RIM_SPHERES
    for i, (z, a) in enumerate([(z, a) for z in (-1.0, 1.0) for a in angles]):
        p = [(r - cr) * np.cos(a), (r - cr) * np.sin(a), z * (0.5 * length - cr)]
        plant.RegisterCollisionGeometry(body, RigidTransform(p), Sphere(cr), f"{obj.name}_rim_{i}", friction)
    return body


def resting_box(obj: ObjectConfig, drake_models: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Bounds (lo, hi) [m] of the object's collision geometry in W's axes, relative to its body
    origin, in its configured rpy: the bounding box as it rests on the table. Exact for Drake's
    primitives (support functions) and a mesh's convex hull; computed once per geometry."""
    lo, hi = _resting_box(_geometry_key(obj), drake_models)
    return np.array(lo), np.array(hi)


def visible_box(obj: ObjectConfig, drake_models: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Like resting_box, of the object's visual (illustration) geometry: the box a camera would see
    (the mustard's includes its cap; the primitives' are resting_box's without the collision inset)."""
    lo, hi = _resting_box(_geometry_key(obj), drake_models, visual=True)
    return np.array(lo), np.array(hi)


def _geometry_key(obj: ObjectConfig) -> tuple:
    return (obj.shape, obj.size, tuple(obj.box_size), obj.height, obj.model, obj.collision_inset,
            obj.corner_radius, tuple(obj.rpy_deg))  # fmt: skip


@functools.lru_cache(maxsize=64)
def _resting_box(key: tuple, drake_models: str, visual: bool = False) -> tuple[tuple, tuple]:
    from pydrake.math import RollPitchYaw, RotationMatrix
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
    from pydrake.systems.framework import DiagramBuilder

    shape, size, box_size, height, model, inset, corner, rpy = key
    obj = ObjectConfig(name="probe", shape=shape, size=size, box_size=list(box_size), height=height, model=model,
                       collision_inset=inset, corner_radius=corner, rpy_deg=list(rpy))  # fmt: skip
    plant, scene_graph = AddMultibodyPlantSceneGraph(DiagramBuilder(), MultibodyPlant(0.0))
    _, body = _add_object_body(plant, obj, drake_models)
    inspector = scene_graph.model_inspector()
    R_WB = RotationMatrix(RollPitchYaw(np.radians(list(rpy)))).matrix()
    hi = np.full(3, -np.inf)
    lo = np.full(3, np.inf)
    if visual:
        from pydrake.geometry import Role

        geometries = inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(body.index()), Role.kIllustration)
    else:
        geometries = plant.GetCollisionGeometriesForBody(body)
    for geometry_id in geometries:
        X_BG = inspector.GetPoseInFrame(geometry_id)
        shape_ = inspector.GetShape(geometry_id)
        R_WG = R_WB @ X_BG.rotation().matrix()
        p_W = R_WB @ X_BG.translation()
        for i in range(3):
            e = np.zeros(3)
            e[i] = 1.0
            hi[i] = max(hi[i], p_W[i] + _support(shape_, R_WG.T @ e))
            lo[i] = min(lo[i], p_W[i] - _support(shape_, -R_WG.T @ e))
    return tuple(lo), tuple(hi)


def _support(shape, u: np.ndarray) -> float:
    """max over the shape's points p (its own frame G) of u . p, for a unit direction u in G."""
    from pydrake.geometry import Box, Capsule, Convex, Cylinder, Ellipsoid, Mesh, Sphere

    if isinstance(shape, Box):
        return float(np.abs(u) @ (0.5 * np.array([shape.width(), shape.depth(), shape.height()])))
    if isinstance(shape, Sphere):
        return shape.radius()
    if isinstance(shape, Cylinder):
        return shape.radius() * float(np.sqrt(max(0.0, 1.0 - u[2] ** 2))) + 0.5 * shape.length() * abs(u[2])
    if isinstance(shape, Capsule):
        return shape.radius() + 0.5 * shape.length() * abs(u[2])
    if isinstance(shape, Ellipsoid):
        return float(np.linalg.norm(np.array([shape.a(), shape.b(), shape.c()]) * u))
    if isinstance(shape, (Convex, Mesh)):
        hull = shape.GetConvexHull()
        return float(max(hull.vertex(i) @ u for i in range(hull.num_vertices())))
    raise ValueError(f"no bounding box for collision shape {type(shape).__name__}")


def _set_body_friction(plant, scene_graph, body, mu: float) -> None:
    """Give every collision geometry of `body` the friction mu (static = dynamic)."""
    from pydrake.geometry import ProximityProperties, RoleAssign
    from pydrake.multibody.plant import CoulombFriction

    inspector = scene_graph.model_inspector()
    for geometry_id in plant.GetCollisionGeometriesForBody(body):
        props = ProximityProperties(inspector.GetProximityProperties(geometry_id))
        props.UpdateProperty("material", "coulomb_friction", CoulombFriction(mu, mu))
        scene_graph.AssignRole(plant.get_source_id(), geometry_id, props, RoleAssign.kReplace)


def add_table(plant, config: SimConfig) -> float:
    """Weld a box table to W; returns the height of its top face [m]."""
    from pydrake.geometry import Box
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import CoulombFriction

    t = config.table
    size = np.asarray(t.size, float)
    top = np.asarray(t.top_center, float)
    X_WT = RigidTransform(top - [0.0, 0.0, 0.5 * size[2]])
    world = plant.world_body()
    plant.RegisterVisualGeometry(world, X_WT, Box(*size), "table_visual", [0.6, 0.5, 0.4, 1.0])
    plant.RegisterCollisionGeometry(world, X_WT, Box(*size), "table", CoulombFriction(t.mu, t.mu))
    return float(top[2])


def filter_collisions(plant, scene_graph, iiwa, hand) -> None:
    """Drop contact pairs that cannot matter for grasping (speed).

    Filtered: iiwa vs Allegro (the wrist geometry and the palm/thumb base can
    touch at the mount and would fight the weld), iiwa links among
    themselves, and the Allegro palm vs its own fingers' proximal links (the
    model's adjacent-link filter already covers parent/child pairs).
    Finger-finger contacts, hand-object, hand-table, arm-table and
    arm-object stay.
    """
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    def bodies_set(instance):
        ids = []
        for index in plant.GetBodyIndices(instance):
            ids.extend(plant.GetCollisionGeometriesForBody(plant.get_body(index)))
        return GeometrySet(ids)

    arm, allegro = bodies_set(iiwa), bodies_set(hand)
    manager = scene_graph.collision_filter_manager()
    manager.Apply(CollisionFilterDeclaration().ExcludeBetween(arm, allegro))
    manager.Apply(CollisionFilterDeclaration().ExcludeWithin(arm))
    palm_and_bases = GeometrySet(
        [
            g
            for name in ("hand_root", "link_0", "link_4", "link_8", "link_12", "link_13")
            for g in plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, hand))
        ]
    )
    manager.Apply(CollisionFilterDeclaration().ExcludeWithin(palm_and_bases))


def add_scene(builder, config: SimConfig) -> SceneHandles:
    """Add plant + scene graph with the whole scene to `builder`, finalized."""
    from pydrake.multibody.plant import (
        AddMultibodyPlant,
        MultibodyPlantConfig,
    )

    pc = config.plant
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=pc.time_step,
            discrete_contact_approximation=pc.discrete_contact_approximation,
            contact_model=pc.contact_model,
        ),
        builder,
    )
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, pc.gravity_z])
    iiwa, hand, X_L7H = add_robot(plant, config)
    table_top_z = add_table(plant, config)
    names = [o.name for o in config.objects]
    if len(set(names)) != len(names):
        raise ValueError(f"object names must be unique, got {names}")
    objects, bodies = {}, {}
    for obj in config.objects:
        objects[obj.name], bodies[obj.name], _ = add_object(plant, obj, config, table_top_z)
    plant.Finalize()
    for obj in config.objects:
        if obj.shape in MODEL_SHAPES and obj.mu >= 0:
            _set_body_friction(plant, scene_graph, bodies[obj.name], obj.mu)
    if config.hand_mu >= 0:
        for index in plant.GetBodyIndices(hand):
            _set_body_friction(plant, scene_graph, plant.get_body(index), config.hand_mu)
    if config.filter_collisions:
        filter_collisions(plant, scene_graph, iiwa, hand)
    _set_initial_robot_state(plant, config, iiwa, hand)
    return SceneHandles(plant, scene_graph, iiwa, hand, objects, bodies, X_L7H, table_top_z)


def _set_initial_robot_state(plant, config: SimConfig, iiwa, hand) -> None:
    """Default joint positions from config (names checked; clamped into the limits)."""
    for names, values, instance in (
        (IIWA_JOINT_NAMES, config.initial_arm, iiwa),
        (ALLEGRO_JOINT_NAMES, config.initial_hand, hand),
    ):
        unknown = set(values) - set(names)
        if unknown:
            raise ValueError(f"unknown joint names in initial posture: {sorted(unknown)}")
        for name in names:
            joint = plant.GetJointByName(name, instance)
            q = float(values.get(name, 0.0))
            q = float(np.clip(q, joint.position_lower_limits()[0], joint.position_upper_limits()[0]))
            joint.set_default_angle(q)


def joint_limits(plant, names) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper position limits [rad] of the named joints."""
    lo = np.array([plant.GetJointByName(n).position_lower_limits()[0] for n in names])
    hi = np.array([plant.GetJointByName(n).position_upper_limits()[0] for n in names])
    return lo, hi
