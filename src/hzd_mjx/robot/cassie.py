"""Builds the Cassie MuJoCo model in code (mujoco.MjSpec) from the facts in `params.py`.

Two collision variants:
- 'full': pelvis, thighs, shins, tarsi and feet collide with the floor, and the left leg with the right one,
  as in the published model (for evaluation);
- 'feet': only the two foot blades touch the floor (for fast batched rollouts, above all in MJX, where every
  candidate contact pair costs constraint rows whether it touches or not).

Both use the Newton solver (MJX has no PGS) and carry a 'standing' keyframe with both feet on the floor and
the closed loops closed. `add_pd_actuators` adds the PD servos the physics backends use (see its docstring).
"""

from __future__ import annotations

import numpy as np

import mujoco

from hzd_mjx.robot import names, params

VARIANTS = ("full", "feet")

# Standing keyframe (rad; quaternions w, x, y, z for the ball joints): the published model's initial posture
# with the passive joints settled and the pelvis lowered by `experiments/make_keyframe.py`, so that both feet
# rest on the floor and the four-bar loops are closed.
STANDING_JOINTS = {
    "left-hip-roll": 0.00450,
    "left-hip-yaw": 0.00000,
    "left-hip-pitch": 0.49730,
    "left-achilles-rod": (0.97868, -0.01640, 0.01779, -0.20398),
    "left-knee": -1.19970,
    "left-shin": 0.00000,
    "left-tarsus": 1.42115,
    "left-heel-spring": 0.00000,
    "left-foot-crank": -1.48881,
    "left-plantar-rod": 1.47041,
    "left-foot": -1.59680,
    "right-hip-roll": -0.00450,
    "right-hip-yaw": 0.00000,
    "right-hip-pitch": 0.49730,
    "right-achilles-rod": (0.97881, 0.00386, -0.01517, -0.20419),
    "right-knee": -1.19970,
    "right-shin": 0.00000,
    "right-tarsus": 1.42115,
    "right-heel-spring": 0.00000,
    "right-foot-crank": -1.48881,
    "right-plantar-rod": 1.47041,
    "right-foot": -1.59680,
}
STANDING_PELVIS_HEIGHT_M = 1.00511

_ORANGE = (0.9, 0.5, 0.1, 1.0)
_DARK = (0.2, 0.2, 0.22, 1.0)
_COLLISION_RGBA = (0.1, 0.5, 0.9, 0.0)


def _quat_from_xyaxes(xyaxes: tuple[float, ...]) -> np.ndarray:
    x = np.asarray(xyaxes[:3], dtype=float)
    y = np.asarray(xyaxes[3:], dtype=float)
    x /= np.linalg.norm(x)
    y -= x * np.dot(x, y)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    mat = np.stack([x, y, z], axis=1)  # columns are the body axes in the parent frame
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat


def _collision_bits(variant: str, group: str, is_foot: bool) -> tuple[int, int]:
    """(contype, conaffinity) of a robot collision geom. The floor has contype 0, conaffinity 15."""
    if variant == "feet":
        return (1, 0) if is_foot else (0, 0)
    return {"body": (1, 0), "left": (2, 4), "right": (4, 2)}[group]


def _add_visuals(body: mujoco.MjsBody, link: params.Link, children: list[params.Link]) -> None:
    """Primitive shapes that read as Cassie in a render: a rod to each child joint, a ball at the joint."""
    rgba = _DARK if ("rod" in link.name or "spring" in link.name or "crank" in link.name) else _ORANGE
    radius = 0.012 if rgba is _DARK else 0.03
    for child in children:
        end = np.asarray(child.pos_m)
        if np.linalg.norm(end) > 1e-3:
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, *end], size=[radius, 0, 0],
                          rgba=rgba, contype=0, conaffinity=0, group=0, mass=0)
    if link.name.endswith("rod"):
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, 2 * link.com_m[0], 0, 0],
                      size=[0.008, 0, 0], rgba=_DARK, contype=0, conaffinity=0, group=0, mass=0)
    for capsule in link.collision:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=list(capsule.fromto_m),
                      size=[0.6 * capsule.radius_m, 0, 0], rgba=rgba, contype=0, conaffinity=0, group=0, mass=0)


