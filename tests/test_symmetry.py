"""Left/right symmetry, Eq. (11): T, role coordinates, and the joint signs checked with MuJoCo FK."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hzd_mjx.hzd import symmetry
from hzd_mjx.robot import cassie, names


@pytest.fixture(scope="module")
def model():
    return cassie.make_model("feet")


def test_joint_order_matches_robot_names():
    assert symmetry.LEG_JOINTS == names.LEG_JOINTS
    assert symmetry.LEG_MOTOR_JOINTS == names.LEG_MOTOR_JOINTS
    assert symmetry.MOTOR_IN_JOINTS == names.MOTOR_IN_JOINTS


def test_mirror_matrix_is_a_sparse_involution():
    t = symmetry.T
    np.testing.assert_array_equal(t @ t, np.eye(10))
    np.testing.assert_array_equal(t, t.T)
    assert np.count_nonzero(t) == 10
    q = np.arange(1.0, 11.0)  # left 1..5, right 6..10
    np.testing.assert_array_equal(t @ q, [-6, -7, 8, 9, 10, -1, -2, 3, 4, 5])


def test_coefficients_mirror_row_by_row():
    # Eq. (11): alpha_L = alpha_R T, each row (one coefficient index) a mirrored joint vector.
    alpha_r = np.asarray(jax.random.normal(jax.random.key(0), (6, 10)))
    alpha_l = alpha_r @ symmetry.T
    for k in range(6):
        np.testing.assert_allclose(alpha_l[k], symmetry.mirror(jnp.asarray(alpha_r[k])), atol=1e-6)


def test_role_coordinates_round_trip_and_swap():
    q = jax.random.normal(jax.random.key(1), (10,))
    feet = q[jnp.array([4, 9])]
    for stance in (symmetry.LEFT, symmetry.RIGHT):
        role = symmetry.joints_to_role(q, jnp.asarray(stance))
        np.testing.assert_allclose(symmetry.role_to_joints(role, jnp.asarray(stance), feet), q, atol=1e-6)
    role_right = symmetry.joints_to_role(q, jnp.asarray(symmetry.RIGHT))
    # Right stance: the roles are the right then the left leg's joint angles, unchanged.
    np.testing.assert_allclose(role_right, jnp.concatenate([q[5:9], q[0:4]]), atol=0)
    # The same posture seen after the legs swap roles.
    role_left = symmetry.joints_to_role(q, jnp.asarray(symmetry.LEFT))
    np.testing.assert_allclose(symmetry.swap_roles(role_right), role_left, atol=1e-6)
    np.testing.assert_allclose(symmetry.swap_roles(symmetry.swap_roles(role_right)), role_right, atol=0)


def _set_leg_pose(model, data, side, pose):
    for joint, value in pose.items():
        data.qpos[model.jnt_qposadr[names.joint_id(model, f"{side}-{joint}")]] = value


def _leg_points(model, data, side):
    """World positions of one leg's bodies below the hip and of its foot sites, (n, 3)."""
    bodies = [f"{side}-{b}" for b in ("hip-pitch", "knee", "shin", "tarsus", "foot")]
    sites = [f"{side}-{s}" for s in ("foot-pt", "toe", "heel")]
    return np.concatenate([
        data.xpos[[names.body_id(model, b) for b in bodies]],
        data.site_xpos[[names.site_id(model, s) for s in sites]],
    ])


def _random_leg_pose(rng):
    return {
        "hip-roll": rng.uniform(-0.2, 0.2), "hip-yaw": rng.uniform(-0.3, 0.3), "hip-pitch": rng.uniform(-0.3, 1.0),
        "knee": rng.uniform(-2.0, -1.0), "shin": rng.uniform(-0.1, 0.1), "tarsus": rng.uniform(1.0, 2.0),
        "foot": rng.uniform(-2.0, -1.0),
    }


def _mirror_error(model, data, left_pose, right_pose, signs):
    """Sets (left, right) poses and the right leg to the left's pose times `signs`, and returns how far the
    right leg's points are from the left's mirrored (y -> -y)."""
    data.qpos[:] = model.key(names.STANDING_KEYFRAME).qpos
    data.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    _set_leg_pose(model, data, "left", left_pose)
    _set_leg_pose(model, data, "right", {j: signs.get(j, 1.0) * v for j, v in right_pose.items()})
    mujoco.mj_kinematics(model, data)
    left, right = _leg_points(model, data, "left"), _leg_points(model, data, "right")
    pelvis = data.xpos[names.body_id(model, names.PELVIS_BODY)]
    mirrored = (left - pelvis) * np.array([1.0, -1.0, 1.0]) + pelvis
    return np.abs(right - mirrored).max()


def test_which_joints_flip_under_the_mirror(model):
    """Forward kinematics: the right leg at the left leg's angles, with hip roll and yaw negated, is the
    left leg mirrored in the sagittal plane; flipping any other joint (or not flipping roll/yaw) is not."""
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    expected = dict(zip(names.LEG_MOTOR_JOINTS, symmetry.MIRROR_SIGNS))
    assert expected == {"hip-roll": -1, "hip-yaw": -1, "hip-pitch": 1, "knee": 1, "foot": 1}
    for _ in range(5):
        pose = _random_leg_pose(rng)
        signs = {j: float(s) for j, s in expected.items()}
        assert _mirror_error(model, data, pose, pose, signs) < 1e-6
        for joint in names.LEG_MOTOR_JOINTS:
            wrong = dict(signs, **{joint: -signs[joint]})
            assert _mirror_error(model, data, pose, pose, wrong) > 1e-3, joint


def test_mirroring_a_pose_mirrors_the_feet(model):
    """q -> T q (with the passive shin and tarsus swapped) maps every foot site to its mirror image."""
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    layout = names.make_layout(model)
    motor_qpos = layout.joint_qpos[list(names.MOTOR_IN_JOINTS)]
    passive = [names.JOINTS.index(f"{s}-{j}") for s in names.SIDES for j in ("shin", "tarsus")]
    passive_qpos = layout.joint_qpos[passive]
    sites = [names.site_id(model, s) for s in names.FOOT_SITES + names.TOE_SITES + names.HEEL_SITES]
    for _ in range(5):
        data.qpos[:] = model.key(names.STANDING_KEYFRAME).qpos
        data.qpos[0:2] = 0.0
        data.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
        for side in names.SIDES:
            _set_leg_pose(model, data, side, _random_leg_pose(rng))
        mujoco.mj_kinematics(model, data)
        points = data.site_xpos[sites].copy()
        q = data.qpos[motor_qpos].copy()
        shin_tarsus = data.qpos[passive_qpos].copy()  # left shin, left tarsus, right shin, right tarsus
        data.qpos[motor_qpos] = symmetry.T @ q
        data.qpos[passive_qpos] = np.concatenate([shin_tarsus[2:], shin_tarsus[:2]])
        mujoco.mj_kinematics(model, data)
        mirrored = data.site_xpos[sites]
        # Site lists are (left, right) pairs: after mirroring, left sites sit where the right ones were, y -> -y.
        swapped = points.reshape(3, 2, 3)[:, ::-1].reshape(6, 3) * np.array([1.0, -1.0, 1.0])
        np.testing.assert_allclose(mirrored, swapped, atol=1e-6)
