"""Joint controllers for the 23 actuators (iiwa 7 + Allegro 16), chosen by config.

Every controller here has the same two inputs, in `ROBOT_JOINT_NAMES` order
(iiwa_joint_1..7, joint_0..joint_15):
  desired_state    [q_d (23) rad, v_d (23) rad/s]
  estimated_state  [q (23) rad,  v (23) rad/s]
and drives the plant's actuation (and for "pd" its desired-state ports).

- "pd": the plant's own implicit PD per actuator (discrete SAP plant), gains
  from `set_controller_gains` on the MUTABLE actuator (the const accessor
  silently does nothing), plus gravity compensation as feed-forward. Drake
  clamps PD + feed-forward to each actuator's effort limit (fingers 0.7 N m).
  Because SAP treats the PD implicitly, the stiff arm gains and the tiny
  finger inertias do not make it unstable at 1 ms.
- "inverse_dynamics": Drake's InverseDynamicsController on a 23-DOF control
  model of iiwa + Allegro (the published controller). Its kp/kd/ki are
  accelerations, so the torque is M(q) * (kp e + ...), scaled by the tiny
  finger inertias: a 1 rad error on a finger gives ~1e-3 N m.
- "joint_stiffness": Drake's JointStiffnessController (gravity compensation +
  explicit PD in torque units) on the same control model.
The torque of the last two is saturated at the model's effort limits, like a
real motor driver.
"""

from __future__ import annotations

import dataclasses as dc
import logging

import numpy as np

from synteleop.robot import ALLEGRO_JOINT_NAMES, IIWA_JOINT_NAMES, ROBOT_JOINT_NAMES

from .config import ControllerConfig, SimConfig
from .scene import SceneHandles, add_robot

log = logging.getLogger(__name__)

CONTROLLER_TYPES = ("pd", "inverse_dynamics", "joint_stiffness")
N_ROBOT = len(ROBOT_JOINT_NAMES)


def make_control_plant(config: SimConfig):
    """A continuous 23-DOF MultibodyPlant of iiwa + Allegro only (no objects), finalized."""
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, config.plant.gravity_z])
    add_robot(plant, config)
    plant.Finalize()
    return plant


def robot_gains(cfg: ControllerConfig) -> tuple[np.ndarray, np.ndarray]:
    """kp [N m/rad], kd [N m s/rad] per joint in ROBOT_JOINT_NAMES order, overrides applied.

    Raises ValueError for override names that are not robot joints or negative gains.
    """
    kp = np.array([cfg.arm_kp] * len(IIWA_JOINT_NAMES) + [cfg.finger_kp] * len(ALLEGRO_JOINT_NAMES))
    kd = np.array([cfg.arm_kd] * len(IIWA_JOINT_NAMES) + [cfg.finger_kd] * len(ALLEGRO_JOINT_NAMES))
    unknown = sorted(set(cfg.gains) - set(ROBOT_JOINT_NAMES))
    if unknown:
        raise ValueError(f"controller.gains: not joints of iiwa/Allegro: {unknown}")
    for name, value in cfg.gains.items():
        if len(value) != 2:
            raise ValueError(f"controller.gains[{name}] must be [kp, kd], got {value}")
        i = ROBOT_JOINT_NAMES.index(name)
        kp[i], kd[i] = value
    if (kp < 0).any() or (kd < 0).any() or not (np.isfinite(kp).all() and np.isfinite(kd).all()):
        raise ValueError("controller gains must be finite and non-negative")
    return kp, kd


def _joint_indices(plant, names) -> list:
    return [plant.GetJointByName(name).index() for name in names]


def state_map(plant, names=ROBOT_JOINT_NAMES) -> np.ndarray:
    """S (2n x nq+nv) with S @ x_plant = [q; v] of the named joints in `names` order (Drake's state selector)."""
    return plant.MakeStateSelectorMatrix(_joint_indices(plant, names))


def actuation_map(plant, names=ROBOT_JOINT_NAMES) -> np.ndarray:
    """A (nu x n) with u_plant = A @ tau, tau in `names` order (Drake's actuator selector)."""
    return plant.MakeActuatorSelectorMatrix(_joint_indices(plant, names))


def generalized_to_names(plant, names=ROBOT_JOINT_NAMES) -> np.ndarray:
    """G (n x nv) with tau_names = G @ tau_generalized: the velocity block of Drake's state selector."""
    n, nq = len(names), plant.num_positions()
    return state_map(plant, names)[n:, nq:]


def effort_limits(plant, names=ROBOT_JOINT_NAMES) -> np.ndarray:
    """Effort limit [N m] of the actuator of each named joint."""
    limits = {}
    for index in plant.GetJointActuatorIndices():
        actuator = plant.get_joint_actuator(index)
        limits[actuator.joint().name()] = actuator.effort_limit()
    return np.array([limits[n] for n in names])


def _add_gravity_compensation(builder, control_plant, estimated_output):
    """Drake's InverseDynamics in gravity-compensation mode (C++, no Python per step).

    estimated_output: 46-vector output port in ROBOT_JOINT_NAMES order. Returns the
    output port of -tau_g(q) [N m] in ROBOT_JOINT_NAMES order.
    """
    from pydrake.systems.controllers import InverseDynamics
    from pydrake.systems.primitives import MatrixGain

    to_ctrl = builder.AddNamedSystem("gravity_compensation_state", MatrixGain(state_map(control_plant).T))
    gravity = builder.AddNamedSystem(
        "gravity_compensation",
        InverseDynamics(control_plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation),
    )
    to_names = builder.AddNamedSystem("gravity_compensation_torque", MatrixGain(generalized_to_names(control_plant)))
    builder.Connect(estimated_output, to_ctrl.get_input_port())
    builder.Connect(to_ctrl.get_output_port(), gravity.get_input_port_estimated_state())
    builder.Connect(gravity.get_output_port_generalized_force(), to_names.get_input_port())
    return to_names.get_output_port()


