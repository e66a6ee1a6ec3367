"""Names of Cassie's bodies, joints, actuators and sites (Agility's), and index lookups by name.

Every controller, task and test looks model elements up through these names, so they run on any
Cassie MJCF that uses Agility's naming (the project's own model or the OSU reference file).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

SIDES = ("left", "right")

# Joints of one leg, from the pelvis down. The five actuated ones are in LEG_MOTOR_JOINTS.
LEG_JOINTS = ("hip-roll", "hip-yaw", "hip-pitch", "knee", "shin", "tarsus", "foot")
LEG_MOTOR_JOINTS = ("hip-roll", "hip-yaw", "hip-pitch", "knee", "foot")
LEG_PASSIVE_JOINTS = ("shin", "tarsus", "heel-spring", "foot-crank", "plantar-rod", "achilles-rod")

# Left leg first, then right; within a leg, LEG_JOINTS order.
JOINTS = tuple(f"{side}-{joint}" for side in SIDES for joint in LEG_JOINTS)  # 14 hinge joints
MOTOR_JOINTS = tuple(f"{side}-{joint}" for side in SIDES for joint in LEG_MOTOR_JOINTS)  # 10
ACTUATORS = MOTOR_JOINTS  # Agility names each motor after the joint it drives.

# Position of each motor joint inside JOINTS.
MOTOR_IN_JOINTS = tuple(JOINTS.index(name) for name in MOTOR_JOINTS)

PELVIS_BODY = "cassie-pelvis"
FOOT_BODIES = ("left-foot", "right-foot")
FOOT_SITES = ("left-foot-pt", "right-foot-pt")  # a point on each foot blade
TOE_SITES = ("left-toe", "right-toe")
HEEL_SITES = ("left-heel", "right-heel")
IMU_SITE = "imu"

# The four-bar closed loops: (name, body1, body2), each a connect equality constraint.
CLOSED_LOOPS = (
    ("left-plantar-rod-eq", "left-plantar-rod", "left-foot"),
    ("left-achilles-rod-eq", "left-achilles-rod", "left-heel-spring"),
    ("right-plantar-rod-eq", "right-plantar-rod", "right-foot"),
    ("right-achilles-rod-eq", "right-achilles-rod", "right-heel-spring"),
)

STANDING_KEYFRAME = "standing"


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static index arrays into qpos/qvel/ctrl of one compiled model, looked up by name.

    The pelvis is the model's root: qpos[0:7] = position (3) and quaternion (w, x, y, z), qvel[0:6] =
    world linear velocity and local angular velocity, as for a free joint (the reference model's
    three slides and a ball joint have the same layout).
    """

    joint_qpos: np.ndarray  # (14,) qpos address of each of JOINTS
    joint_qvel: np.ndarray  # (14,) qvel address of each of JOINTS
    motor_actuator: np.ndarray  # (10,) actuator id of each of ACTUATORS
    motor_gear: np.ndarray  # (10,) gear ratio of each motor
    motor_torque_limit: np.ndarray  # (10,) joint-side torque limit, N m (gear * ctrl limit)
    pelvis_body: int
    foot_sites: np.ndarray  # (2,) site ids of FOOT_SITES
    foot_bodies: np.ndarray  # (2,) body ids of FOOT_BODIES


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    index = mujoco.mj_name2id(model, obj, name)
    if index < 0:
        kind = str(obj).split("_")[-1].lower()
        raise KeyError(f"the model has no {kind} named '{name}' (Agility's Cassie names are required)")
    return index


def joint_id(model: mujoco.MjModel, name: str) -> int:
    return _id(model, mujoco.mjtObj.mjOBJ_JOINT, name)


def body_id(model: mujoco.MjModel, name: str) -> int:
    return _id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def site_id(model: mujoco.MjModel, name: str) -> int:
    return _id(model, mujoco.mjtObj.mjOBJ_SITE, name)


def actuator_id(model: mujoco.MjModel, name: str) -> int:
    return _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)


def make_layout(model: mujoco.MjModel) -> Layout:
    """Looks up every index the controller and the task need, by Agility's names."""
    joints = [joint_id(model, name) for name in JOINTS]
    actuators = np.array([actuator_id(model, name) for name in ACTUATORS])
    gear = model.actuator_gear[actuators, 0].copy()
    ctrl_limit = np.abs(model.actuator_ctrlrange[actuators]).max(axis=1)
    return Layout(
        joint_qpos=np.array([model.jnt_qposadr[j] for j in joints]),
        joint_qvel=np.array([model.jnt_dofadr[j] for j in joints]),
        motor_actuator=actuators,
        motor_gear=gear,
        motor_torque_limit=gear * ctrl_limit,
        pelvis_body=body_id(model, PELVIS_BODY),
        foot_sites=np.array([site_id(model, name) for name in FOOT_SITES]),
        foot_bodies=np.array([body_id(model, name) for name in FOOT_BODIES]),
    )
