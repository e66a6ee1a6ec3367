"""Randomized copies of a Cassie model (`env.randomize`, issue 28): link masses, a pelvis payload, floor
friction, joint damping and motor strength, drawn from ranges with a NumPy Generator.

    values = draw_values(rng, ranges)             # {'mass_scale': 1.07, 'payload_kg': 3.2, ...}
    model = randomized_model(nominal, values)     # a copy of nominal; nominal is not changed

A randomized model has the nominal model's sizes, so an MjData made from either steps with both. Works on
any Cassie model with the PD servos (`cassie.add_pd_actuators`) and Agility's names.
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import numpy as np

import mujoco

from hzd_mjx.config_sections import RandomizeConfig
from hzd_mjx.robot import cassie, names

# The quantities drawn, in the order `draw_values` draws them (one uniform number each).
QUANTITIES = ("mass_scale", "payload_kg", "friction", "damping_scale", "strength_scale")


class Randomized(NamedTuple):
    """One randomized model and the values it was built from (`draw_values`)."""

    model: mujoco.MjModel
    values: dict[str, float | None]


def draw_values(rng: np.random.Generator, ranges: RandomizeConfig) -> dict[str, float | None]:
    """One model's values, uniform in `ranges`: {QUANTITIES[i]: value}. friction is None where ranges.friction
    is None (the model's own). Every call draws len(QUANTITIES) numbers from rng, whatever the ranges, so that a
    seed gives each quantity the same uniform draw under other ranges."""
    uniform = rng.random(len(QUANTITIES))
    values: dict[str, float | None] = {}
    for name, u in zip(QUANTITIES, uniform):
        bounds = getattr(ranges, name)
        values[name] = None if bounds is None else float(bounds[0] + (bounds[1] - bounds[0]) * u)
    return values


def randomized_model(nominal: mujoco.MjModel, values: dict[str, float | None]) -> mujoco.MjModel:
    """A copy of `nominal` with `values` (keys of QUANTITIES; a missing key or None keeps the nominal):

    - mass_scale s: every body's mass and inertia times s;
    - payload_kg m: m kg more on the pelvis, at the pelvis' COM and spread like the pelvis' own mass: the pelvis'
      inertia times (M + m) / M (M its mass after mass_scale), its radii of gyration unchanged;
    - friction mu: the sliding friction of the floor (the world body's colliding geoms) and of every geom that
      can touch it, all set to mu. MuJoCo gives a contact the larger of its two geoms' coefficients (geoms of
      equal priority), so every contact with the floor then has sliding friction mu exactly (torsional and
      rolling friction unchanged; robot-robot contacts in the 'full' variant get mu too);
    - damping_scale d: every degree of freedom's passive damping (dof_damping) times d;
    - strength_scale k: the PD servos' gains (gainprm of the u0, kp and kd actuators) and the motor joints'
      actuator-force limits (jnt_actfrcrange) times k, so the torque a servo delivers for the same controls,
      k (kp (q_des - q) + kd (dq_des - dq) + tau_ff), and the limit it is clamped to both scale by k. Agility's
      motor actuators (zero control) are unchanged.

    The constants MuJoCo derives from masses are recomputed at the model's qpos0, as the compiler computes them:
    subtree masses (the COM), the constraint solver's inverse weights (mj_setConst) and the mean inertia the
    solver's tolerance is scaled by (stat.meaninertia, the mean of the mass matrix's diagonal).
    """
    model = copy.deepcopy(nominal)
    scale = values.get("mass_scale")
    if scale is not None:
        model.body_mass[:] *= scale
        model.body_inertia[:] *= scale
    payload = values.get("payload_kg")
    if payload:
        pelvis = names.body_id(model, names.PELVIS_BODY)
        model.body_inertia[pelvis] *= (model.body_mass[pelvis] + payload) / model.body_mass[pelvis]
        model.body_mass[pelvis] += payload
    friction = values.get("friction")
    if friction is not None:
        model.geom_friction[floor_contact_geoms(model), 0] = friction
    damping = values.get("damping_scale")
    if damping is not None:
        model.dof_damping[:] *= damping
    strength = values.get("strength_scale")
    if strength is not None:
        servos = cassie.pd_actuator_ids(model).reshape(-1)
        model.actuator_gainprm[servos, :3] *= strength
        joints = [names.joint_id(model, joint) for joint in names.MOTOR_JOINTS]
        model.jnt_actfrcrange[joints] *= strength
    _set_derived(model)
    return model


def _set_derived(model: mujoco.MjModel) -> None:
    data = mujoco.MjData(model)
    mujoco.mj_setConst(model, data)
    data.qpos[:] = model.qpos0
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_crb(model, data)
    inertia = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, inertia)
    model.stat.meaninertia = float(np.trace(inertia) / model.nv)


def floor_contact_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the floor's geoms (the world body's colliding geoms) and of every geom that can touch them
    (contype/conaffinity), sorted."""
    colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    floor = np.flatnonzero((model.geom_bodyid == 0) & colliding)
    touches = np.zeros(model.ngeom, bool)
    for geom in floor:
        touches |= ((model.geom_contype & model.geom_conaffinity[geom]) != 0) | (
            (model.geom_conaffinity & model.geom_contype[geom]) != 0)
    touches[floor] = True
    return np.flatnonzero(touches)


def randomize_model(nominal: mujoco.MjModel, rng: np.random.Generator, ranges: RandomizeConfig) -> Randomized:
    """`draw_values` then `randomized_model`."""
    values = draw_values(rng, ranges)
    return Randomized(randomized_model(nominal, values), values)


def make_pool(nominal: mujoco.MjModel, ranges: RandomizeConfig, num_models: int, seed: int) -> tuple[Randomized, ...]:
    """num_models randomized models; model i from its own stream of the seed (NumPy's SeedSequence of
    (seed mod 2^64, i)), so model i is the same whatever num_models is. Deterministic for a seed."""
    return tuple(randomize_model(nominal, np.random.default_rng([seed % 2**64, i]), ranges) for i in range(num_models))


def same_sizes(a: mujoco.MjModel, b: mujoco.MjModel) -> bool:
    """Whether an MjData made from one model can be stepped with the other (the sizes MjData is allocated by)."""
    fields = ("nq", "nv", "nu", "na", "nbody", "njnt", "ngeom", "nsite", "neq", "nmocap", "nsensordata", "nuserdata",
              "nconmax", "njmax", "narena")
    return all(getattr(a, f, None) == getattr(b, f, None) for f in fields)