@dc.dataclass
class ControllerPorts:
    """Input ports of the assembled controller (both in ROBOT_JOINT_NAMES order)."""

    desired_state: object
    estimated_state: object
    control_plant: object


def add_controller(builder, handles: SceneHandles, config: SimConfig) -> ControllerPorts:
    """Add the configured controller and wire its output into the plant."""
    from pydrake.systems.primitives import MatrixGain, PassThrough, Saturation

    cfg = config.controller
    if cfg.type not in CONTROLLER_TYPES:
        raise ValueError(f"controller.type {cfg.type!r} not in {CONTROLLER_TYPES}")
    plant = handles.plant
    control_plant = make_control_plant(config)
    kp, kd = robot_gains(cfg)
    to_actuation = builder.AddNamedSystem("to_actuation", MatrixGain(actuation_map(plant)))
    builder.Connect(to_actuation.get_output_port(), plant.get_actuation_input_port())
    desired = builder.AddNamedSystem("desired_state", PassThrough(2 * N_ROBOT))
    estimated = builder.AddNamedSystem("estimated_state", PassThrough(2 * N_ROBOT))

    if cfg.type == "pd":
        # Drake's implicit PD inside the plant; targets on the per-instance desired-state ports.
        for name, k_p, k_d in zip(ROBOT_JOINT_NAMES, kp, kd, strict=True):
            _mutable_actuator(plant, name).set_controller_gains(_pd_gains(k_p, k_d))
        for instance in (handles.iiwa, handles.hand):
            order = [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices(instance)]
            n = len(order)
            P = np.zeros((2 * n, 2 * N_ROBOT))
            for row, name in enumerate(order):
                P[row, ROBOT_JOINT_NAMES.index(name)] = 1.0
                P[n + row, N_ROBOT + ROBOT_JOINT_NAMES.index(name)] = 1.0
            select = builder.AddNamedSystem(f"desired_state_{plant.GetModelInstanceName(instance)}", MatrixGain(P))
            builder.Connect(desired.get_output_port(), select.get_input_port())
            builder.Connect(select.get_output_port(), plant.get_desired_state_input_port(instance))
        gravity = _add_gravity_compensation(builder, control_plant, estimated.get_output_port())
        builder.Connect(gravity, to_actuation.get_input_port())
        log.info("controller: plant PD (SAP, implicit) + gravity compensation")
    else:
        S = state_map(control_plant)
        G = generalized_to_names(control_plant)
        nq = control_plant.num_positions()
        if cfg.type == "inverse_dynamics":
            from pydrake.systems.controllers import InverseDynamicsController

            # The published gains on all 23 DOF, in control-plant velocity order.
            ones = np.ones(nq)
            controller = InverseDynamicsController(
                control_plant, cfg.id_kp * ones, cfg.id_ki * ones, cfg.id_kd * ones, False
            )
            log.info("controller: InverseDynamicsController kp=%g kd=%g ki=%g", cfg.id_kp, cfg.id_kd, cfg.id_ki)
        else:
            from pydrake.systems.controllers import JointStiffnessController

            controller = JointStiffnessController(control_plant, G.T @ kp, G.T @ kd)
            log.info("controller: JointStiffnessController")
        builder.AddNamedSystem(cfg.type, controller)
        to_ctrl_est = builder.AddSystem(MatrixGain(S.T))
        builder.Connect(estimated.get_output_port(), to_ctrl_est.get_input_port())
        builder.Connect(to_ctrl_est.get_output_port(), controller.get_input_port_estimated_state())
        to_ctrl_des = builder.AddSystem(MatrixGain(S.T))
        builder.Connect(desired.get_output_port(), to_ctrl_des.get_input_port())
        builder.Connect(to_ctrl_des.get_output_port(), controller.get_input_port_desired_state())
        if cfg.type == "inverse_dynamics":
            # Generalized forces (control-plant velocity order) -> names.
            to_names = builder.AddSystem(MatrixGain(G))
            builder.Connect(controller.get_output_port_generalized_force(), to_names.get_input_port())
        else:
            # Actuation (control-plant actuator order) -> names.
            to_names = builder.AddSystem(MatrixGain(actuation_map(control_plant).T))
            builder.Connect(controller.get_output_port_actuation(), to_names.get_input_port())
        limit = effort_limits(plant)
        saturation = builder.AddNamedSystem("effort_limits", Saturation(-limit, limit))
        builder.Connect(to_names.get_output_port(), saturation.get_input_port())
        builder.Connect(saturation.get_output_port(), to_actuation.get_input_port())
    return ControllerPorts(desired.get_input_port(), estimated.get_input_port(), control_plant)


def _pd_gains(kp: float, kd: float):
    from pydrake.multibody.tree import PdControllerGains

    return PdControllerGains(p=float(kp), d=float(kd))


def _mutable_actuator(plant, joint_name: str):
    for index in plant.GetJointActuatorIndices():
        if plant.get_joint_actuator(index).joint().name() == joint_name:
            return plant.get_mutable_joint_actuator(index)
    raise KeyError(f"no actuator on joint {joint_name}")
