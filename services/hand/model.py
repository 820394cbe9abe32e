"""The InMoov-style hand as data: every physical and protocol parameter, and the URDF built from it.

pybullet_data ships no hand, so the hand is generated here from `HandParams`. Keeping every
number in one dataclass means a calibration change is one edit and the docs can quote it.

Geometry (palm down, looking from above): four fingers fan out from the front edge of the palm
and the thumb sits opposite on the back edge, all five flexing radially towards the palm's
centre line, so a palm-down claw closes on an object under the palm from all sides. Each finger
has three phalanges on three revolute joints driven by ONE servo (InMoov tendon coupling). The
sixth servo is the wrist rotation (InMoov's real sixth servo, in the forearm), a revolute joint
about the vertical forearm axis above the palm. Above the wrist, two prismatic joints stand in for
the arm: `lift` (z) for the lift test and `shake` (x) for the shake.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.ranges import FINGERS

# Link names, in the order the URDF writes them; sim.py finds joint indices by these names.
ARM_JOINTS = ("lift", "shake", "wrist")
PHALANGES = ("proximal", "middle", "distal")


def _per_finger(thumb: float, finger: float) -> tuple[float, ...]:
    return (thumb,) + (finger,) * 4


@dataclass(frozen=True)
class HandParams:
    """Every parameter of the simulated hand and of the grasp trial, SI units unless named."""

    # --- simulation
    timestep_s: float = 1.0 / 240.0
    solver_iterations: int = 30
    gravity: float = -9.81

    # --- palm (a plate; the wrist joint sits on its top face)
    palm_size_m: tuple[float, float, float] = (0.11, 0.10, 0.02)
    palm_mass_kg: float = 0.2
    # Finger bases sit on a circle of this radius around the palm's vertical axis ...
    finger_base_radius_m: float = 0.045
    # ... at these azimuths (deg, +x forward; FINGERS order): thumb behind, fingers fanned in front.
    finger_azimuth_deg: tuple[float, ...] = (180.0, 27.0, 9.0, -9.0, -27.0)
    # Open (0 deg) fingers point outwards and this far below horizontal: a relaxed open claw.
    mount_pitch_deg: float = 50.0

    # --- phalanges (proximal, middle, distal) per finger, FINGERS order
    phalanx_length_m: tuple[tuple[float, float, float], ...] = (
        (0.040, 0.025, 0.022),  # thumb
        (0.040, 0.025, 0.022),  # index
        (0.040, 0.025, 0.022),  # middle
        (0.040, 0.025, 0.022),  # ring
        (0.040, 0.025, 0.022),  # little
    )
    phalanx_radius_m: tuple[float, ...] = _per_finger(0.008, 0.007)
    # Light printed phalanges; the minimum inertia keeps the explicit servo PD stable at 240 Hz.
    phalanx_mass_kg: float = 0.004
    # (per finger: the thumb's 5x stiffer servo needs 2x the inertia to keep the same margin)
    phalanx_min_inertia: tuple[float, ...] = _per_finger(1.2e-4, 6.0e-5)
    joint_limit_deg: tuple[float, float] = (-5.0, 100.0)
    # Joint angle = servo flex * ratio (the tendon). All 1: the flex reading is the joint mean.
    coupling_ratio: tuple[float, float, float] = (1.0, 1.0, 1.0)

    # --- compliant (series-elastic) servo, per finger, torques per coupled joint
    servo_stiffness_nm_per_rad: tuple[float, ...] = _per_finger(0.6, 0.12)
    servo_damping_nms_per_rad: tuple[float, ...] = _per_finger(0.0085, 0.0035)
    # The proximal joint swings the whole finger (about 3x the distal's inertia): more damping
    # there keeps every joint near critical damping. Scales proximal, middle, distal.
    servo_damping_scale: tuple[float, float, float] = (1.7, 1.4, 1.0)
    servo_torque_max_nm: tuple[float, ...] = _per_finger(1.2, 0.3)
    gravity_compensation: bool = True  # servo holds the phalanges' weight (integral action)
    servo_speed_deg_s: float = 240.0  # how fast the position target slews to the command
    # A force limit below this means "stop at first touch" (a 0 N limit would never move).
    force_floor_n: float = 0.1
    wrist_force_nm: float = 5.0
    wrist_range_deg: tuple[float, float] = (-90.0, 90.0)

    # --- contact
    hand_friction: float = 1.0
    table_friction: float = 0.6
    rolling_friction: float = 1e-4
    spinning_friction: float = 1e-3

    # --- sensors
    fsr_window_steps: int = 8  # an FSR reading is the mean of the last this-many steps
    fsr_saturation_n: float = 50.0  # a contact's force reads at most this (FSRs saturate)
    stall_error_deg: float = 3.0  # servo "pushing": target this far ahead of the reading
    stall_speed_deg_s: float = 10.0  # ... and "not moving": reading slower than this

    # --- the grasp trial protocol (DESIGN section 4)
    approach_clearance_m: float = 0.045  # palm underside above the object's top when placed
    min_palm_height_m: float = 0.092  # ... but never so low that open fingertips touch the table
    yaw_jitter_deg: float = 15.0  # placement yaw jitter (uniform +-) whenever jitter_m > 0
    close_s: float = 0.55
    settle_s: float = 0.15
    read_window_steps: int = 24
    lift_height_m: float = 0.08
    lift_s: float = 0.35
    hold_s: float = 1.0  # held still after the lift: a grip that slowly slides lets go here
    # The disturbance (as DexGraspNet shakes its grasps): a sideways shake, peak acceleration
    # A (2 pi f)^2 = 0.97 g, then a vertical one, 0.8 g on top of gravity, which throws off an
    # object that only rests on the fingers.
    shake_amplitude_m: float = 0.015
    shake_hz: float = 4.0
    shake_cycles: float = 1.5
    vertical_shake_amplitude_m: float = 0.008
    vertical_shake_hz: float = 5.0
    vertical_shake_cycles: float = 1.5
    settle_after_shake_s: float = 0.10
    arm_force_n: float = 200.0  # the arm (lift, shake) is a stiff position servo
    arm_position_gain: float = 0.3
    # Success: the object rose at least this fraction of the lift, still touches the hand, and
    # moved less than max_slip_m relative to the palm over the shake.
    success_lift_fraction: float = 0.8
    max_slip_m: float = 0.015
    # A trial (not a live lift) stops once the object lies on the table this far below the
    # lowest part of the hand (more than the vertical shake brings it down), checked every
    # drop_check_steps: nothing left in the trial can touch it again, so its outcome is known.
    drop_gap_m: float = 0.02
    drop_check_steps: int = 12

    def steps(self, seconds: float) -> int:
        """Whole simulation steps covering `seconds`."""
        return max(1, round(seconds / self.timestep_s))

    @property
    def palm_bottom_offset_m(self) -> float:
        """Palm underside below the wrist frame (the palm link origin is its top face)."""
        return self.palm_size_m[2]


def _inertia(mass: float, dims: tuple[float, float, float], floor: float) -> str:
    x, y, z = dims
    ixx = max(mass * (y * y + z * z) / 12.0, floor)
    iyy = max(mass * (x * x + z * z) / 12.0, floor)
    izz = max(mass * (x * x + y * y) / 12.0, floor)
    return f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>'


def _link(
    name: str,
    mass: float,
    inertia: str,
    geometry: str = "",
    origin: str = "",
    com: str = "0 0 0",
    rgba: str = "0.85 0.85 0.8 1",
) -> str:
    shape = ""
    if geometry:
        shape = (
            f"<visual><origin {origin}/><geometry>{geometry}</geometry>"
            f'<material name="m_{name}"><color rgba="{rgba}"/></material></visual>'
            f"<collision><origin {origin}/><geometry>{geometry}</geometry></collision>"
        )
    return (
        f'<link name="{name}"><inertial><origin xyz="{com}"/><mass value="{mass:.6g}"/>'
        f"{inertia}</inertial>{shape}</link>"
    )


def _joint(
    name: str,
    kind: str,
    parent: str,
    child: str,
    xyz: str,
    rpy: str,
    axis: str,
    lower: float,
    upper: float,
    effort: float = 100.0,
    velocity: float = 50.0,
) -> str:
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
        f'<limit lower="{lower:.6g}" upper="{upper:.6g}" effort="{effort}" velocity="{velocity}"/>'
        f"</joint>"
    )


def hand_urdf(params: HandParams) -> str:
    """The hand as URDF text: mount -> lift (z) -> shake (x) -> wrist (z) -> palm -> 5x3 phalanges.

    The world frame of the mount is the table point under the palm centre; `lift` is the height
    of the wrist frame above the table.
    """
    hp = params
    tiny = _inertia(0.05, (0.02, 0.02, 0.02), 1e-5)
    parts = ['<?xml version="1.0"?>', '<robot name="coda_inmoov_hand">']
    parts.append(_link("mount", 0.0, tiny))
    parts.append(_link("carriage", 0.05, tiny))
    parts.append(_link("slider", 0.05, tiny))
    px, py, pz = hp.palm_size_m
    palm_geom = f'<box size="{px} {py} {pz}"/>'
    parts.append(
        _link(
            "palm",
            hp.palm_mass_kg,
            _inertia(hp.palm_mass_kg, hp.palm_size_m, 1e-5),
            palm_geom,
            f'xyz="0 0 {-pz / 2}"',
            com=f"0 0 {-pz / 2}",
            rgba="0.75 0.75 0.72 1",
        )
    )
    parts.append(
        _joint(
            "lift",
            "prismatic",
            "mount",
            "carriage",
            "0 0 0",
            "0 0 0",
            "0 0 1",
            0.0,
            2.0,
            effort=hp.arm_force_n,
        )
    )
    parts.append(
        _joint(
            "shake",
            "prismatic",
            "carriage",
            "slider",
            "0 0 0",
            "0 0 0",
            "1 0 0",
            -0.2,
            0.2,
            effort=hp.arm_force_n,
        )
    )
    lo, hi = (math.radians(a) for a in hp.wrist_range_deg)
    parts.append(
        _joint(
            "wrist",
            "revolute",
            "slider",
            "palm",
            "0 0 0",
            "0 0 0",
            "0 0 1",
            lo,
            hi,
            effort=hp.wrist_force_nm,
        )
    )
    jlo, jhi = (math.radians(a) for a in hp.joint_limit_deg)
    pitch = math.radians(hp.mount_pitch_deg)
    for f, finger in enumerate(FINGERS):
        az = math.radians(hp.finger_azimuth_deg[f])
        r = hp.phalanx_radius_m[f]
        bx = hp.finger_base_radius_m * math.cos(az)
        by = hp.finger_base_radius_m * math.sin(az)
        parent = "palm"
        xyz = f"{bx:.6g} {by:.6g} {-pz:.6g}"
        rpy = f"0 {pitch:.6g} {az:.6g}"
        for k, phalanx in enumerate(PHALANGES):
            length = hp.phalanx_length_m[f][k]
            name = f"{finger}_{phalanx}"
            geom = f'<capsule radius="{r}" length="{length}"/>'
            origin = f'xyz="{length / 2:.6g} 0 0" rpy="0 {math.pi / 2:.6g} 0"'
            inertia = _inertia(
                hp.phalanx_mass_kg, (length, 2 * r, 2 * r), hp.phalanx_min_inertia[f]
            )
            rgba = "0.95 0.55 0.2 1" if phalanx == "distal" else "0.9 0.9 0.85 1"
            parts.append(
                _link(
                    name,
                    hp.phalanx_mass_kg,
                    inertia,
                    geom,
                    origin,
                    com=f"{length / 2:.6g} 0 0",
                    rgba=rgba,
                )
            )
            parts.append(
                _joint(name, "revolute", parent, name, xyz, rpy, "0 1 0", jlo, jhi, effort=10.0)
            )
            parent, xyz, rpy = name, f"{length:.6g} 0 0", "0 0 0"
    parts.append("</robot>")
    return "\n".join(parts)


def finger_joint_names() -> list[list[str]]:
    """Joint names per finger, FINGERS order, proximal to distal."""
    return [[f"{finger}_{ph}" for ph in PHALANGES] for finger in FINGERS]


def as_array(values, shape: tuple[int, ...]) -> np.ndarray:
    """A float array of the given shape (broadcasting scalars), for per-finger parameters."""
    return np.broadcast_to(np.asarray(values, dtype=float), shape).copy()
