"""Configuration of the simulation: dataclasses loaded strictly from YAML.

Every field carries its unit in its comment. `load_sim_config(path)` uses
the project's one strict loader (`synteleop.config.load_config`, pydrake's
`yaml_load_typed` over `SimConfig()`), so a key that is not a field is an
error and missing keys keep the defaults written here. Frames: W is the
world (z up, origin at the iiwa base), L7 is `iiwa_link_7`, H is the Allegro
`hand_root` frame (fingers along +z, palm normal +x).
"""

# No `from __future__ import annotations`: yaml_load_typed reads the field types at run time.

import dataclasses as dc
from pathlib import Path

from synteleop.channels import Channels

DEFAULT_CONFIG_PATH = Path(__file__).with_name("scene.yaml")
# The demo's scene (`synteleop demo`, and the golden replays): one cube, the arm at the scripted trajectory's start.
DEMO_CONFIG_PATH = Path(__file__).with_name("scene_cube.yaml")
# The key naming the scene an override file changes (see load_sim_config).
BASE_KEY = "base"


@dc.dataclass
class PlantConfig:
    """The MultibodyPlant's discretisation and contact model."""

    # Discrete time step of the plant [s]. 1 ms is what the controllers were measured at.
    time_step: float = 0.001
    # Drake's discrete solver: "sap" (required for the implicit PD of the default controller).
    discrete_contact_approximation: str = "sap"
    # "point" or "hydroelastic_with_fallback".
    contact_model: str = "point"
    # Gravity along world z [m/s^2].
    gravity_z: float = -9.81


@dc.dataclass
class MountConfig:
    """Pose X_L7H of the Allegro hand_root frame H in iiwa_link_7 (L7).

    Default: an L-bracket on the flange. The back of the palm sits on the
    flange (flange face at L7 z = 0.045 m) so the palm normal +x_H is the
    flange axis +z_L7 and the fingers +z_H point along +x_L7. With the arm
    pointing down, the palm faces down and the fingers are horizontal.
    """

    # Translation p_L7H expressed in L7 [m].
    xyz: list[float] = dc.field(default_factory=lambda: [-0.07, 0.0, 0.08])
    # Roll-pitch-yaw of R_L7H [deg] (extrinsic x-y-z, Drake's RollPitchYaw).
    rpy_deg: list[float] = dc.field(default_factory=lambda: [0.0, -90.0, 180.0])


@dc.dataclass
class TableConfig:
    """A fixed box whose top face is the support plane for the objects."""

    # Centre of the table top face in W [m].
    top_center: list[float] = dc.field(default_factory=lambda: [0.6, 0.0, 0.0])
    # Size x, y, z of the table box [m].
    size: list[float] = dc.field(default_factory=lambda: [0.8, 1.0, 0.1])
    # Coulomb friction coefficient of the table (static = dynamic) [-].
    mu: float = 0.8


@dc.dataclass
class ObjectConfig:
    """One free object. `shape` is "sphere", "cube", "mustard", "box", "cylinder" or "ycb"."""

    # Model-instance name (also its name in OBJECT_STATE).
    name: str = "sphere"
    # "sphere" (radius), "cube" (edge length), "mustard" (the YCB 006 model file), "box"
    # (box_size), "cylinder" (radius size, length height along the body z) or "ycb" (model).
    shape: str = "sphere"
    # Sphere or cylinder radius, or cube edge length, of the VISUAL geometry [m] (ignored for
    # mustard, box and ycb).
    size: float = 0.04
    # Box edge lengths along the body x, y, z of the VISUAL geometry [m] (box only).
    box_size: list[float] = dc.field(default_factory=lambda: [0.05, 0.05, 0.05])
    # Cylinder length along the body z of the VISUAL geometry [m] (cylinder only).
    height: float = 0.1
    # ycb: the model drake_models/ycb/<model>.sdf, e.g. "003_cracker_box" (its mass and inertia).
    model: str = ""
    # Collision geometry is this much smaller than the visual, per face [m].
    collision_inset: float = 0.0005
    # Corner-sphere radius of a cube or box, rim-sphere radius of a cylinder [m] (each also
    # keeps its inset box or cylinder).
    corner_radius: float = 0.002
    # Mass [kg] (ignored for mustard and ycb, which use their model file's, e.g. 0.603 kg).
    mass: float = 0.1
    # Coulomb friction of the object's collision geometry, static = dynamic [-].
    # Drake combines two surfaces as 2*mu1*mu2/(mu1+mu2) (see sim/README.md).
    # For mustard and ycb, mu < 0 keeps the model file's friction (the ycb SDFs set
    # none, so Drake's default 1.0 applies).
    mu: float = 0.8
    # Initial position of the body origin in W [m]; z may be "on the table" (see z_on_table).
    xyz: list[float] = dc.field(default_factory=lambda: [0.6, 0.0, 0.04])
    # Initial roll-pitch-yaw of the body in W [deg].
    rpy_deg: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # If true, z of xyz is replaced so the object rests on the table top.
    z_on_table: bool = True


