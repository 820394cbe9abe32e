"""The simulated InMoov hand: compliant servos, flex and FSR sensors, and THE grasp trial.

One `HandSim` owns one pybullet DIRECT client, so several simulators can live in one process or
in several processes. Every pybullet call passes `physicsClientId`.

Servo model: plain POSITION_CONTROL pins the contact force at the motor limit the moment a finger
touches, so forces carry no information about the posture. Each coupled joint is instead driven
by an explicit series-elastic PD torque, tau = clip(k (target - q) - d qdot + gravity, +-tau_max),
after the default velocity motors are switched off. Past contact the fingertip force then grows
smoothly with how far the command is past the contact angle, as with a compliant tendon servo.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from dataclasses import asdict, dataclass, field
from typing import Self

import numpy as np

from services.hand.quiet import import_pybullet_quietly

p = import_pybullet_quietly()

from shared.objects import ObjectSpec, ObjectSpecError  # noqa: E402
from shared.ranges import (  # noqa: E402
    ANGLE_MAX_DEG,
    ANGLE_MIN_DEG,
    DROP_PHASES,
    N_FINGERS,
    damaged,
    trial_failure,
)
from shared.schemas import PLACEMENT_JITTER_M  # noqa: E402

from .model import ARM_JOINTS, HandParams, finger_joint_names, hand_urdf  # noqa: E402
from .objects import aabb, as_spec, load_object  # noqa: E402

PARK_X_M = 5.0  # idle cached objects wait this far away, static and collision-free
PARK_SPACING_M = 1.0


@dataclass(frozen=True)
class SensorNoise:
    """Seeded gaussian sensor noise; zero by default so trials stay exactly reproducible."""

    flex_sd_deg: float = 0.0
    fsr_sd_n: float = 0.0
    seed: int = 0


@dataclass
class HandReading:
    """One sensor read: what the glove-side of the system would see from a real hand."""

    flex_deg: np.ndarray  # (5,) mean of each finger's coupled joint angles
    fsr_n: np.ndarray  # (5,) normal force on each distal phalanx, windowed mean
    palm_force_n: float
    stalled: np.ndarray  # (5,) bool: servo pushing but the finger not moving
    t_s: float


@dataclass
class TrialResult:
    """Outcome of one grasp trial (DESIGN section 4)."""

    success: bool  # held through the lift and the disturbance, not broken, no hand damage
    damage: bool
    flex_deg: np.ndarray
    fsr_n: np.ndarray
    peak_force_n: np.ndarray
    lift_m: float
    slip_m: float
    palm_force_n: float
    seed: int
    object: str
    in_hand: bool = False
    stalled: np.ndarray = field(default_factory=lambda: np.zeros(N_FINGERS, bool))
    posture: np.ndarray = field(default_factory=lambda: np.zeros((N_FINGERS, 2)))
    jitter: tuple[float, float, float] = (0.0, 0.0, 0.0)  # dx m, dy m, yaw deg
    held: bool = False  # lifted and still held after the disturbance, whatever the forces
    broken: bool = False  # some finger pressed on the object past its break force
    object_force_n: np.ndarray = field(default_factory=lambda: np.zeros(N_FINGERS))
    failure: str = ""  # why it failed, one of shared.ranges.FAILURES; "" when it succeeded

    def to_dict(self) -> dict:
        """Plain JSON-able floats, lists and bools."""
        out = {}
        for key, value in asdict(self).items():
            if isinstance(value, np.ndarray):
                value = [_plain(v) for v in value.tolist()]
            elif isinstance(value, tuple):
                value = [float(v) for v in value]
            elif isinstance(value, (np.bool_, bool)):
                value = bool(value)
            elif isinstance(value, (np.integer, int)):
                value = int(value)
            elif isinstance(value, (np.floating, float)):
                value = float(value)
            out[key] = value
        return out


def _plain(value):
    """Nested lists with NaN (no force limit) as None, for JSON."""
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


@dataclass
class _Placed:
    body: int
    state: int | None
    rest_pos: tuple
    rest_orn: tuple
    hand_z: float
    park_pos: tuple
    dynamics: list  # (mass, local inertia diagonal) per link, base first
    drop_pose: tuple  # where the settle starts, so a rebuilt state equals the first one
    refused: str = ""  # why it cannot be placed (too wide for the open hand), once found


def split_posture(posture) -> tuple[np.ndarray, np.ndarray | None]:
    """(5,2) [angle, force] or (5,) angles -> (angles, force limits or None)."""
    arr = np.asarray(posture, dtype=float)
    if arr.shape == (N_FINGERS,):
        return arr.copy(), None
    if arr.shape == (N_FINGERS, 2):
        return arr[:, 0].copy(), arr[:, 1].copy()
    raise ValueError(f"posture must have shape (5,) or (5, 2), got {arr.shape}")


# how far the open hand, at its approach height over the object as it settled and at any
# corner of the default placement jitter (5 mm, 15 deg of yaw), may reach into it: where the
# fingers start a centimetre inside, the first steps of a trial with the hand open press
# 27-43 N on it ("damage"), so no overlap is let through
MAX_START_OVERLAP_M = 0.0005


class HandSim:
    """A generated InMoov-style hand over a table, in its own pybullet DIRECT client."""

    def __init__(self, params: HandParams | None = None, noise: SensorNoise | None = None):
        self.params = hp = params or HandParams()
        self.noise = noise
        self.dt = hp.timestep_s
        self.client = p.connect(p.DIRECT)
        c = self.client
        p.setGravity(0, 0, hp.gravity, physicsClientId=c)
        p.setTimeStep(hp.timestep_s, physicsClientId=c)
        p.setPhysicsEngineParameter(
            numSolverIterations=hp.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        table_col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        table_vis = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[0.3, 0.3, 0.001],
            rgbaColor=[0.55, 0.45, 0.35, 1],
            physicsClientId=c,
        )
        self.table = p.createMultiBody(0, table_col, table_vis, physicsClientId=c)
        p.changeDynamics(self.table, -1, lateralFriction=hp.table_friction, physicsClientId=c)
        self.hand = self._load_hand()
        self._objects: dict[str, _Placed] = {}
        self.current: ObjectSpec | None = None
        self._body = -2  # the active object's body id (none yet)
        self._rng = np.random.default_rng(noise.seed if noise else 0)
        self._reset_controller()

    # ------------------------------------------------------------------ setup
    def _load_hand(self) -> int:
        hp, c = self.params, self.client
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="coda_hand_")
        try:
            with os.fdopen(fd, "w") as handle:
                handle.write(hand_urdf(hp))
            hand = p.loadURDF(
                path, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c
            )
        finally:
            os.unlink(path)
        index = {
            p.getJointInfo(hand, j, physicsClientId=c)[1].decode(): j
            for j in range(p.getNumJoints(hand, physicsClientId=c))
        }
        self._arm = [index[name] for name in ARM_JOINTS]
        self._palm = index["wrist"]  # the palm is the wrist joint's child link
        self._fingers = np.array([[index[n] for n in names] for names in finger_joint_names()])
        self._finger_joints = self._fingers.ravel().tolist()
        self._all_joints = list(range(p.getNumJoints(hand, physicsClientId=c)))
        self._hand_links = [self._palm, *self._finger_joints]  # what can touch the object
        self._zeros = [0.0] * len(self._all_joints)
        self._distal_finger = {int(link): f for f, link in enumerate(self._fingers[:, 2])}
        self._link_finger = {int(j): f for f in range(N_FINGERS) for j in self._fingers[f]}
        all_joints = list(range(p.getNumJoints(hand, physicsClientId=c)))
        p.setJointMotorControlArray(
            hand, all_joints, p.VELOCITY_CONTROL, forces=[0.0] * len(all_joints), physicsClientId=c
        )
        for link in [-1] + all_joints:
            p.changeDynamics(
                hand,
                link,
                lateralFriction=hp.hand_friction,
                linearDamping=0.0,
                angularDamping=0.0,
                jointDamping=0.0,
                physicsClientId=c,
            )
        n = N_FINGERS
        self._k = np.repeat(np.asarray(hp.servo_stiffness_nm_per_rad, float)[:, None], 3, 1)
        self._d = np.outer(hp.servo_damping_nms_per_rad, hp.servo_damping_scale)
        self._tau_max = np.repeat(np.asarray(hp.servo_torque_max_nm, float)[:, None], 3, 1)
        self._ratio = np.broadcast_to(np.asarray(hp.coupling_ratio, float), (n, 3))
        return hand

    def _reset_controller(self) -> None:
        hp = self.params
        self.t_s = 0.0
        self._cmd = np.zeros(N_FINGERS)
        self._target = np.zeros(N_FINGERS)
        self._limit = np.full(N_FINGERS, np.inf)
        self._wrist = 0.0
        self._lift = self._objects[str(self.current)].hand_z if self.current else 0.3
        self._lift_v = 0.0
        self._shake = 0.0
        self._shake_v = 0.0
        self._fsr_buf = np.zeros((hp.fsr_window_steps, N_FINGERS))
        self._fsr_mean = np.zeros(N_FINGERS)  # the window's mean, kept by _step_once
        self._arm_sent = None  # the arm's last servo targets (none since the reset)
        self._palm_buf = np.zeros(hp.fsr_window_steps)
        self._obj_buf = np.zeros((hp.fsr_window_steps, N_FINGERS))
        self._buf_i = 0
        self.peak_force_n = np.zeros(N_FINGERS)
        self.peak_object_force_n = np.zeros(N_FINGERS)
        self._read_joints()

    def close(self) -> None:
        """Disconnect the pybullet client."""
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        # at interpreter shutdown pybullet may already be gone
        with contextlib.suppress(AttributeError, TypeError, p.error):
            self.close()

    # ------------------------------------------------------------------ objects
    def _set_hand(self, lift_z: float) -> None:
        c = self.client
        p.resetJointState(self.hand, self._arm[0], lift_z, 0.0, physicsClientId=c)
        p.resetJointState(self.hand, self._arm[1], 0.0, 0.0, physicsClientId=c)
        p.resetJointState(self.hand, self._arm[2], 0.0, 0.0, physicsClientId=c)
        for j in self._finger_joints:
            p.resetJointState(self.hand, j, 0.0, 0.0, physicsClientId=c)

    def _activate(self, active: _Placed | None) -> None:
        """Make `active` the one dynamic object; park the others as static, collision-free
        (every object, when `active` is None: a refused one leaves the scene empty).

        Idle objects must not take part in the solve at all: their contacts would change the
        solver's work and so, in the last digits, every trial's result. Mass and collision
        filters are not part of a saved state, so this runs before every restore.
        """
        c = self.client
        self._body = active.body if active is not None else -2
        for placed in self._objects.values():
            on = placed is active
            for link, (mass, inertia) in enumerate(placed.dynamics, start=-1):
                p.changeDynamics(
                    placed.body,
                    link,
                    mass=mass if on else 0.0,
                    localInertiaDiagonal=inertia,
                    physicsClientId=c,
                )
                p.setCollisionFilterGroupMask(
                    placed.body, link, 1 if on else 0, -1 if on else 0, physicsClientId=c
                )
            if not on:
                p.resetBasePositionAndOrientation(
                    placed.body, placed.park_pos, placed.rest_orn, physicsClientId=c
                )
                p.resetBaseVelocity(placed.body, [0, 0, 0], [0, 0, 0], physicsClientId=c)

    def _cache(self, spec: ObjectSpec) -> _Placed:
        """Load an object once; its reset state is built lazily (new bodies void old states)."""
        key = str(spec)
        if key in self._objects:
            return self._objects[key]
        hp, c = self.params, self.client
        body = load_object(
            spec, c, rolling_friction=hp.rolling_friction, spinning_friction=hp.spinning_friction
        )
        for placed in self._objects.values():
            if placed.state is not None:
                p.removeState(placed.state, physicsClientId=c)
                placed.state = None
        lo, hi = aabb(body, c)
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
        # rest pose: AABB centred over the palm axis, bottom on the table
        centre = (lo + hi) / 2
        rest = (pos[0] - centre[0], pos[1] - centre[1], pos[2] - lo[2] + 1e-4)
        park = (PARK_X_M + PARK_SPACING_M * len(self._objects), 0.0, rest[2])
        dynamics = [
            (info[0], info[2])
            for info in (
                p.getDynamicsInfo(body, link, physicsClientId=c)
                for link in range(-1, p.getNumJoints(body, physicsClientId=c))
            )
        ]
        placed = _Placed(body, None, rest, orn, 0.0, park, dynamics, (rest, orn))
        self._objects[key] = placed
        return placed

    def _build_state(self, spec: ObjectSpec, placed: _Placed) -> None:
        """Settle the object alone under the raised hand, set the approach height, save."""
        hp, c = self.params, self.client
        self._activate(placed)
        self._set_hand(1.0)
        p.resetBasePositionAndOrientation(placed.body, *placed.drop_pose, physicsClientId=c)
        p.resetBaseVelocity(placed.body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self.current = None
        self._reset_controller()
        self._lift = 1.0
        for _ in range(hp.steps(0.3)):
            self._step_once()
        pos, orn = p.getBasePositionAndOrientation(placed.body, physicsClientId=c)
        centre, top = self._probe(placed.body)
        # re-centre the settled object under the palm axis (it may have rolled a little)
        pos = (pos[0] - centre[0], pos[1] - centre[1], pos[2])
        placed.rest_pos, placed.rest_orn = pos, orn
        p.resetBasePositionAndOrientation(placed.body, pos, orn, physicsClientId=c)
        palm_bottom = max(top + hp.approach_clearance_m, hp.min_palm_height_m)
        placed.hand_z = palm_bottom + hp.palm_bottom_offset_m
        p.resetBaseVelocity(placed.body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self._set_hand(placed.hand_z)
        placed.state = p.saveState(physicsClientId=c)
        inside = self._start_overlap(placed)
        if inside > MAX_START_OVERLAP_M:  # the physics of such trials would start broken
            raise ObjectSpecError(
                f"object spec {str(spec)!r}: too wide for the open hand, whose fingers would "
                f"start up to {1e3 * inside:.1f} mm inside it at the placements' jitter "
                "(a cube up to about 10 cm fits)"
            )
        across, span = self._narrowest(placed.body), self._open_span()
        if across > span:  # the hand sits on its top and its fingers close on nothing of it
            raise ObjectSpecError(
                f"object spec {str(spec)!r}: too wide for the open hand, {100 * across:.0f} cm "
                f"across where it is narrowest, more than the open hand's whole "
                f"{100 * span:.0f} cm span (a cube up to about 10 cm fits)"
            )

    def _narrowest(self, body: int) -> float:
        """The object's smallest horizontal extent (m), from its bounding box as settled."""
        lo, hi = aabb(body, self.client)
        return float(min(hi[0] - lo[0], hi[1] - lo[1]))

    def _open_span(self) -> float:
        """The open hand's largest horizontal extent (m), thumb tip to fingertips: an object
        wider than this in every horizontal direction cannot be taken between them."""
        boxes = [p.getAABB(self.hand, link, physicsClientId=self.client)
                 for link in self._hand_links]
        lo, hi = np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)
        return float(max(hi[0] - lo[0], hi[1] - lo[1]))

    def _start_overlap(self, placed: _Placed) -> float:
        """How far (m) the open hand reaches into the object at the worst corner of the
        default placement jitter (x, y and yaw at their bounds, and at 0); the saved state is
        restored after, so nothing of the trials changes."""
        c, j, y = self.client, PLACEMENT_JITTER_M, self.params.yaw_jitter_deg
        worst = 0.0
        for dx in (-j, 0.0, j):
            for dy in (-j, 0.0, j):
                for yaw in (-y, 0.0, y):
                    p.resetBasePositionAndOrientation(
                        placed.body, *self._pose(placed, dx, dy, yaw), physicsClientId=c
                    )
                    points = p.getClosestPoints(self.hand, placed.body, 0.0, physicsClientId=c)
                    worst = max(worst, -min((pt[8] for pt in points), default=0.0))
        p.restoreState(placed.state, physicsClientId=c)
        return worst

    def _pose(self, placed: _Placed, dx: float, dy: float, yaw: float) -> tuple:
        """The object's pose at a placement: its rest pose turned by yaw about the palm axis
        and moved by (dx, dy)."""
        spin = p.getQuaternionFromEuler([0, 0, math.radians(yaw)])
        rx, ry, rz = placed.rest_pos
        cy, sy = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        pos = (cy * rx - sy * ry + dx, sy * rx + cy * ry + dy, rz)
        return pos, p.multiplyTransforms([0, 0, 0], spin, [0, 0, 0], placed.rest_orn)[1]

    def _probe(self, body: int, n: int = 15) -> tuple[np.ndarray, float]:
        """True xy centre and top height of a body, by vertical rays (AABBs of tilted meshes
        are loose by centimetres, which would misplace the approach height)."""
        c = self.client
        lo, hi = aabb(body, c)
        xs, ys = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
        starts = [[x, y, hi[2] + 0.05] for x, y in zip(xs.ravel(), ys.ravel())]
        ends = [[x, y, lo[2] - 0.05] for x, y, _ in starts]
        hits = [h for h in p.rayTestBatch(starts, ends, physicsClientId=c) if h[0] == body]
        if not hits:
            return (lo + hi)[:2] / 2, float(hi[2])
        pts = np.array([h[3] for h in hits])
        centre = (pts[:, :2].min(axis=0) + pts[:, :2].max(axis=0)) / 2
        return centre, float(pts[:, 2].max())

    def place(
        self, obj: ObjectSpec | str, seed: int = 0, jitter_m: float = PLACEMENT_JITTER_M
    ) -> tuple:
        """Put the object on the table under the open hand, with seeded (x, y, yaw) jitter.

        Returns the jitter (dx m, dy m, yaw deg). The physics is reset by restoreState, so a
        trial costs no reload and is bit-for-bit repeatable.
        """
        spec = as_spec(obj)
        placed = self._cache(spec)
        if placed.refused:
            raise ObjectSpecError(placed.refused)
        if placed.state is None:
            try:
                self._build_state(spec, placed)
            except ObjectSpecError as exc:  # no object is left in the scene, none current
                if placed.state is not None:
                    p.removeState(placed.state, physicsClientId=self.client)
                placed.refused, placed.state = str(exc), None
                self._activate(None)
                self.current = None
                raise
        c = self.client
        self._activate(placed)
        p.restoreState(placed.state, physicsClientId=c)
        self.current = spec
        rng = np.random.default_rng(seed)
        u = rng.uniform(-1.0, 1.0, 3)
        dx, dy = (u[:2] * jitter_m) if jitter_m > 0 else (0.0, 0.0)
        yaw = float(u[2] * self.params.yaw_jitter_deg) if jitter_m > 0 else 0.0
        pos, orn = self._pose(placed, dx, dy, yaw)
        p.resetBasePositionAndOrientation(placed.body, pos, orn, physicsClientId=c)
        p.resetBaseVelocity(placed.body, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self._reset_controller()
        if self.noise is not None:
            self._rng = np.random.default_rng([self.noise.seed, seed])
        self._read_joints()
        return (float(dx), float(dy), yaw)

    @property
    def object_body(self) -> int | None:
        return self._objects[str(self.current)].body if self.current else None

    # ------------------------------------------------------------------ control
    def command(self, angles_deg, force_limit_n=None, wrist_deg: float = 0.0) -> None:
        """Set servo targets (deg, 0 open .. 90 closed) and optional per-finger FSR force limits.

        A finger's servo slews towards its angle and stops advancing while its FSR reads at or
        above its limit (a limit of 0 means "stop at first touch").
        """
        angles = np.asarray(angles_deg, dtype=float).reshape(N_FINGERS)
        self._cmd = np.clip(angles, ANGLE_MIN_DEG, ANGLE_MAX_DEG)
        if force_limit_n is None:
            self._limit = np.full(N_FINGERS, np.inf)
        else:
            limit = np.asarray(force_limit_n, dtype=float).reshape(N_FINGERS)
            self._limit = np.maximum(limit, self.params.force_floor_n)
        lo, hi = self.params.wrist_range_deg
        self._wrist = float(np.clip(wrist_deg, lo, hi))

    def _read_joints(self) -> None:
        states = p.getJointStates(self.hand, self._all_joints, physicsClientId=self.client)
        self._q_all = [s[0] for s in states]
        self._q = np.array(self._q_all)[self._fingers]
        self._qd = np.array([s[1] for s in states])[self._fingers]

    def _gravity_torque(self) -> np.ndarray:
        """(5, 3) torques holding the phalanges' own weight: the servo's integral action, so a
        finger in free air sits at its command instead of sagging on its compliant spring."""
        zeros = self._zeros
        tau = p.calculateInverseDynamics(
            self.hand, self._q_all, zeros, zeros, physicsClientId=self.client
        )
        return np.asarray(tau)[self._fingers]

    def _step_once(self) -> None:
        hp, c = self.params, self.client
        # np.add.reduce / n and minimum(maximum()) are what mean() and clip() compute, bit for
        # bit, without their Python overhead: this loop runs about 700 times per trial. The
        # FSR window's mean is the one the last step computed (the buffer has not changed).
        fsr = self._fsr_mean
        slew = hp.servo_speed_deg_s * self.dt
        move = np.minimum(np.maximum(self._cmd - self._target, -slew), slew)
        move[(move > 0) & (fsr >= self._limit)] = 0.0
        self._target += move
        goal = np.radians(self._target)[:, None] * self._ratio
        tau = self._k * (goal - self._q) - self._d * self._qd
        if hp.gravity_compensation:
            tau += self._gravity_torque()
        tau = np.minimum(np.maximum(tau, -self._tau_max), self._tau_max)
        p.setJointMotorControlArray(
            self.hand,
            self._finger_joints,
            p.TORQUE_CONTROL,
            forces=tau.ravel().tolist(),
            physicsClientId=c,
        )
        arm = (self._lift, self._shake, self._wrist, self._lift_v, self._shake_v)
        if arm != self._arm_sent:  # a position servo keeps its targets: send only a change
            p.setJointMotorControlArray(
                self.hand,
                self._arm,
                p.POSITION_CONTROL,
                targetPositions=[self._lift, self._shake, math.radians(self._wrist)],
                targetVelocities=[self._lift_v, self._shake_v, 0.0],
                forces=[hp.arm_force_n, hp.arm_force_n, hp.wrist_force_nm],
                positionGains=[hp.arm_position_gain] * 3,
                velocityGains=[1.0, 1.0, 1.0],
                physicsClientId=c,
            )
            self._arm_sent = arm
        p.stepSimulation(physicsClientId=c)
        self.t_s += self.dt
        self._read_joints()
        tip = np.zeros(N_FINGERS)
        on_object = np.zeros(N_FINGERS)
        palm = 0.0
        body, distal, link_finger = self._body, self._distal_finger, self._link_finger
        for contact in p.getContactPoints(bodyA=self.hand, physicsClientId=c):
            link, normal = contact[3], contact[9]
            force = min(normal, hp.fsr_saturation_n)
            if link == self._palm:
                palm += force
            elif link in distal:
                tip[distal[link]] += force
            if contact[2] == body and link in link_finger:
                on_object[link_finger[link]] += normal  # the object feels every phalanx
        n_win = hp.fsr_window_steps
        i = self._buf_i % n_win
        self._fsr_buf[i] = tip
        self._palm_buf[i] = palm
        self._obj_buf[i] = on_object
        self._buf_i += 1
        self._fsr_mean = np.add.reduce(self._fsr_buf, axis=0) / n_win
        np.maximum(self.peak_force_n, self._fsr_mean, out=self.peak_force_n)
        np.maximum(self.peak_object_force_n, np.add.reduce(self._obj_buf, axis=0) / n_win,
                   out=self.peak_object_force_n)

    def step(self, n: int = 1) -> None:
        """Advance the physics n steps of params.timestep_s under the servo controller."""
        for _ in range(int(n)):
            self._step_once()

    def read(self) -> HandReading:
        """Flex (deg), FSR (N, windowed), palm force, stall flags; noisy if SensorNoise is set."""
        hp = self.params
        flex = np.degrees(self._q.mean(axis=1))
        fsr = self._fsr_buf.mean(axis=0)
        speed = np.degrees(np.abs(self._qd.mean(axis=1)))
        stalled = (np.abs(self._target - flex) > hp.stall_error_deg) & (
            speed < hp.stall_speed_deg_s
        )
        if self.noise is not None:
            flex = flex + self._rng.normal(0.0, self.noise.flex_sd_deg, N_FINGERS)
            fsr = np.maximum(fsr + self._rng.normal(0.0, self.noise.fsr_sd_n, N_FINGERS), 0.0)
        return HandReading(flex, fsr, float(self._palm_buf.mean()), stalled, self.t_s)

    # ------------------------------------------------------------------ trial
    def _object_pose(self) -> tuple[np.ndarray, tuple]:
        pos, orn = p.getBasePositionAndOrientation(self.object_body, physicsClientId=self.client)
        return np.array(pos), orn

    def _palm_pose(self) -> tuple:
        """The inverse of the palm's world transform, to express positions in its frame."""
        palm = p.getLinkState(self.hand, self._palm, physicsClientId=self.client)
        return p.invertTransform(palm[4], palm[5])

    def _object_in_palm_frame(self, inv: tuple) -> np.ndarray:
        pos, _ = self._object_pose()
        return np.array(p.multiplyTransforms(inv[0], inv[1], pos, [0, 0, 0, 1])[0])

    @property
    def broken(self) -> bool:
        """Whether some finger has pressed on the object past its break force since placing."""
        limit = self.current.break_n if self.current is not None else None
        return limit is not None and bool(np.max(self.peak_object_force_n) > limit)

    def in_hand(self) -> bool:
        """Whether the object touches any part of the hand."""
        return bool(
            p.getContactPoints(bodyA=self.hand, bodyB=self.object_body, physicsClientId=self.client)
        )

    def _let_go(self) -> bool:
        """The object lies on the table below the hand's reach: no phase left can touch it.

        Its top is more than `drop_gap_m` under the lowest link of the hand (the vertical shake
        lowers the hand 8 mm) and it is not moving up, so the rest of the trial cannot change
        `held` (false), `broken`, `damage` or any peak force.
        """
        hp, c, body = self.params, self.client, self._body
        if not p.getContactPoints(bodyA=body, bodyB=self.table, physicsClientId=c):
            return False
        if p.getBaseVelocity(body, physicsClientId=c)[0][2] > 0.05:
            return False
        top = aabb(body, c)[1][2]
        low = min(
            p.getAABB(self.hand, link, physicsClientId=c)[0][2] for link in self._hand_links
        )
        return low - top > hp.drop_gap_m

    def _steps_watching(self, n: int, watch: bool) -> bool:
        """Step n times; with `watch`, stop early and return True once the object is let go."""
        every = self.params.drop_check_steps
        for i in range(n):
            self._step_once()
            if watch and (i + 1) % every == 0 and self._let_go():
                return True
        return False

    def _shake_axis(
        self, axis: str, amplitude_m: float, hz: float, cycles: float, watch: bool = False
    ) -> bool:
        """A sinusoidal shake of the arm along x (sideways) or z (vertical), from rest to rest.

        With `watch`, stops once the object is let go (the arm left where it is) -> True."""
        n = self.params.steps(cycles / hz)
        every = self.params.drop_check_steps
        w = 2 * math.pi * hz
        base = self._lift
        for i in range(n):
            t = (i + 1) * self.dt
            offset, speed = amplitude_m * math.sin(w * t), amplitude_m * w * math.cos(w * t)
            if axis == "x":
                self._shake, self._shake_v = offset, speed
            else:
                self._lift, self._lift_v = base + offset, speed
            self._step_once()
            if watch and (i + 1) % every == 0 and self._let_go():
                return True
        self._shake, self._shake_v, self._lift, self._lift_v = 0.0, 0.0, base, 0.0
        return False

    def lift_test(self, stop_once_let_go: bool = False) -> dict:
        """Lift, hold, then disturb: a sideways and a vertical shake (DESIGN section 4).

        `held`: the object rose with the hand, still touches it after the disturbance, and
        moved little in the palm. `success` also asks that nothing broke and the hand was not
        damaged, so a crushing grasp that holds is still a failure.

        `stop_once_let_go` (what `trial` asks) ends the test from the hold on once the object
        lies on the table out of the hand's reach (`_let_go`): its outcome is already what the
        full test would give, at a fraction of the steps. `lift_m` is then where the object
        lies, and `slip_m` how far it has moved in the palm's frame since the hold began.
        """
        if self.current is None:
            raise ValueError("lift: no object is placed (place one first)")
        hp = self.params
        z0 = self._object_pose()[0][2]
        base = self._lift
        n = hp.steps(hp.lift_s)
        for i in range(n):  # smooth (cosine) lift
            s = (i + 1) / n
            self._lift = base + hp.lift_height_m * 0.5 * (1 - math.cos(math.pi * s))
            self._lift_v = hp.lift_height_m * 0.5 * math.pi / hp.lift_s * math.sin(math.pi * s)
            self._step_once()
        self._lift_v = 0.0
        rose = self._object_pose()[0][2] - z0 >= hp.success_lift_fraction * hp.lift_height_m
        watch = stop_once_let_go
        if watch:
            lifted = self._palm_pose()
            at_lift = self._object_in_palm_frame(lifted)
        hold, sideways, vertical, pause = DROP_PHASES
        lost_in = None  # the first phase at whose end nothing of the hand touched the object

        def ended(phase: str, let_go: bool) -> str | None:
            nonlocal lost_in
            if lost_in is None and (let_go or not self.in_hand()):
                lost_in = phase
            return phase if let_go else None

        dropped_in = ended(hold, self._steps_watching(hp.steps(hp.hold_s), watch))
        if not dropped_in:
            rel0 = self._object_in_palm_frame(self._palm_pose())
            dropped_in = ended(sideways, self._shake_axis(
                "x", hp.shake_amplitude_m, hp.shake_hz, hp.shake_cycles, watch
            ))
        if not dropped_in and hp.vertical_shake_cycles > 0:
            dropped_in = ended(vertical, self._shake_axis(
                "z", hp.vertical_shake_amplitude_m, hp.vertical_shake_hz,
                hp.vertical_shake_cycles, watch,
            ))
        if not dropped_in:
            settle = hp.steps(hp.settle_after_shake_s)
            dropped_in = ended(pause, self._steps_watching(settle, watch))
        if dropped_in:
            slip = float(np.linalg.norm(self._object_in_palm_frame(lifted) - at_lift))
            # the first phase that ended without contact, as a lift that did not watch sees it
            return self._judge(z0, slip, touching=False, rose=rose, dropped_in=lost_in)
        slip = float(np.linalg.norm(self._object_in_palm_frame(self._palm_pose()) - rel0))
        touching = self.in_hand()
        return self._judge(z0, slip, touching, rose=rose, dropped_in=None if touching else lost_in)

    def _judge(
        self, z0: float, slip: float, touching: bool, rose: bool, dropped_in: str | None = None
    ) -> dict:
        hp = self.params
        lift = float(self._object_pose()[0][2] - z0)
        held = touching and lift >= hp.success_lift_fraction * hp.lift_height_m
        held = bool(held and slip <= hp.max_slip_m)
        broken, damage = self.broken, damaged(self.peak_force_n)
        success = held and not broken and not damage
        force = self.peak_object_force_n.tolist()
        return {
            "success": success,
            "held": held,
            "broken": broken,
            "damage": damage,
            "lift_m": lift,
            "slip_m": slip,
            "in_hand": touching,
            "object_force_n": force,
            "failure": trial_failure(success, damage, broken, force, rose, touching, dropped_in),
        }

    def grasp(self, posture) -> HandReading:
        """Close to the posture (force-limited), settle, and read the sensors over the window."""
        hp = self.params
        angles, forces = split_posture(posture)
        self.command(angles, forces)
        self.step(hp.steps(hp.close_s) + hp.steps(hp.settle_s))
        readings = []
        for _ in range(hp.read_window_steps):
            self._step_once()
            readings.append(self.read())
        return HandReading(
            np.mean([r.flex_deg for r in readings], axis=0),
            np.mean([r.fsr_n for r in readings], axis=0),
            float(np.mean([r.palm_force_n for r in readings])),
            readings[-1].stalled,
            self.t_s,
        )

    def trial(
        self, obj: ObjectSpec | str, posture, seed: int = 0, jitter_m: float = PLACEMENT_JITTER_M
    ) -> TrialResult:
        """THE grasp trial: place with jitter, close, settle, read, lift, hold+shake, report."""
        spec = as_spec(obj)
        angles, forces = split_posture(posture)
        jitter = self.place(spec, seed=seed, jitter_m=jitter_m)
        reading = self.grasp(posture)
        outcome = self.lift_test(stop_once_let_go=True)
        peak = self.peak_force_n.copy()
        full = np.column_stack(
            [
                np.clip(angles, ANGLE_MIN_DEG, ANGLE_MAX_DEG),
                np.full(N_FINGERS, np.nan) if forces is None else forces,
            ]
        )
        return TrialResult(
            success=outcome["success"],
            damage=outcome["damage"],
            flex_deg=reading.flex_deg,
            fsr_n=reading.fsr_n,
            peak_force_n=peak,
            lift_m=outcome["lift_m"],
            slip_m=outcome["slip_m"],
            palm_force_n=reading.palm_force_n,
            seed=int(seed),
            object=str(spec),
            in_hand=outcome["in_hand"],
            stalled=reading.stalled,
            posture=full,
            jitter=jitter,
            held=outcome["held"],
            broken=outcome["broken"],
            object_force_n=self.peak_object_force_n.copy(),
            failure=outcome["failure"],
        )

    def trials(
        self, obj: ObjectSpec | str, postures, seeds=0, jitter_m: float = PLACEMENT_JITTER_M
    ) -> list[TrialResult]:
        """A batch of trials on one object: postures (N,5,2) or (N,5); seeds int or (N,)."""
        batch = np.asarray(postures, dtype=float)
        if batch.ndim == 2:
            batch = batch[None]
        seed_list = np.broadcast_to(np.asarray(seeds, dtype=np.int64), (len(batch),))
        return [
            self.trial(obj, posture, int(seed), jitter_m) for posture, seed in zip(batch, seed_list)
        ]
