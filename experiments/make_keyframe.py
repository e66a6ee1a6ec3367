"""Settles Cassie's standing keyframe: closes the four-bar loops and puts both feet on the floor.

Starts from the published model's initial posture (`cassie.STANDING_JOINTS`), holds the pelvis fixed in the
air while a PD loop holds the motor joints and the passive joints settle under the loop constraints, then
lowers the pelvis until the lowest foot point touches the floor. Prints the settled values, to be written
into `robot/cassie.py` (STANDING_JOINTS, STANDING_PELVIS_HEIGHT_M).

    python experiments/make_keyframe.py
"""

from __future__ import annotations

import numpy as np

import mujoco

from hzd_mjx.robot import cassie, names

PRESS_M = 0.003
KP = {"hip-roll": 400.0, "hip-yaw": 400.0, "hip-pitch": 400.0, "knee": 400.0, "foot": 100.0}


def settle(duration_s: float = 2.0) -> mujoco.MjData:
    model = cassie.make_model("feet")
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    layout = names.make_layout(model)
    q_hold = data.qpos[layout.joint_qpos[list(names.MOTOR_IN_JOINTS)]].copy()
    kp = np.array([KP[j.split("-", 1)[1]] for j in names.MOTOR_JOINTS])
    pelvis_qpos = data.qpos[:7].copy()
    motor_qpos = layout.joint_qpos[list(names.MOTOR_IN_JOINTS)]
    motor_qvel = layout.joint_qvel[list(names.MOTOR_IN_JOINTS)]
    for _ in range(int(duration_s / model.opt.timestep)):
        torque = kp * (q_hold - data.qpos[motor_qpos]) - 0.1 * kp * data.qvel[motor_qvel]
        data.ctrl[layout.motor_actuator] = np.clip(torque / layout.motor_gear, -layout.motor_torque_limit / layout.motor_gear,
                                                   layout.motor_torque_limit / layout.motor_gear)
        mujoco.mj_step(model, data)
        data.qpos[:7] = pelvis_qpos  # pelvis held in the world
        data.qvel[:6] = 0.0
    mujoco.mj_forward(model, data)
    # Lower the pelvis until the lowest point of the foot capsules (radius 0.02 m) is PRESS_M into the floor,
    # so that the feet bear the robot's weight from the first step.
    feet = [names.site_id(model, s) for s in names.TOE_SITES + names.HEEL_SITES]
    lowest = data.site_xpos[feet, 2].min() - 0.02
    data.qpos[2] -= lowest + PRESS_M
    mujoco.mj_forward(model, data)
    return model, data


def main() -> None:
    model, data = settle()
    print(f"STANDING_PELVIS_HEIGHT_M = {data.qpos[2]:.5f}")
    for joint in range(model.njnt):
        name = model.joint(joint).name
        if not name:
            continue
        address = model.jnt_qposadr[joint]
        size = 4 if model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_BALL else 1
        values = data.qpos[address:address + size]
        text = f"({', '.join(f'{v:.5f}' for v in values)})" if size == 4 else f"{values[0]:.5f}"
        print(f'    "{name}": {text},')
    equality = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    print("max loop violation (m):", np.abs(data.efc_pos[equality]).max())


if __name__ == "__main__":
    main()