def _set_options(spec: mujoco.MjSpec, variant: str, timestep: float, solver_iterations: int, ls_iterations: int) -> None:
    """Sets the model name, compiler (radians, autolimits), Newton solver, timestep (s), gravity (m/s^2) and visual options."""
    spec.modelname = f"cassie-{variant}"
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    spec.option.timestep = timestep
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.iterations = solver_iterations
    spec.option.ls_iterations = ls_iterations
    spec.option.gravity = [0, 0, -9.81]
    spec.visual.quality.shadowsize = 4096
    spec.visual.map.znear = 0.05


def _add_scene(spec: mujoco.MjSpec) -> None:
    """Adds the checker floor plane (contype 0, conaffinity 15, the project's friction and solref), skybox and two lights."""
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.2, 0.2, 0.2], rgb2=[0.3, 0.3, 0.3], width=512, height=512)
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.4, 0.6, 0.8], rgb2=[0, 0, 0], width=128, height=128)
    floor_material = spec.add_material(name="floor", texrepeat=[1, 1], texuniform=True)
    floor_material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"

    world = spec.worldbody
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[100, 100, 0.125], material="floor",
                   condim=3, contype=0, conaffinity=15, friction=list(params.FLOOR_FRICTION),
                   solref=list(params.CONTACT_SOLREF))
    world.add_light(pos=[0, 0, 5], dir=[0, 0, -1], mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM)
    world.add_light(pos=[0, 0, 3], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                    diffuse=[0.3, 0.3, 0.3], specular=[0, 0, 0])


def _add_pelvis(world: mujoco.MjsBody, variant: str) -> mujoco.MjsBody:
    """Adds the floating pelvis (free joint; mass kg, COM m, inertia kg m^2) with its collision sphere, which
    collides only in the 'full' variant, a visual box and the 'track' camera. Returns the pelvis body."""
    pelvis = world.add_body(name=params.PELVIS_NAME, pos=[0, 0, params.PELVIS_HEIGHT_M])
    pelvis.explicitinertial = True
    pelvis.mass = params.PELVIS_MASS_KG
    pelvis.ipos = list(params.PELVIS_COM_M)
    pelvis.fullinertia = list(params.PELVIS_INERTIA)
    pelvis.add_freejoint()
    centre, radius = params.PELVIS_COLLISION_SPHERE
    contype, conaffinity = (1, 0) if variant == "full" else (0, 0)
    pelvis.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=list(centre), size=[radius, 0, 0], rgba=list(_COLLISION_RGBA),
                    contype=contype, conaffinity=conaffinity, group=3, condim=1, solref=list(params.CONTACT_SOLREF), mass=0)
    pelvis.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0.03, 0, 0.02], size=[0.09, 0.11, 0.07], rgba=_ORANGE,
                    contype=0, conaffinity=0, group=0, mass=0)
    pelvis.add_camera(name="track", pos=[0, -3, 1], mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACK,
                      quat=_quat_from_xyaxes((1, 0, 0, 0, 0.447, 0.894)).tolist())
    return pelvis


def _add_joint(body: mujoco.MjsBody, joint: params.Joint) -> None:
    """Adds a ball joint, or a hinge about the body's z axis with ref and range given in degrees (stored in
    radians), with the joint's damping, armature and stiffness; a joint without a range is unlimited."""
    if joint.kind == "ball":
        spec_joint = body.add_joint(name=joint.name, type=mujoco.mjtJoint.mjJNT_BALL)
    else:
        spec_joint = body.add_joint(name=joint.name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
                                    ref=np.deg2rad(joint.ref_deg))
    spec_joint.damping[0] = joint.damping
    spec_joint.armature = joint.armature
    spec_joint.stiffness[0] = joint.stiffness
    if joint.range_deg is not None:
        spec_joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        spec_joint.range = np.deg2rad(joint.range_deg).tolist()
    else:
        spec_joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE


