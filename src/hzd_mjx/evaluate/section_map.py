"""The gait's stride map on the full state: coordinates on the constraint manifold and Newton shooting.

The state at a Poincare section (the start of a right-stance step: the controller's steps are time-triggered,
so one stride is 2 step times of control ticks) is the whole of what the next stride depends on: every qpos
coordinate but the neutral ones (plane position x and y: a shifted gait is the same gait; not yaw, which the
policy observes, so a turned gait is not), every qvel, and the controller's continuous memory
(`MEMORY_FIELDS`: the carried step-end posture, the step velocity sums and averages, the foot-placement
offsets).

Perturbations respect the closed chains and the contacts: `SectionChart` perturbs along an orthonormal basis
of the tangent space of the constraint manifold at the section state and projects the perturbed
configuration back onto the manifold by Gauss-Newton steps. The manifold's constraints, taken at the section
state x*:
    - every equality constraint of the model (Cassie's four-bar and heel-spring loops) keeps its value
      (MuJoCo's equality constraints are soft: the cycle's small violation is kept, not removed);
    - every contact point that carries a normal force keeps its normal distance (no further penetration, no
      lift-off), and its contact velocity is zero (no slip): the rigid-contact reading of MuJoCo's soft
      contact, which is what a stance foot on the floor is;
    - the neutral directions are left out: x and y translation, and the spin of a ball-jointed rod about its
      own axis (Cassie's Achilles rods: no constraint holds it and it moves no other body; it would show as a
      multiplier just below 1 that says nothing about the gait).
Velocities are perturbed in the null space of the velocity constraints (equality rows and the three rows of
each force-carrying contact point). Memory coordinates are perturbed one by one. A coordinate that the next
step start overwrites gives a zero column (a multiplier 0), which is what it is.

Why this and not perturbing qpos entries: a perturbed Cassie knee that leaves its heel-spring loop open, or a
stance foot pushed into the floor, starts the stride with a large constraint force impulse that the real gait
never sees; the Jacobian would then mix the gait's dynamics with MuJoCo's constraint stabilisation.

The image of a stride is read back in the same chart: its plane position is aligned with x*'s, its
configuration difference from x* (`mj_differentiatePos`) and velocity difference are projected orthogonally
onto the tangent basis, and its memory difference taken.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import mujoco
import numpy as np

from hzd_mjx.backends.native_rows import MEMORY_FIELDS
from hzd_mjx.kernel.state import FLOAT, F

# MEMORY_FIELDS: the controller's continuous memory at a section, fields of the kernel's float state
# (`kernel.state.FLOAT`), as the one struct-to-row converter reads them.
MIN_CONTACT_FORCE_N = 1.0  # a contact point carrying less normal force is not a constraint of the section


def memory_index() -> np.ndarray:
    """(km,) the float-state indices of MEMORY_FIELDS, in order."""
    return np.concatenate([np.arange(FLOAT[name].start, FLOAT[name].stop) for name in MEMORY_FIELDS])


def _null_space(rows: np.ndarray, dim: int, rtol: float = 1e-9) -> np.ndarray:
    """(dim, k) an orthonormal basis of {d : rows @ d = 0}."""
    if rows.size == 0:
        return np.eye(dim)
    _, sigma, vt = np.linalg.svd(rows)
    rank = int(np.sum(sigma > rtol * max(sigma[0], 1e-300)))
    return vt[rank:].T.copy()


@dataclasses.dataclass(frozen=True)
class _Contact:
    bodies: tuple[int, int]
    local: tuple[np.ndarray, np.ndarray]  # the contact point in each body's frame at x*
    normal: np.ndarray  # (3,) world frame, from geom 1 to geom 2 (the points' normal distance is 0 at x*)


class SectionChart:
    """Coordinates z (k,) = [tangent position (kq), velocity (kv), memory (km)] of section states near x*.

    state(z) -> (qpos, qvel, fs) on the constraint manifold; coordinates(qpos, qvel, fs) -> z; z = 0 is x*.
    Position coordinates are m / rad along orthonormal tangent directions, velocity coordinates m/s / rad/s,
    memory coordinates in the kernel's units (rad, m/s; the step's velocity sums divided by its number of
    samples at x*, so that they are the mean velocity they add up to).
    """

    def __init__(self, model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, fs: np.ndarray,
                 memory: np.ndarray | None = None, min_contact_force_N: float = MIN_CONTACT_FORCE_N):
        self.model = model
        self.qpos0, self.qvel0, self.fs0 = (np.array(a, float) for a in (qpos, qvel, fs))
        self.memory = memory_index() if memory is None else np.asarray(memory, int)
        # The step's velocity sums are charted as the mean velocity they add up to (m/s): / the samples at x*.
        sums = [F.velocity_sum, F.velocity_sum + 1, F.error_sum, F.error_sum + 1]
        samples = self.fs0[F.num_samples] if self.fs0.size > F.num_samples else 1.0
        self.memory_scale = np.where(np.isin(self.memory, sums), 1.0 / max(samples, 1.0), 1.0)
        if model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError("section chart: the model's first joint must be the floating base (a free joint)")
        self.data = mujoco.MjData(model)
        self._set(self.qpos0, self.qvel0)
        self.contacts = self._force_contacts(min_contact_force_N)
        eq_rows, self.eq_pos0 = self._equality()
        point_rows = [self._point_jacobian(c) for c in self.contacts]
        normal_rows = [c.normal @ rows for c, rows in zip(self.contacts, point_rows)]
        self.neutral = self._neutral_rows()  # depends on x* only: held fixed by every projection step
        position_rows = np.vstack([eq_rows, *[r[None] for r in normal_rows], self.neutral])
        velocity_rows = np.vstack([eq_rows, *point_rows, self._spin_rows()])
        self.position_basis = _null_space(position_rows, model.nv)
        self.velocity_basis = _null_space(velocity_rows, model.nv)

    # -- the manifold ------------------------------------------------------------------------------
    def _set(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0 if qvel is None else qvel
        mujoco.mj_forward(self.model, self.data)

    def _force_contacts(self, min_force: float) -> list[_Contact]:
        contacts, wrench = [], np.zeros(6)
        for i in range(self.data.ncon):
            contact = self.data.contact[i]
            if contact.efc_address < 0:
                continue
            mujoco.mj_contactForce(self.model, self.data, i, wrench)
            if wrench[0] < min_force:
                continue
            bodies = (int(self.model.geom_bodyid[contact.geom1]), int(self.model.geom_bodyid[contact.geom2]))
            local = tuple(self.data.xmat[b].reshape(3, 3).T @ (contact.pos - self.data.xpos[b]) for b in bodies)
            contacts.append(_Contact(bodies, local, np.array(contact.frame[:3])))
        return contacts

    def _point(self, body: int, local: np.ndarray) -> np.ndarray:
        return self.data.xpos[body] + self.data.xmat[body].reshape(3, 3) @ local

    def _point_jacobian(self, contact: _Contact) -> np.ndarray:
        """(3, nv) d(point on body 2 - point on body 1)/dq at the current state (the world body's is 0)."""
        rows = []
        for body, local in zip(contact.bodies, contact.local):
            jac = np.zeros((3, self.model.nv))
            if body != 0:
                mujoco.mj_jac(self.model, self.data, jac, None, self._point(body, local), body)
            rows.append(jac)
        return rows[1] - rows[0]

    def _contact_distances(self) -> np.ndarray:
        return np.array([c.normal @ (self._point(c.bodies[1], c.local[1]) - self._point(c.bodies[0], c.local[0]))
                         for c in self.contacts])

    def _equality(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows (ne, nv), positions (ne,)) of the equality constraint rows at the current state."""
        rows = np.flatnonzero(self.data.efc_type[:self.data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        if mujoco.mj_isSparse(self.model):
            dense = np.zeros((self.data.nefc, self.model.nv))
            mujoco.mju_sparse2dense(dense, self.data.efc_J, self.data.efc_J_rownnz, self.data.efc_J_rowadr,
                                    self.data.efc_J_colind)
        else:
            dense = self.data.efc_J[:self.data.nefc * self.model.nv].reshape(self.data.nefc, self.model.nv)
        return dense[rows].copy(), self.data.efc_pos[rows].copy()

    def _neutral_rows(self) -> np.ndarray:
        """(2 + ns, nv): x and y translation, then the rods' spin rows."""
        rows = np.zeros((2, self.model.nv))
        rows[0, 0] = rows[1, 1] = 1.0
        return np.vstack([rows, self._spin_rows()])

    def _spin_rows(self) -> np.ndarray:
        """(ns, nv): the spin of each ball-jointed rod about its own axis (the line from the ball's centre to
        the anchor of a connect constraint on the rod: Cassie's Achilles rods). No constraint holds it and it
        moves no other body: a neutral direction of the model, left out of the chart."""
        rows = []
        for eq in range(self.model.neq):
            if self.model.eq_type[eq] != mujoco.mjtEq.mjEQ_CONNECT or self.model.eq_objtype[eq] != mujoco.mjtObj.mjOBJ_BODY:
                continue
            for body, anchor in ((self.model.eq_obj1id[eq], self.model.eq_data[eq, :3]),
                                 (self.model.eq_obj2id[eq], self.model.eq_data[eq, 3:6])):
                for joint in range(self.model.body_jntadr[body], self.model.body_jntadr[body] + self.model.body_jntnum[body]):
                    if self.model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_BALL:
                        continue
                    axis = np.asarray(anchor, float) - self.model.jnt_pos[joint]
                    if np.linalg.norm(axis) < 1e-9:
                        continue
                    row = np.zeros(self.model.nv)
                    row[self.model.jnt_dofadr[joint]:self.model.jnt_dofadr[joint] + 3] = axis / np.linalg.norm(axis)
                    rows.append(row)  # a ball joint's angular dofs are in its body's frame, as the anchor is
        return np.array(rows).reshape(-1, self.model.nv)

    def _constraint_residual(self) -> tuple[np.ndarray, np.ndarray]:
        rows, positions = self._equality()
        point_rows = [c.normal @ self._point_jacobian(c) for c in self.contacts]
        jac = np.vstack([rows, *[r[None] for r in point_rows], self.neutral])
        residual = np.concatenate([positions - self.eq_pos0, self._contact_distances(), np.zeros(len(self.neutral))])
        return jac, residual

    def project(self, qpos: np.ndarray, tol: float = 1e-12, max_iters: int = 8) -> tuple[np.ndarray, float]:
        """qpos moved onto the constraint manifold through x* by Gauss-Newton (minimum-norm tangent steps,
        neutral directions held): (qpos, the largest remaining constraint residual)."""
        qpos = np.array(qpos, float)
        self._set(qpos)
        jac, residual = self._constraint_residual()
        for _ in range(max_iters):
            if np.max(np.abs(residual), initial=0.0) < tol:
                break
            step = -np.linalg.lstsq(jac, residual, rcond=None)[0]
            mujoco.mj_integratePos(self.model, qpos, step, 1.0)
            self._set(qpos)
            jac, residual = self._constraint_residual()
        return qpos, float(np.max(np.abs(residual), initial=0.0))

    # -- the chart ---------------------------------------------------------------------------------
    @property
    def sizes(self) -> tuple[int, int, int]:
        return self.position_basis.shape[1], self.velocity_basis.shape[1], self.memory.size

    @property
    def dimension(self) -> int:
        return sum(self.sizes)

    def labels(self) -> list[str]:
        kq, kv, _ = self.sizes
        fields = {column: f"{name}[{i}]" for name in MEMORY_FIELDS
                  for i, column in enumerate(range(FLOAT[name].start, FLOAT[name].stop))}
        return ([f"position_{i}" for i in range(kq)] + [f"velocity_{i}" for i in range(kv)]
                + [fields.get(int(i), f"fs[{i}]") for i in self.memory])

    def state(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The section state at chart coordinates z (k,): (qpos (nq,), qvel (nv,), fs (FLOAT.size,))."""
        kq, kv, _ = self.sizes
        z = np.asarray(z, float)
        qpos = self.qpos0.copy()
        mujoco.mj_integratePos(self.model, qpos, self.position_basis @ z[:kq], 1.0)
        qpos, _ = self.project(qpos)
        qvel = self.qvel0 + self.velocity_basis @ z[kq:kq + kv]
        fs = self.fs0.copy()
        fs[self.memory] += z[kq + kv:] / self.memory_scale
        return qpos, qvel, fs

    def coordinates(self, qpos: np.ndarray, qvel: np.ndarray, fs: np.ndarray) -> np.ndarray:
        """Chart coordinates (k,) of a section state, after aligning its plane position with x*'s."""
        qpos, qvel = np.array(qpos, float), np.array(qvel, float)
        qpos[:2] = self.qpos0[:2]
        difference = np.zeros(self.model.nv)
        mujoco.mj_differentiatePos(self.model, difference, 1.0, self.qpos0, qpos)
        return np.concatenate([self.position_basis.T @ difference, self.velocity_basis.T @ (qvel - self.qvel0),
                               (np.asarray(fs, float)[self.memory] - self.fs0[self.memory]) * self.memory_scale])


# ---------------------------------------------------------------------------------------------
# Newton shooting and the step-size check on any batched map.

BatchedMap = Callable[[np.ndarray], np.ndarray]  # (m, k) -> (m, k)


STENCIL = (0.5, 1.0, 2.0)  # multiples of a coordinate's step at which it is perturbed, both signs


def batched_jacobian(return_map: BatchedMap, z: np.ndarray, steps: np.ndarray,
                     stencil: tuple[float, ...] = STENCIL) -> tuple[np.ndarray, np.ndarray]:
    """(DP (k, k), P(z) (k,)): column i is the least-squares slope through the central differences
    (P(z + s h_i e_i) - P(z - s h_i e_i)) / 2 for s in `stencil` (h: `steps`, one per coordinate); with
    stencil (1,) plain central differences. All 2 k len(stencil) + 1 points go to the map in one call.

    Several step multiples, not one: a time-stepped contact simulation's stride map is smooth only in
    pieces (a touchdown moves by whole physics steps), and the slope through several points averages
    those jumps where one difference would carry a whole jump."""
    z = np.asarray(z, float)
    h = np.broadcast_to(np.asarray(steps, float), z.shape)
    k, scales = z.size, np.asarray(stencil, float)
    offsets = np.concatenate([s * np.diag(h) for s in scales])  # (len(stencil) k, k)
    images = np.asarray(return_map(np.concatenate([z[None], z + offsets, z - offsets])), float)
    if images.shape != (1 + 2 * len(offsets), k) or not np.all(np.isfinite(images)):
        raise ValueError("return map: a non-finite or misshapen image (did a perturbed stride fall?)")
    plus = images[1:1 + len(offsets)].reshape(len(scales), k, k)
    minus = images[1 + len(offsets):].reshape(len(scales), k, k)
    half_differences = (plus - minus) / 2.0  # (len(stencil), column i, output)
    slopes = np.tensordot(scales, half_differences, axes=1) / (np.sum(scales ** 2) * h[:, None])
    return slopes.T, images[0]


@dataclasses.dataclass(frozen=True)
class ShootingResult:
    z: np.ndarray  # (k,) the fixed point found, chart coordinates
    residual: float  # |P(z) - z|, infinity norm
    history: tuple[float, ...]  # the residual before each Newton step and after the last
    jacobian: np.ndarray  # (k, k) DP at z (step `steps`)
    converged: bool  # residual <= tol


def newton_fixed_point(return_map: BatchedMap, z0: np.ndarray, steps: np.ndarray, tol: float = 1e-6,
                       max_iters: int = 3) -> ShootingResult:
    """Newton shooting for P(z) = z: z <- z - (DP(z) - I)^-1 (P(z) - z), DP by central differences. Stops at
    residual <= tol, after max_iters steps, or when a step does not lower the residual (the map's rounding
    floor).

    Args:
      return_map: P, batched (m, k) -> (m, k).
      z0: (k,) the first guess.
      steps: (k,) the finite-difference step per coordinate (`batched_jacobian`).
      tol: the residual |P(z) - z| (infinity norm) that counts as converged.
      max_iters: Newton steps at most.

    Returns:
      The best point found, with its residual history and Jacobian.
    """
    z = np.asarray(z0, float).copy()
    jac, image = batched_jacobian(return_map, z, steps)
    residual = float(np.max(np.abs(image - z)))
    best = (z, residual, jac)
    history = [residual]
    for _ in range(max_iters):
        if residual <= tol:
            break
        step = np.linalg.lstsq(jac - np.eye(z.size), -(image - z), rcond=None)[0]
        z = z + step
        jac, image = batched_jacobian(return_map, z, steps)
        residual = float(np.max(np.abs(image - z)))
        history.append(residual)
        if residual >= best[1]:
            break
        best = (z, residual, jac)
    z, residual, jac = best
    return ShootingResult(z, residual, tuple(history), jac, residual <= tol)


def sorted_eigen(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eigenvalues (k,), eigenvectors (k, k) as columns), by decreasing magnitude."""
    values, vectors = np.linalg.eig(matrix)
    order = np.argsort(-np.abs(values), kind="stable")
    return values[order], vectors[:, order]


def step_check(return_map: BatchedMap, z: np.ndarray, steps: np.ndarray, jacobian_at_steps: np.ndarray,
               factors: tuple[float, ...] = (1 / 3, 3.0), num_compared: int = 6, keep: np.ndarray | None = None) -> dict:
    """The leading multipliers at steps * factor against those at `steps`.

    Args:
      return_map: P, batched (m, k) -> (m, k).
      z: (k,) the fixed point.
      steps: (k,) the reference finite-difference steps.
      jacobian_at_steps: (k, k) DP at z with `steps`.
      factors: the step multiples compared.
      num_compared: the reference's largest multipliers matched to the nearest at each factor.
      keep: the coordinates whose block of DP is compared (None: all).

    Returns:
      {'factors', 'max_abs' per step (steps first), 'max_abs_spread' (the largest |max_abs - max_abs at
      steps|), 'leading' [[re, im], ...] per step, 'max_difference'} (the largest distance between matched
      leading multipliers).
    """
    keep = np.arange(len(z)) if keep is None else np.asarray(keep)
    reference = sorted_eigen(jacobian_at_steps[np.ix_(keep, keep)])[0]
    lead = reference[:num_compared]
    rows, worst = [reference], 0.0
    for factor in factors:
        values = sorted_eigen(batched_jacobian(return_map, z, np.asarray(steps) * factor)[0][np.ix_(keep, keep)])[0]
        rows.append(values)
        worst = max(worst, max(float(np.min(np.abs(values - v))) for v in lead))
    largest = [float(np.abs(v).max()) for v in rows]
    return {"factors": [1.0, *factors], "max_abs": largest, "max_abs_spread": max(abs(x - largest[0]) for x in largest),
            "leading": [[[float(x.real), float(x.imag)] for x in v[:num_compared]] for v in rows],
            "max_difference": worst}
