"""Cassie's physical facts as a table: link frames, inertias, joints, springs, motors, closed loops.

The figures are those of Agility Robotics' and Oregon State University's published Cassie MuJoCo model (the
model the paper used), transcribed as data; `cassie.py` builds an MJCF model from them in code. Units are in
the names: positions in m in the parent body's frame, masses in kg, inertias in kg m^2 about the centre of mass
in the body frame (ixx, iyy, izz, ixy, ixz, iyz), angles in degrees, damping in N m s/rad, stiffness in N m/rad.
A body frame given by `xyaxes` has its x and y axes in the parent frame; hinge joints turn about the body's z.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Joint:
    name: str
    kind: str  # 'hinge' (about the body's z axis) or 'ball'
    range_deg: tuple[float, float] | None  # None: unlimited
    ref_deg: float = 0.0  # joint angle at which the body frame is as written (MuJoCo's `ref`)
    damping: float = 0.0
    armature: float = 0.0  # reflected rotor inertia, kg m^2
    stiffness: float = 0.0  # passive spring about ref (knee-shin 1500, heel 1250 N m/rad)


@dataclasses.dataclass(frozen=True)
class Capsule:
    fromto_m: tuple[float, float, float, float, float, float]
    radius_m: float
    group: str  # 'body' collides with the floor; 'left'/'right' also with the other leg


@dataclasses.dataclass(frozen=True)
class Link:
    name: str
    parent: str
    pos_m: tuple[float, float, float]
    xyaxes: tuple[float, ...] | None
    mass_kg: float
    com_m: tuple[float, float, float]
    inertia: tuple[float, float, float, float, float, float]
    joint: Joint | None
    collision: tuple[Capsule, ...] = ()


@dataclasses.dataclass(frozen=True)
class Motor:
    joint: str  # the motor is named after the joint it drives
    gear: float
    ctrl_limit: float  # motor-side torque limit, N m (the joint side sees gear * ctrl_limit)
    max_rpm: float  # no-load motor speed


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    name: str
    body1: str
    body2: str
    anchor_m: tuple[float, float, float]  # in body1's frame


PELVIS_NAME = "cassie-pelvis"
PELVIS_HEIGHT_M = 1.01  # initial pelvis height in the published model
PELVIS_MASS_KG = 10.33
PELVIS_COM_M = (0.05066, 0.000346, 0.02841)
PELVIS_INERTIA = (0.085821, 0.049222, 0.08626, 1.276e-05, -0.00016022, -0.000414)
PELVIS_COLLISION_SPHERE = ((0.02, 0.0, 0.02), 0.15)  # centre in the pelvis frame, radius, m

SITES = {  # name: (body, position in the body frame)
    "imu": ("cassie-pelvis", (0.03155, 0.0, -0.07996)),
    "left-foot-pt": ("left-foot", (0.01965, 0.05375, 0.0)),
    "left-toe": ("left-foot", (-0.052821, 0.092622, 0.0)),
    "left-heel": ("left-foot", (0.069746, -0.010224, 0.0)),
    "right-foot-pt": ("right-foot", (0.01965, 0.05375, 0.0)),
    "right-toe": ("right-foot", (-0.052821, 0.092622, 0.0)),
    "right-heel": ("right-foot", (0.069746, -0.010224, 0.0)),
}

LINKS = (
    Link('left-hip-roll', parent='cassie-pelvis', pos_m=(0.021, 0.135, 0.0), xyaxes=(0.0, 0.0, -1.0, 0.0, 1.0, 0.0),
         mass_kg=1.82, com_m=(-0.01793, 0.0001, -0.04428), inertia=(0.003431, 0.003793, 0.002135, -6.65e-07, -0.00084, 3.99e-06),
         joint=Joint('left-hip-roll', 'hinge', range_deg=(-15.0, 22.5), ref_deg=0.0, damping=1.0, armature=0.038125, stiffness=0.0),
         collision=()),
    Link('left-hip-yaw', parent='left-hip-roll', pos_m=(0.0, 0.0, -0.07), xyaxes=(0.0, 0.0, 1.0, 0.0, 1.0, 0.0),
         mass_kg=1.171, com_m=(0.0, -1e-05, -0.034277), inertia=(0.002443, 0.002803, 0.000842, -4e-08, 2.462e-07, -2.71e-08),
         joint=Joint('left-hip-yaw', 'hinge', range_deg=(-22.5, 22.5), ref_deg=0.0, damping=1.0, armature=0.038125, stiffness=0.0),
         collision=()),
    Link('left-hip-pitch', parent='left-hip-yaw', pos_m=(0.0, 0.0, -0.09), xyaxes=(0.0, 0.0, -1.0, 1.0, 0.0, 0.0),
         mass_kg=5.52, com_m=(0.05946, 5e-05, -0.03581), inertia=(0.010898, 0.029714, 0.030257, -0.0002669, -5.721e-05, 9.17e-06),
         joint=Joint('left-hip-pitch', 'hinge', range_deg=(-50.0, 80.0), ref_deg=0.0, damping=1.0, armature=0.09344, stiffness=0.0),
         collision=(Capsule((0.0, 0.0, -0.04, 0.12, 0.0, -0.0355), 0.08, 'body'),)),
    Link('left-achilles-rod', parent='left-hip-pitch', pos_m=(0.0, 0.0, 0.045),
         xyaxes=(0.7922, -0.60599, -0.072096, 0.60349, 0.79547, -0.054922),
         mass_kg=0.1567, com_m=(0.24719, 0.0, 0.0), inertia=(3.754e-06, 0.004487, 0.004488, -3.74e-08, -1.61e-08, 0.0),
         joint=Joint('left-achilles-rod', 'ball', range_deg=None, ref_deg=0.0, damping=0.01, armature=0.0, stiffness=0.0),
         collision=()),
    Link('left-knee', parent='left-hip-pitch', pos_m=(0.12, 0.0, 0.0045), xyaxes=(0.70711, -0.70711, 0.0, 0.70711, 0.70711, 0.0),
         mass_kg=0.7578, com_m=(0.023, 0.03207, -0.002181), inertia=(0.001376, 0.0010335, 0.0021637, -0.00039744, -4.085e-05, -5.374e-05),
         joint=Joint('left-knee', 'hinge', range_deg=(-164.0, -37.0), ref_deg=-45.0, damping=1.0, armature=0.09344, stiffness=0.0),
         collision=()),
    Link('left-knee-spring', parent='left-knee', pos_m=(0.06068, 0.08241, 0.0), xyaxes=None,
         mass_kg=0.186, com_m=(0.0836, 0.0034, 0.0), inertia=(5.215e-05, 0.00041205, 0.0003669, 6.87e-06, 0.0, 0.0),
         joint=None,
         collision=()),
    Link('left-shin', parent='left-knee', pos_m=(0.06068, 0.04741, 0.0), xyaxes=None,
         mass_kg=0.577, com_m=(0.18338, 0.001169, 0.0002123), inertia=(0.00035939, 0.014728, 0.014707, -0.00020981, 2.266e-05, -1.2e-07),
         joint=Joint('left-shin', 'hinge', range_deg=(-20.0, 20.0), ref_deg=0.0, damping=0.1, armature=0.0, stiffness=1500.0),
         collision=(Capsule((0.0, 0.0, 0.0, 0.43476, 0.02, 0.0), 0.04, 'left'),)),
    Link('left-tarsus', parent='left-shin', pos_m=(0.43476, 0.02, 0.0), xyaxes=(0.52992, 0.84805, 0.0, -0.84805, 0.52992, 0.0),
         mass_kg=0.782, com_m=(0.11046, -0.03058, -0.00131), inertia=(0.00039238, 0.013595, 0.013674, 0.00023651, -4.987e-05, -4.82e-06),
         joint=Joint('left-tarsus', 'hinge', range_deg=(50.0, 170.0), ref_deg=58.0, damping=0.1, armature=0.0, stiffness=0.0),
         collision=(Capsule((-0.01269, -0.03059, 0.00092, 0.408, -0.04, 0.0), 0.04, 'left'),)),
    Link('left-heel-spring', parent='left-tarsus', pos_m=(-0.01269, -0.03059, 0.00092),
         xyaxes=(-0.91211, 0.40829, 0.036948, -0.40992, -0.90952, -0.068841),
         mass_kg=0.126, com_m=(0.081, 0.0022, 0.0), inertia=(2.959e-05, 0.00022231, 0.0002007, 7.15e-06, -6e-07, 1e-07),
         joint=Joint('left-heel-spring', 'hinge', range_deg=None, ref_deg=0.0, damping=0.0, armature=0.0, stiffness=1250.0),
         collision=()),
    Link('left-foot-crank', parent='left-tarsus', pos_m=(0.058, -0.034, 0.02275), xyaxes=None,
         mass_kg=0.1261, com_m=(0.00493, 2e-05, -0.00215), inertia=(2.6941e-05, 4.9621e-05, 6.3362e-05, -2.1e-09, -3.9623e-06, -1.09e-08),
         joint=Joint('left-foot-crank', 'hinge', range_deg=(-140.0, -30.0), ref_deg=0.0, damping=1.0, armature=0.0, stiffness=0.0),
         collision=()),
    Link('left-plantar-rod', parent='left-foot-crank', pos_m=(0.055, 0.0, -0.00791), xyaxes=None,
         mass_kg=0.1186, com_m=(0.17792, 0.0, 0.0), inertia=(2.779e-06, 0.001774, 0.001775, -2.34e-08, -8.1e-09, 0.0),
         joint=Joint('left-plantar-rod', 'hinge', range_deg=None, ref_deg=0.0, damping=0.0, armature=0.0, stiffness=0.0),
         collision=()),
    Link('left-foot', parent='left-tarsus', pos_m=(0.408, -0.04, 0.0), xyaxes=None,
         mass_kg=0.1498, com_m=(0.00474, 0.02748, -0.00014), inertia=(0.00017388, 0.00016793, 0.00033261, 0.00011814, 1.36e-06, -4e-07),
         joint=Joint('left-foot', 'hinge', range_deg=(-140.0, -30.0), ref_deg=0.0, damping=1.0, armature=0.01225, stiffness=0.0),
         collision=(Capsule((-0.052821, 0.092622, 0.0, 0.069746, -0.010224, 0.0), 0.02, 'left'),)),
    Link('right-hip-roll', parent='cassie-pelvis', pos_m=(0.021, -0.135, 0.0), xyaxes=(0.0, 0.0, -1.0, 0.0, 1.0, 0.0),
         mass_kg=1.82, com_m=(-0.01793, 0.0001, -0.04428), inertia=(0.003431, 0.003793, 0.002135, 6.65e-07, -0.00084, -3.99e-06),
         joint=Joint('right-hip-roll', 'hinge', range_deg=(-22.5, 15.0), ref_deg=0.0, damping=1.0, armature=0.038125, stiffness=0.0),
         collision=()),
    Link('right-hip-yaw', parent='right-hip-roll', pos_m=(0.0, 0.0, -0.07), xyaxes=(0.0, 0.0, 1.0, 0.0, 1.0, 0.0),
         mass_kg=1.171, com_m=(0.0, 1e-05, -0.034277), inertia=(0.002443, 0.002803, 0.000842, 4e-08, 2.462e-07, 2.71e-08),
         joint=Joint('right-hip-yaw', 'hinge', range_deg=(-22.5, 22.5), ref_deg=0.0, damping=1.0, armature=0.038125, stiffness=0.0),
         collision=()),
    Link('right-hip-pitch', parent='right-hip-yaw', pos_m=(0.0, 0.0, -0.09), xyaxes=(0.0, 0.0, -1.0, 1.0, 0.0, 0.0),
         mass_kg=5.52, com_m=(0.05946, 5e-05, 0.03581), inertia=(0.010898, 0.029714, 0.030257, -0.0002669, 5.721e-05, -9.17e-06),
         joint=Joint('right-hip-pitch', 'hinge', range_deg=(-50.0, 80.0), ref_deg=0.0, damping=1.0, armature=0.09344, stiffness=0.0),
         collision=(Capsule((0.0, 0.0, 0.04, 0.12, 0.0, 0.0355), 0.08, 'body'),)),
    Link('right-achilles-rod', parent='right-hip-pitch', pos_m=(0.0, 0.0, -0.045),
         xyaxes=(0.7922, -0.60599, 0.072096, 0.60349, 0.79547, 0.054922),
         mass_kg=0.1567, com_m=(0.24719, 0.0, 0.0), inertia=(3.754e-06, 0.004487, 0.004488, -3.74e-08, 1.61e-08, 0.0),
         joint=Joint('right-achilles-rod', 'ball', range_deg=None, ref_deg=0.0, damping=0.01, armature=0.0, stiffness=0.0),
         collision=()),
    Link('right-knee', parent='right-hip-pitch', pos_m=(0.12, 0.0, -0.0045), xyaxes=(0.70711, -0.70711, 0.0, 0.70711, 0.70711, 0.0),
         mass_kg=0.7578, com_m=(0.023, 0.03207, 0.002181), inertia=(0.001376, 0.0010335, 0.0021637, -0.00039744, 4.085e-05, 5.374e-05),
         joint=Joint('right-knee', 'hinge', range_deg=(-164.0, -37.0), ref_deg=-45.0, damping=1.0, armature=0.09344, stiffness=0.0),
         collision=()),
    Link('right-knee-spring', parent='right-knee', pos_m=(0.06068, 0.08241, 0.0), xyaxes=None,
         mass_kg=0.186, com_m=(0.0836, 0.0034, 0.0), inertia=(5.215e-05, 0.00041205, 0.0003669, 6.87e-06, 0.0, 0.0),
         joint=None,
         collision=()),
    Link('right-shin', parent='right-knee', pos_m=(0.06068, 0.04741, 0.0), xyaxes=None,
         mass_kg=0.577, com_m=(0.18338, 0.001169, -0.0002123), inertia=(0.00035939, 0.014728, 0.014707, -0.00020981, -2.266e-05, 1.2e-07),
         joint=Joint('right-shin', 'hinge', range_deg=(-20.0, 20.0), ref_deg=0.0, damping=0.1, armature=0.0, stiffness=1500.0),
         collision=(Capsule((0.0, 0.0, 0.0, 0.43476, 0.02, 0.0), 0.04, 'right'),)),
    Link('right-tarsus', parent='right-shin', pos_m=(0.43476, 0.02, 0.0), xyaxes=(0.52992, 0.84805, 0.0, -0.84805, 0.52992, 0.0),
         mass_kg=0.782, com_m=(0.11046, -0.03058, 0.00131), inertia=(0.00039238, 0.013595, 0.013674, 0.00023651, 4.987e-05, 4.82e-06),
         joint=Joint('right-tarsus', 'hinge', range_deg=(50.0, 170.0), ref_deg=58.0, damping=0.1, armature=0.0, stiffness=0.0),
         collision=(Capsule((-0.01269, -0.03059, -0.00092, 0.408, -0.04, 0.0), 0.04, 'right'),)),
    Link('right-heel-spring', parent='right-tarsus', pos_m=(-0.01269, -0.03059, -0.00092),
         xyaxes=(-0.91211, 0.40829, -0.036948, -0.40992, -0.90952, 0.068841),
         mass_kg=0.126, com_m=(0.081, 0.0022, 0.0), inertia=(2.959e-05, 0.00022231, 0.0002007, 7.15e-06, 6e-07, -1e-07),
         joint=Joint('right-heel-spring', 'hinge', range_deg=None, ref_deg=0.0, damping=0.0, armature=0.0, stiffness=1250.0),
         collision=()),
    Link('right-foot-crank', parent='right-tarsus', pos_m=(0.058, -0.034, -0.02275), xyaxes=None,
         mass_kg=0.1261, com_m=(0.00493, 2e-05, 0.00215), inertia=(2.6941e-05, 4.9621e-05, 6.3362e-05, -2.1e-09, 3.9623e-06, 1.09e-08),
         joint=Joint('right-foot-crank', 'hinge', range_deg=(-140.0, -30.0), ref_deg=0.0, damping=1.0, armature=0.0, stiffness=0.0),
         collision=()),
    Link('right-plantar-rod', parent='right-foot-crank', pos_m=(0.055, 0.0, 0.00791), xyaxes=None,
         mass_kg=0.1186, com_m=(0.17792, 0.0, 0.0), inertia=(2.779e-06, 0.001774, 0.001775, -2.34e-08, 8.1e-09, 0.0),
         joint=Joint('right-plantar-rod', 'hinge', range_deg=None, ref_deg=0.0, damping=0.0, armature=0.0, stiffness=0.0),
         collision=()),
    Link('right-foot', parent='right-tarsus', pos_m=(0.408, -0.04, 0.0), xyaxes=None,
         mass_kg=0.1498, com_m=(0.00474, 0.02748, 0.00014), inertia=(0.00017388, 0.00016793, 0.00033261, 0.00011814, -1.36e-06, 4e-07),
         joint=Joint('right-foot', 'hinge', range_deg=(-140.0, -30.0), ref_deg=0.0, damping=1.0, armature=0.01225, stiffness=0.0),
         collision=(Capsule((-0.052821, 0.092622, 0.0, 0.069746, -0.010224, 0.0), 0.02, 'right'),)),
)

MOTORS = (
    Motor("left-hip-roll", 25.0, 4.5, 2900.0),
    Motor("left-hip-yaw", 25.0, 4.5, 2900.0),
    Motor("left-hip-pitch", 16.0, 12.2, 1300.0),
    Motor("left-knee", 16.0, 12.2, 1300.0),
    Motor("left-foot", 50.0, 0.9, 5500.0),
    Motor("right-hip-roll", 25.0, 4.5, 2900.0),
    Motor("right-hip-yaw", 25.0, 4.5, 2900.0),
    Motor("right-hip-pitch", 16.0, 12.2, 1300.0),
    Motor("right-knee", 16.0, 12.2, 1300.0),
    Motor("right-foot", 50.0, 0.9, 5500.0),
)

CLOSED_LOOPS = (
    ClosedLoop("left-plantar-rod-eq", "left-plantar-rod", "left-foot", (0.35012, 0.0, 0.0)),
    ClosedLoop("left-achilles-rod-eq", "left-achilles-rod", "left-heel-spring", (0.5012, 0.0, 0.0)),
    ClosedLoop("right-plantar-rod-eq", "right-plantar-rod", "right-foot", (0.35012, 0.0, 0.0)),
    ClosedLoop("right-achilles-rod-eq", "right-achilles-rod", "right-heel-spring", (0.5012, 0.0, 0.0)),
)

# Contact and constraint softness of the published model: solref (time constant s, damping ratio).
CONTACT_SOLREF = (0.005, 1.0)
EQUALITY_SOLREF = (0.005, 1.0)
FLOOR_FRICTION = (1.0, 0.005, 0.0001)  # MuJoCo's defaults, as in the published model
