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

from synteleop.drake_models import ALLEGRO_RIGHT_SDF, IIWA14_URDF, MUSTARD_SDF, make_parser

from .config import ObjectConfig, SimConfig

log = logging.getLogger(__name__)

IIWA_JOINT_NAMES: tuple[str, ...] = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
ALLEGRO_JOINT_NAMES: tuple[str, ...] = tuple(f"joint_{i}" for i in range(16))
ROBOT_JOINT_NAMES: tuple[str, ...] = IIWA_JOINT_NAMES + ALLEGRO_JOINT_NAMES

# Fingertip points in their link frames [m] (the model has no tip bodies).
FINGERTIPS: dict[str, tuple[str, tuple[float, float, float]]] = {
    "index": ("link_3", (0.0, 0.0, 0.0267)),
    "middle": ("link_7", (0.0, 0.0, 0.0267)),
    "ring": ("link_11", (0.0, 0.0, 0.0267)),
    "thumb": ("link_15", (0.0, 0.0, 0.0423)),
}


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
    plant.WeldFrames(plant.GetFrameByName("iiwa_link_7", iiwa), plant.GetFrameByName("hand_root", hand), X_L7H)
    return iiwa, hand, X_L7H


def _object_rest_height(obj: ObjectConfig) -> float:
    """Height of the body origin above the table when resting in its configured rpy [m]."""
    from pydrake.math import RollPitchYaw, RotationMatrix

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


@functools.lru_cache(maxsize=16)
def _bounding_box(shape: str, size: float, rpy_deg: tuple, drake_models: str) -> tuple[tuple, tuple]:
    from pydrake.geometry import Role
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    obj = ObjectConfig(name="object", shape=shape, size=size, rpy_deg=list(rpy_deg), xyz=[0.0, 0.0, 0.0])
    plant, scene_graph = AddMultibodyPlantSceneGraph(DiagramBuilder(), 0.0)
    _, body, X_WO = add_object(plant, obj, SimConfig(drake_models=drake_models), 0.0)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    points = [
        _shape_points(inspector.GetShape(g), X_WO @ inspector.GetPoseInFrame(g))
        for g in inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(body.index()), Role.kIllustration)
    ]
    p = np.vstack(points)
    lo, hi = p.min(axis=0), p.max(axis=0)
    return tuple(float(v) for v in hi - lo), tuple(float(v) for v in 0.5 * (lo + hi) - X_WO.translation())


def _shape_points(shape, X_WG) -> np.ndarray:
    """Points in W [m] whose axis-aligned bounding box is that of the shape posed at X_WG."""
    from pydrake.geometry import Box, Convex, Mesh, Sphere

    if isinstance(shape, Sphere):
        return X_WG.translation() + shape.radius() * np.vstack([np.eye(3), -np.eye(3)])
    if isinstance(shape, Box):
        half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
        local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    elif isinstance(shape, Mesh | Convex):
        hull = shape.GetConvexHull()
        local = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
    else:
        raise ValueError(f"no bounding box for a {type(shape).__name__} visual")
    return X_WG.multiply(local.T).T


def object_bounding_box(obj: ObjectConfig, config: SimConfig) -> tuple[tuple, tuple]:
    """The object's visible (illustration) geometry's axis-aligned bounding box in W at its configured rpy.

    Returns (extents along x_W, y_W, z_W [m], box centre minus the body origin in W [m]); cached
    per shape, size and rpy (the mustard's mesh hull takes about a second).
    """
    return _bounding_box(obj.shape, float(obj.size), tuple(float(v) for v in obj.rpy_deg), config.drake_models)


def add_object(plant, obj: ObjectConfig, config: SimConfig, table_top_z: float):
    """Add one free object; returns (model instance, body, X_WO initial pose)."""
    from pydrake.geometry import Box, Sphere
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.multibody.plant import CoulombFriction
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    if obj.shape != "mustard" and not obj.mu >= 0:
        raise ValueError(f"object {obj.name}: mu must be >= 0, got {obj.mu}")
    friction = CoulombFriction(max(obj.mu, 0.0), max(obj.mu, 0.0))
    if obj.shape == "mustard":
        parser = make_parser(plant, config.drake_models or None, auto_renaming=True)
        (instance,) = parser.AddModels(url=MUSTARD_SDF)
        plant.RenameModelInstance(instance, obj.name)
        body = plant.GetBodyByName("base_link_mustard", instance)
    else:
        instance = plant.AddModelInstance(obj.name)
        if obj.shape == "sphere":
            r = obj.size
            inertia = UnitInertia.SolidSphere(r)
            body = plant.AddRigidBody(obj.name, instance, SpatialInertia(obj.mass, np.zeros(3), inertia))
            plant.RegisterVisualGeometry(body, RigidTransform(), Sphere(r), obj.name + "_visual", [0.8, 0.3, 0.2, 1.0])
            plant.RegisterCollisionGeometry(body, RigidTransform(), Sphere(r - obj.collision_inset), obj.name, friction)
        elif obj.shape == "cube":
            s = obj.size
            inertia = UnitInertia.SolidCube(s)
            body = plant.AddRigidBody(obj.name, instance, SpatialInertia(obj.mass, np.zeros(3), inertia))
            plant.RegisterVisualGeometry(
                body, RigidTransform(), Box(s, s, s), obj.name + "_visual", [0.2, 0.4, 0.8, 1.0]
            )
            c = s - 2 * obj.collision_inset
            plant.RegisterCollisionGeometry(body, RigidTransform(), Box(c, c, c), obj.name + "_box", friction)
            # Corner spheres touching the visual corners: stable resting contact points.
            h = 0.5 * s - obj.corner_radius
            for i, corner in enumerate([(sx, sy, sz) for sx in (-h, h) for sy in (-h, h) for sz in (-h, h)]):
                plant.RegisterCollisionGeometry(
                    body,
                    RigidTransform(corner),
                    Sphere(obj.corner_radius),
                    f"{obj.name}_corner_{i}",
                    friction,
                )
        else:
            raise ValueError(f"object {obj.name}: unknown shape {obj.shape!r}")
    xyz = np.asarray(obj.xyz, float).copy()
    if obj.z_on_table:
        xyz[2] = table_top_z + _object_rest_height(obj)
    X_WO = RigidTransform(RollPitchYaw(np.radians(obj.rpy_deg)), xyz)
    plant.SetDefaultFloatingBaseBodyPose(body, X_WO)
    return instance, body, X_WO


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
        if obj.shape == "mustard" and obj.mu >= 0:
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


def joint_selector(plant, names, *, velocities: bool = False) -> np.ndarray:
    """Matrix S (len(names) x nq or nv) with S @ q_plant = q in the order of `names`."""
    n = plant.num_velocities() if velocities else plant.num_positions()
    S = np.zeros((len(names), n))
    for row, name in enumerate(names):
        joint = plant.GetJointByName(name)
        col = joint.velocity_start() if velocities else joint.position_start()
        S[row, col] = 1.0
    return S


def actuator_order(plant, instance) -> list[str]:
    """Joint names of the actuators of `instance` in increasing JointActuatorIndex."""
    return [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices(instance)]


def joint_limits(plant, names) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper position limits [rad] of the named joints."""
    lo = np.array([plant.GetJointByName(n).position_lower_limits()[0] for n in names])
    hi = np.array([plant.GetJointByName(n).position_upper_limits()[0] for n in names])
    return lo, hi