def _add_link(parent: mujoco.MjsBody, link: params.Link, variant: str) -> mujoco.MjsBody:
    """Adds one link under `parent`: the body (position m, mass kg, COM m, inertia kg m^2), its joint, its
    collision capsules (contype/conaffinity from `_collision_bits`, group 3, invisible) and its visuals."""
    kwargs = {}
    if link.xyaxes is not None:
        kwargs["quat"] = _quat_from_xyaxes(link.xyaxes).tolist()
    body = parent.add_body(name=link.name, pos=list(link.pos_m), **kwargs)
    body.explicitinertial = True
    body.mass = link.mass_kg
    body.ipos = list(link.com_m)
    body.fullinertia = list(link.inertia)
    if link.joint is not None:
        _add_joint(body, link.joint)
    is_foot = link.name in names.FOOT_BODIES
    for capsule in link.collision:
        contype, conaffinity = _collision_bits(variant, capsule.group, is_foot)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=list(capsule.fromto_m),
                      size=[capsule.radius_m, 0, 0], rgba=list(_COLLISION_RGBA), contype=contype,
                      conaffinity=conaffinity, condim=1, group=3, solref=list(params.CONTACT_SOLREF), mass=0)
    _add_visuals(body, link, [c for c in params.LINKS if c.parent == link.name])
    return body


def _add_sites(bodies: dict[str, mujoco.MjsBody]) -> None:
    """Adds the `params.SITES` markers (position in m, in the named body's frame)."""
    for site_name, (body_name, pos) in params.SITES.items():
        bodies[body_name].add_site(name=site_name, pos=list(pos), size=[0.005, 0, 0], rgba=[0.7, 0.2, 0.1, 1])


def _add_closed_loops(spec: mujoco.MjSpec) -> None:
    """Adds one connect equality per `params.CLOSED_LOOPS` entry (anchor in m, in body1's frame)."""
    for loop in params.CLOSED_LOOPS:
        equality = spec.add_equality(name=loop.name, type=mujoco.mjtEq.mjEQ_CONNECT, objtype=mujoco.mjtObj.mjOBJ_BODY,
                                     name1=loop.body1, name2=loop.body2, solref=list(params.EQUALITY_SOLREF))
        equality.data[:3] = loop.anchor_m