@dc.dataclass
class ControllerConfig:
    """Which joint controller drives the 23 actuators, and its gains.

    type:
      "pd"                 Drake's implicit per-actuator PD of the discrete SAP
                           plant + gravity compensation, within the effort limits
                           (the default; stable in contact).
      "inverse_dynamics"   Drake's InverseDynamicsController on the 23-DOF
                           iiwa+Allegro model (the published controller).
      "joint_stiffness"    Drake's JointStiffnessController (gravity
                           compensation + explicit PD).
    """

    type: str = "pd"
    # pd / joint_stiffness: position gain of every iiwa joint [N m/rad].
    arm_kp: float = 4000.0
    # pd / joint_stiffness: velocity gain of every iiwa joint [N m s/rad].
    arm_kd: float = 400.0
    # pd / joint_stiffness: position gain of every Allegro joint [N m/rad].
    finger_kp: float = 3.0
    # pd / joint_stiffness: velocity gain of every Allegro joint [N m s/rad].
    finger_kd: float = 0.1
    # Per-joint overrides {joint name: [kp N m/rad, kd N m s/rad]}; names are checked.
    gains: dict[str, list[float]] = dc.field(default_factory=dict)
    # inverse_dynamics: kp [1/s^2], kd [1/s], ki [1/s^3] for every one of the 23 joints.
    id_kp: float = 20.0
    id_kd: float = 5.0
    id_ki: float = 1.0


@dc.dataclass
class LcmConfig:
    """Channels, publish rates and the command watchdog."""

    # The channel names (synteleop.channels). The `synteleop sim` process takes them from its
    # --channels file, the one every process reads; a scene naming other channels is an error there.
    channels: Channels = dc.field(default_factory=Channels)
    # iiwa status period [s] (200 Hz like the FRI driver).
    iiwa_status_period: float = 0.005
    # Allegro status period [s] (~333 Hz like the Allegro CAN driver).
    allegro_status_period: float = 0.003
    # The command receivers latch the newest command every this many seconds of sim
    # time (the real drivers' cycle): iiwa 200 Hz, Allegro ~333 Hz [s].
    iiwa_command_period: float = 0.005
    allegro_command_period: float = 0.003
    # Object state period [s].
    object_state_period: float = 0.01
    # Contact summary period [s] (hand-object contacts from sim.measures).
    contact_summary_period: float = 0.01
    # Without a valid command for this long, hold the last measured posture [s].
    watchdog_timeout: float = 0.5


@dc.dataclass
class SimConfig:
    """The whole scene: plant, robot, mount, table, objects, controller, LCM."""

    # Local drake_models folder; "" uses SYNTELEOP_DRAKE_MODELS (see synteleop.drake_models).
    drake_models: str = ""
    plant: PlantConfig = dc.field(default_factory=PlantConfig)
    mount: MountConfig = dc.field(default_factory=MountConfig)
    table: TableConfig = dc.field(default_factory=TableConfig)
    objects: list[ObjectConfig] = dc.field(default_factory=list)
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    lcm: LcmConfig = dc.field(default_factory=LcmConfig)
    # Initial iiwa joint positions {iiwa_joint_1..7: rad}; missing joints start at 0.
    initial_arm: dict[str, float] = dc.field(default_factory=dict)
    # Initial Allegro joint positions {joint_0..15: rad}; missing joints start at 0
    # (clamped into the joint limits).
    initial_hand: dict[str, float] = dc.field(default_factory=dict)
    # Coulomb friction of every Allegro collision geometry [-]; < 0 keeps the
    # model's (its SDF sets none, so Drake's default 1.0).
    hand_mu: float = -1.0
    # Drop collision pairs that cannot matter (iiwa-Allegro, iiwa-iiwa, palm vs
    # finger bases) for speed; see sim/README.md.
    filter_collisions: bool = True


def load_sim_config(path: str | Path | None = None, child_name: str | None = None) -> SimConfig:
    """A SimConfig from YAML, loaded strictly (synteleop.config.load_config); None -> sim/scene.yaml.

    A scene with a `base: FILE` key (FILE relative to it) is a set of overrides: FILE is loaded first, the way this
    function loads any scene, and the other keys are merged into it (mappings key by key, lists replaced).
    """
    return _load_scene(Path(DEFAULT_CONFIG_PATH if path is None else path), child_name, ())


def _load_scene(path: Path, child_name: str | None, chain: tuple[Path, ...]) -> SimConfig:
    from synteleop.config import ConfigError, load_config

    if path.resolve() in chain:
        raise ConfigError(f"{path}: base cycle {' -> '.join(str(p) for p in (*chain, path.resolve()))}")
    text, base = _split_base(path, child_name)
    if base is None:
        return load_config(SimConfig, path, child_name=child_name)
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{path}: {BASE_KEY} must name a scene YAML file, got {base!r}")
    defaults = _load_scene(path.parent / base, None, (*chain, path.resolve()))
    return load_config(SimConfig, path, child_name=child_name, text=text, defaults=defaults)


def _split_base(path: Path, child_name: str | None) -> tuple[str | None, object]:
    """(the YAML without its `base` key, the base) of a scene; (None, None) when it names none or does not parse."""
    import yaml

    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return None, None  # load_config reports it
    scene = document.get(child_name) if child_name and isinstance(document, dict) else document
    if not isinstance(scene, dict) or BASE_KEY not in scene:
        return None, None
    base = scene.pop(BASE_KEY)
    return yaml.safe_dump(document, sort_keys=False), base
