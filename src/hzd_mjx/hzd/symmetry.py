"""Left/right symmetry of Cassie's legs, Eq. (11), and the leg-role coordinates of the controller.

Motor joints follow `robot.names.MOTOR_JOINTS`: the left leg's (hip roll, hip yaw, hip pitch, knee,
foot), then the right leg's. Mirroring the robot in its sagittal plane (y -> -y) swaps the legs and
flips the sign of the joints whose axes lie in that plane: hip roll (axis +x) and hip yaw (axis +z)
flip; hip pitch, knee and foot (axes along -y) do not. A test checks this with MuJoCo's forward
kinematics. `T` (10 x 10) maps a joint vector to the mirrored robot's: q_mirror = T q, T T = I, and
alpha_L = alpha_R T for coefficient rows (Eq. 11; T is symmetric).

Role coordinates: the 8 Bezier-driven joints as
    [stance hip roll, yaw, pitch, knee, swing hip roll, yaw, pitch, knee],
expressed as if the right leg were the stance leg. In right stance they are the right and left legs'
joint angles; in left stance they are those of the mirrored robot (T q), whose right leg is stance.
The policy always produces right-stance coefficients; `role_to_joints` places them on the legs.

This module keeps its own copy of the joint order (so the controller needs no MuJoCo import); a test
checks it against `robot.names`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

LEFT, RIGHT = 0, 1  # stance side, index into robot.names.SIDES

LEG_JOINTS = ("hip-roll", "hip-yaw", "hip-pitch", "knee", "shin", "tarsus", "foot")  # = names.LEG_JOINTS
LEG_MOTOR_JOINTS = ("hip-roll", "hip-yaw", "hip-pitch", "knee", "foot")  # = names.LEG_MOTOR_JOINTS
NUM_LEG_MOTORS = len(LEG_MOTOR_JOINTS)
NUM_MOTORS = 2 * NUM_LEG_MOTORS
# Position of each motor joint (left leg, then right) in the 14-joint vector (= names.MOTOR_IN_JOINTS).
MOTOR_IN_JOINTS = tuple(side * len(LEG_JOINTS) + LEG_JOINTS.index(j) for side in (LEFT, RIGHT) for j in LEG_MOTOR_JOINTS)

HIP_ROLL, HIP_YAW, HIP_PITCH, KNEE, FOOT = range(NUM_LEG_MOTORS)  # index within one leg's motors
SHIN, TARSUS = LEG_JOINTS.index("shin"), LEG_JOINTS.index("tarsus")  # index within one leg's 7 joints
# Sign of each leg motor joint under the mirror: roll and yaw flip.
MIRROR_SIGNS = np.array([-1.0, -1.0, 1.0, 1.0, 1.0])
NUM_ROLE_PER_LEG = 4  # Bezier-driven joints per leg: the first 4 leg motors (not the foot)
NUM_ROLE = 2 * NUM_ROLE_PER_LEG  # role r: leg role r // NUM_ROLE_PER_LEG (0 stance, 1 swing), joint r % NUM_ROLE_PER_LEG
STANCE_ROLES, SWING_ROLES = slice(0, NUM_ROLE_PER_LEG), slice(NUM_ROLE_PER_LEG, NUM_ROLE)
ROLE_NAMES = tuple(f"{role}-{j}" for role in ("stance", "swing") for j in LEG_MOTOR_JOINTS[:NUM_ROLE_PER_LEG])
# The pitch-plane chain above the foot within one leg's 7 joints (Eq. 8): hip pitch, knee, shin, tarsus.
PITCH_CHAIN = tuple(LEG_JOINTS.index(j) for j in ("hip-pitch", "knee", "shin", "tarsus"))


def mirror_matrix() -> np.ndarray:
    """Eq. (11): the sparse 10 x 10 matrix T, q_mirror = T q (swap legs, flip hip roll and yaw)."""
    t = np.zeros((NUM_MOTORS, NUM_MOTORS))
    for j, sign in enumerate(MIRROR_SIGNS):
        t[j, NUM_LEG_MOTORS + j] = sign
        t[NUM_LEG_MOTORS + j, j] = sign
    return t


T = mirror_matrix()


def leg_motor_index(side: jax.Array | int, joint: int) -> jax.Array:
    """Index in the 10 motor joints of `joint` (HIP_ROLL ...) on leg `side` (LEFT or RIGHT)."""
    return side * NUM_LEG_MOTORS + joint


def mirror(q: jax.Array) -> jax.Array:
    """T q for one motor-joint vector (10,) -> (10,)."""
    return jnp.asarray(T, q.dtype) @ q


def _as_right_stance(q: jax.Array, stance: jax.Array) -> jax.Array:
    """The motor-joint vector of the robot (or its mirror) in which the right leg is stance."""
    return jnp.where(stance == RIGHT, q, mirror(q))


def joints_to_role(q: jax.Array, stance: jax.Array) -> jax.Array:
    """Motor joints (10,) -> role coordinates (8,) for stance side `stance` (LEFT or RIGHT)."""
    qr = _as_right_stance(q, stance)
    right, left = qr[NUM_LEG_MOTORS : NUM_LEG_MOTORS + NUM_ROLE_PER_LEG], qr[:NUM_ROLE_PER_LEG]
    return jnp.concatenate([right, left])


def role_to_joints(role: jax.Array, stance: jax.Array, feet: jax.Array) -> jax.Array:
    """Role coordinates (8,) and the two foot joints (2,: left, right, joint coordinates) -> motor
    joints (10,) for stance side `stance`. Inverse of `joints_to_role` on the non-foot joints."""
    dtype = role.dtype
    zero = jnp.zeros((1,), dtype)
    # In the right-stance frame: left leg = swing roles, right leg = stance roles.
    qr = jnp.concatenate([role[SWING_ROLES], zero, role[STANCE_ROLES], zero])
    q = _as_right_stance(qr, stance)  # T is its own inverse
    foot_index = jnp.array([FOOT, NUM_LEG_MOTORS + FOOT])
    return q.at[foot_index].set(feet.astype(dtype))


def swap_roles(role: jax.Array) -> jax.Array:
    """The role coordinates of the same physical posture after the legs swap roles: [st, sw] ->
    [F sw, F st], F flipping hip roll and yaw (the mirror seen in role coordinates)."""
    flip = jnp.asarray(MIRROR_SIGNS[:NUM_ROLE_PER_LEG], role.dtype)
    return jnp.concatenate([flip * role[SWING_ROLES], flip * role[STANCE_ROLES]])