def _add_motors(spec: mujoco.MjSpec) -> None:
    """Adds Agility's motors: one motor actuator per `params.MOTORS` entry, named after its joint, with the
    motor's gear and control limited to +-ctrl_limit (joint torque = gear * ctrl, N m)."""
    for motor in params.MOTORS:
        actuator = spec.add_actuator(name=motor.joint, target=motor.joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_motor()
        actuator.gear[0] = motor.gear
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuator.ctrlrange = [-motor.ctrl_limit, motor.ctrl_limit]


def make_spec(variant: str = "full", timestep: float = 0.0005, solver_iterations: int = 50,
              ls_iterations: int = 50, keyframe: bool = True) -> mujoco.MjSpec:
    """Cassie as an editable MjSpec.

    Args:
      variant: 'full' or 'feet' collision model.
      timestep: physics step, s (the paper: 0.0005).
      solver_iterations, ls_iterations: Newton solver and line-search iterations.
      keyframe: add the 'standing' keyframe.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    spec = mujoco.MjSpec()
    _set_options(spec, variant, timestep, solver_iterations, ls_iterations)
    _add_scene(spec)
    bodies = {params.PELVIS_NAME: _add_pelvis(spec.worldbody, variant)}
    for link in params.LINKS:
        bodies[link.name] = _add_link(bodies[link.parent], link, variant)
    _add_sites(bodies)
    _add_closed_loops(spec)
    _add_motors(spec)
    if keyframe:
        spec.add_key(name=names.STANDING_KEYFRAME, qpos=standing_qpos(spec).tolist())
    return spec


def standing_qpos(spec_or_model: mujoco.MjSpec | mujoco.MjModel) -> np.ndarray:
    """The standing posture as a qpos vector of the given model (any Cassie model with Agility's names)."""
    model = spec_or_model.compile() if isinstance(spec_or_model, mujoco.MjSpec) else spec_or_model
    qpos = model.qpos0.copy()
    qpos[:3] = [0.0, 0.0, STANDING_PELVIS_HEIGHT_M]
    qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    for joint_name, value in STANDING_JOINTS.items():
        address = model.jnt_qposadr[names.joint_id(model, joint_name)]
        values = np.atleast_1d(np.asarray(value, dtype=float))
        if values.size == 4:
            values = values / np.linalg.norm(values)  # ball joints: unit quaternions, as MuJoCo keeps them
        qpos[address:address + values.size] = values
    return qpos


def make_model(variant: str = "full", timestep: float = 0.0005, solver_iterations: int = 50,
               ls_iterations: int = 50) -> mujoco.MjModel:
    """The compiled Cassie model (see `make_spec`)."""
    return make_spec(variant, timestep, solver_iterations, ls_iterations).compile()


def add_pd_actuators(spec: mujoco.MjSpec) -> mujoco.MjSpec:
    """Adds PD servos on the ten motor joints so that MuJoCo computes the PD law at every physics step.

    Per motor joint three general actuators with unit gear act on the joint (joint-side torques, N m):
      '<joint>/pd-u0': force = ctrl                   (ctrl = kp * q_des + kd * dq_des + tau_ff)
      '<joint>/pd-kp': force = ctrl * q               (ctrl = -kp; affine gain on the actuator length)
      '<joint>/pd-kd': force = ctrl * dq              (ctrl = -kd; affine gain on the actuator velocity)
    so the joint receives kp (q_des - q) + kd (dq_des - dq) + tau_ff, clamped by the joint's
    actuatorfrcrange to the motor limit gear * ctrl_limit: exactly `hzd.pd.pd_torque` with targets held
    between control ticks, evaluated at every physics step without a round trip to Python. Agility's motors
    stay in the model (with zero control) so that the model keeps its published actuators.
    Works on any Cassie MJCF with Agility's names (e.g. `mujoco.MjSpec.from_file(path)`).
    """
    motors = {actuator.name: actuator for actuator in spec.actuators}
    for joint_name in names.MOTOR_JOINTS:
        if joint_name not in motors:
            raise KeyError(f"no actuator named {joint_name!r} (Agility's motor on that joint sets the torque limit)")
        motor = motors[joint_name]
        limit = abs(motor.gear[0]) * max(abs(motor.ctrlrange[0]), abs(motor.ctrlrange[1]))
        joint = spec.joint(joint_name)
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actfrcrange = [-limit, limit]
        for suffix, gain in (("u0", (1.0, 0.0, 0.0)), ("kp", (0.0, 1.0, 0.0)), ("kd", (0.0, 0.0, 1.0))):
            actuator = spec.add_actuator(name=f"{joint_name}/pd-{suffix}", target=joint_name,
                                         trntype=mujoco.mjtTrn.mjTRN_JOINT)
            actuator.gaintype = mujoco.mjtGain.mjGAIN_FIXED if suffix == "u0" else mujoco.mjtGain.mjGAIN_AFFINE
            actuator.gainprm[:3] = gain
            actuator.biastype = mujoco.mjtBias.mjBIAS_NONE
            actuator.biasprm[:3] = (0.0, 0.0, 0.0)
            actuator.gear[0] = 1.0
            actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            actuator.dyntype = mujoco.mjtDyn.mjDYN_NONE
    return spec


def pd_actuator_ids(model: mujoco.MjModel) -> np.ndarray:
    """(3, 10) actuator ids of the u0, kp and kd servos of each motor joint (names.MOTOR_JOINTS order)."""
    return np.array([[names.actuator_id(model, f"{joint}/pd-{suffix}") for joint in names.MOTOR_JOINTS]
                     for suffix in ("u0", "kp", "kd")])


def candidate_contact_pairs(model: mujoco.MjModel) -> list[tuple[int, int]]:
    """Geom pairs that contype/conaffinity let collide, after MuJoCo's same-body and parent-child filters."""
    pairs = []
    for a in range(model.ngeom):
        for b in range(a + 1, model.ngeom):
            if not ((model.geom_contype[a] & model.geom_conaffinity[b]) or (model.geom_contype[b] & model.geom_conaffinity[a])):
                continue
            body_a, body_b = model.geom_bodyid[a], model.geom_bodyid[b]
            related = model.body_parentid[body_a] == body_b or model.body_parentid[body_b] == body_a
            if body_a == body_b or (0 not in (body_a, body_b) and related):
                continue
            pairs.append((a, b))
    return pairs
