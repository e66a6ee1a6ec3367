"""The Cassie model built in code: fidelity to the published model, closed loops, keyframe, MJX."""

from __future__ import annotations

import numpy as np
import pytest

import mujoco

from hzd_mjx.robot import cassie, names


@pytest.fixture(scope="module")
def reference(reference_model_path):
    return mujoco.MjModel.from_xml_path(str(reference_model_path))


def _pelvis_frame_poses(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # qpos0: every joint at its reference position
    pelvis = names.body_id(model, names.PELVIS_BODY)
    rot = data.xmat[pelvis].reshape(3, 3)
    poses = {}
    for body in range(1, model.nbody):
        name = model.body(body).name
        poses[name] = (rot.T @ (data.xpos[body] - data.xpos[pelvis]), rot.T @ data.xmat[body].reshape(3, 3))
    return poses


def test_total_mass_matches_reference(full_model, reference):
    ours, theirs = mujoco.mj_getTotalmass(full_model), mujoco.mj_getTotalmass(reference)
    assert abs(ours - theirs) / theirs < 0.005


def test_every_named_reference_element_exists(full_model, reference):
    for obj, count in ((mujoco.mjtObj.mjOBJ_BODY, reference.nbody), (mujoco.mjtObj.mjOBJ_JOINT, reference.njnt),
                       (mujoco.mjtObj.mjOBJ_ACTUATOR, reference.nu)):
        for index in range(count):
            name = mujoco.mj_id2name(reference, obj, index)
            if name:
                assert mujoco.mj_name2id(full_model, obj, name) >= 0, f"missing {obj}: {name}"


def test_body_poses_at_reference_configuration(full_model, reference):
    ours, theirs = _pelvis_frame_poses(full_model), _pelvis_frame_poses(reference)
    for name, (pos, rot) in theirs.items():
        if name == "world" or not name:
            continue
        our_pos, our_rot = ours[name]
        assert np.linalg.norm(our_pos - pos) < 0.002, name
        angle = np.degrees(np.arccos(np.clip((np.trace(our_rot.T @ rot) - 1) / 2, -1, 1)))
        assert angle < 1.0, name


def test_joint_ranges_gears_and_control_ranges(full_model, reference):
    for joint in range(reference.njnt):
        name = reference.joint(joint).name
        if not name:
            continue
        ours = names.joint_id(full_model, name)
        assert bool(full_model.jnt_limited[ours]) == bool(reference.jnt_limited[joint]), name
        if reference.jnt_limited[joint]:
            np.testing.assert_allclose(full_model.jnt_range[ours], reference.jnt_range[joint], atol=0.01, err_msg=name)
        np.testing.assert_allclose(full_model.jnt_stiffness[ours], reference.jnt_stiffness[joint], err_msg=name)
    for actuator in range(reference.nu):
        name = reference.actuator(actuator).name
        ours = names.actuator_id(full_model, name)
        np.testing.assert_array_equal(full_model.actuator_gear[ours], reference.actuator_gear[actuator])
        np.testing.assert_array_equal(full_model.actuator_ctrlrange[ours], reference.actuator_ctrlrange[actuator])


def test_springs_and_loops_from_the_table(full_model):
    assert full_model.jnt_stiffness[names.joint_id(full_model, "left-shin")] == 1500
    assert full_model.jnt_stiffness[names.joint_id(full_model, "right-heel-spring")] == 1250
    assert full_model.neq == 4
    assert all(full_model.eq_type[i] == mujoco.mjtEq.mjEQ_CONNECT for i in range(full_model.neq))
    assert full_model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON


def test_collision_variants(full_model, feet_model):
    floor = names._id(feet_model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    feet_pairs = cassie.candidate_contact_pairs(feet_model)
    assert len(feet_pairs) == 2
    for a, b in feet_pairs:
        assert floor in (a, b)
        other = b if a == floor else a
        assert feet_model.body(feet_model.geom_bodyid[other]).name in names.FOOT_BODIES
    full_pairs = cassie.candidate_contact_pairs(full_model)
    bodies = {full_model.body(full_model.geom_bodyid[g]).name for pair in full_pairs for g in pair}
    assert {"cassie-pelvis", "left-hip-pitch", "left-shin", "left-tarsus", "left-foot", "right-foot"} <= bodies
    leg_pairs = [p for p in full_pairs if floor not in p]
    assert leg_pairs, "left/right leg collision pairs missing"


def test_closed_loops_hold_with_pelvis_fixed(full_model):
    model = full_model
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    layout = names.make_layout(model)
    motor_qpos = layout.joint_qpos[list(names.MOTOR_IN_JOINTS)]
    motor_qvel = layout.joint_qvel[list(names.MOTOR_IN_JOINTS)]
    hold = data.qpos[motor_qpos].copy()
    kp = np.array([100.0 if j.endswith("foot") else 400.0 for j in names.MOTOR_JOINTS])
    pelvis = data.qpos[:7].copy()
    springs = [layout.joint_qpos[names.JOINTS.index(j)] for j in ("left-shin", "right-shin")]
    springs += [model.jnt_qposadr[names.joint_id(model, j)] for j in ("left-heel-spring", "right-heel-spring")]
    worst, history = 0.0, []
    steps = int(2.0 / model.opt.timestep)
    for step in range(steps):
        torque = kp * (hold - data.qpos[motor_qpos]) - 0.05 * kp * data.qvel[motor_qvel]
        data.ctrl[layout.motor_actuator] = torque / layout.motor_gear
        mujoco.mj_step(model, data)
        data.qpos[:7], data.qvel[:6] = pelvis, 0.0
        equality = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
        if equality.any():
            worst = max(worst, np.abs(data.efc_pos[equality]).max())
        history.append(data.qpos[springs].copy())
    assert worst < 1e-3, f"closed-loop violation {worst:.2e} m"
    mujoco.mj_forward(model, data)
    feet = [names.site_id(model, s) for s in names.TOE_SITES + names.HEEL_SITES]
    assert np.all(np.abs(data.site_xpos[feet, 2] - 0.02) < 0.01), data.site_xpos[feet, 2]
    floor = names._id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    touching = {model.geom_bodyid[c.geom[1] if c.geom[0] == floor else c.geom[0]] for c in data.contact[:data.ncon]
                if floor in (c.geom[0], c.geom[1])}
    assert set(layout.foot_bodies) <= touching
    history = np.array(history)
    last = history[-int(0.5 / model.opt.timestep):]
    assert np.ptp(last, axis=0).max() < 0.01, "passive springs did not settle"


def test_keyframe_is_consistent(feet_model):
    data = mujoco.MjData(feet_model)
    mujoco.mj_resetDataKeyframe(feet_model, data, 0)
    mujoco.mj_forward(feet_model, data)
    equality = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert np.abs(data.efc_pos[equality]).max() < 1e-4
    assert feet_model.key(names.STANDING_KEYFRAME).id == 0


def test_standing_qpos_on_reference_layout(reference):
    qpos = cassie.standing_qpos(reference)
    assert qpos.shape == (reference.nq,)
    assert qpos[2] == pytest.approx(cassie.STANDING_PELVIS_HEIGHT_M)


def test_pd_actuators_reproduce_pd_law(feet_model):
    spec = cassie.add_pd_actuators(cassie.make_spec("feet"))
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    layout = names.make_layout(model)
    ids = cassie.pd_actuator_ids(model)
    rng = np.random.default_rng(0)
    motor_qpos = layout.joint_qpos[list(names.MOTOR_IN_JOINTS)]
    motor_qvel = layout.joint_qvel[list(names.MOTOR_IN_JOINTS)]
    data.qvel[motor_qvel] = rng.normal(size=10)
    q, dq = data.qpos[motor_qpos].copy(), data.qvel[motor_qvel].copy()
    q_des = q + rng.normal(scale=0.3, size=10)
    dq_des = rng.normal(size=10)
    kp, kd, ff = rng.uniform(0, 500, 10), rng.uniform(0, 20, 10), rng.normal(scale=5, size=10)
    data.ctrl[ids[0]] = kp * q_des + kd * dq_des + ff
    data.ctrl[ids[1]] = -kp
    data.ctrl[ids[2]] = -kd
    mujoco.mj_forward(model, data)
    expected = np.clip(kp * (q_des - q) + kd * (dq_des - dq) + ff, -layout.motor_torque_limit, layout.motor_torque_limit)
    np.testing.assert_allclose(data.qfrc_actuator[motor_qvel], expected, rtol=1e-9, atol=1e-9)


def test_export_xml_loads(tmp_path):
    path = tmp_path / "cassie.xml"
    path.write_text(cassie.make_spec("full").to_xml())
    model = mujoco.MjModel.from_xml_path(str(path))
    assert model.nq == 35 and model.nu == 10 and model.nkey == 1


@pytest.mark.slow
def test_mjx_step_matches_native(feet_model):
    import jax
    from hzd_mjx.mjx_import import mjx

    model = feet_model
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mx = mjx.put_model(model)
    dx = mjx.put_data(model, data)
    dx = jax.jit(mjx.step)(mx, dx)
    mujoco.mj_step(model, data)
    np.testing.assert_allclose(np.asarray(dx.qpos), data.qpos, atol=1e-4)
