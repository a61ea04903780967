"""A skid-steer four-wheel robot of Summit-XL class, built from primitive shapes.

Footprint about 0.70 × 0.60 m (wheels included). The four wheels are revolute joints under
velocity control; a body command (v, ω) becomes left/right wheel speeds through the
skid-steer model with an effective track width ``track * icr_factor``. To turn, the
wheels of a skid-steer base must slide sideways; that slip comes from PyBullet's contact
friction (anisotropic: less along the axle, as for rubber tyres) and makes the open-loop
mapping turn too little, so — as on the real base — a PI loop on the measured body
velocity corrects it. Wheels collide as spheres (Bullet's cylinder-plane contact jitters)
and the world disables cone friction (with it, sliding contacts stick for seconds; see
:func:`configure_physics`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.bullet import p
from envs.specs import RobotConfig


@dataclass
class RobotState:
    """Planar pose and body-frame velocity, read once per control step."""

    x: float
    y: float
    yaw: float
    v: float
    omega: float
    z: float = 0.0
    # Body-frame sideways velocity (m/s, left positive): a skid-steer base slides in a fast turn,
    # and the shield's sweep starts from the motion the robot really has.
    v_lat: float = 0.0


#: Time constant (s) with which the PI integral decays while the error is outside its band.
INTEGRAL_LEAK_S = 0.5


def _clip(x: float, limit: float) -> float:
    """``x`` clipped to [-limit, limit] — np.clip's value for a float, at a twentieth of its cost
    (the controller runs 240 times a second; np.clip on scalars was 5 % of an env step)."""
    return -limit if x < -limit else limit if x > limit else float(x)


def configure_physics(client: int, physics_hz: int = 240) -> None:
    """Gravity, time step and the friction model the robot was tuned for."""
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    p.setTimeStep(1.0 / physics_hz, physicsClientId=client)
    p.setPhysicsEngineParameter(enableConeFriction=0, physicsClientId=client)


class Robot:
    """The robot body in one PyBullet client. Every call passes ``physicsClientId``."""

    def __init__(
        self, client: int, config: RobotConfig | None = None, pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ):
        self.client = client
        self.config = config or RobotConfig()
        self.body = self._build(pose)
        self.wheel_joints = [0, 1, 2, 3]  # front-left, rear-left, front-right, rear-right
        self._target = (0.0, 0.0)
        self._integral = [0.0, 0.0]

    def _build(self, pose: tuple[float, float, float]) -> int:
        c, cid = self.config, self.client
        lx, ly, lz = c.chassis_size
        chassis_z = c.chassis_clearance + lz / 2
        base_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[lx / 2, ly / 2, lz / 2], physicsClientId=cid)
        base_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[lx / 2, ly / 2, lz / 2], rgbaColor=[0.85, 0.45, 0.1, 1], physicsClientId=cid
        )
        wheel_col = p.createCollisionShape(p.GEOM_SPHERE, radius=c.wheel_radius, physicsClientId=cid)
        wheel_vis = p.createVisualShape(
            p.GEOM_CYLINDER,
            radius=c.wheel_radius,
            length=c.wheel_width,
            rgbaColor=[0.1, 0.1, 0.1, 1],
            physicsClientId=cid,
        )
        mast_h = c.mast_height - (c.chassis_clearance + lz)
        mast_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.04, 0.06, mast_h / 2], physicsClientId=cid)
        mast_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[0.04, 0.06, mast_h / 2], rgbaColor=[0.2, 0.2, 0.2, 1], physicsClientId=cid
        )
        wx, wy = c.wheel_base / 2, c.track / 2
        wz = c.wheel_radius - chassis_z  # wheel centres relative to the chassis centre
        wheel_pos = [[wx, wy, wz], [-wx, wy, wz], [wx, -wy, wz], [-wx, -wy, wz]]
        # Cylinders are along local z; rotate them so the axle is the body y axis.
        axle = p.getQuaternionFromEuler([math.pi / 2, 0, 0])
        n = 4
        body = p.createMultiBody(
            baseMass=c.chassis_mass,
            baseCollisionShapeIndex=base_col,
            baseVisualShapeIndex=base_vis,
            basePosition=[pose[0], pose[1], chassis_z + 0.002],
            baseOrientation=p.getQuaternionFromEuler([0, 0, pose[2]]),
            linkMasses=[c.wheel_mass] * n + [0.5],
            linkCollisionShapeIndices=[wheel_col] * n + [mast_col],
            linkVisualShapeIndices=[wheel_vis] * n + [mast_vis],
            linkPositions=wheel_pos + [[lx / 2 - 0.06, 0, lz / 2 + mast_h / 2]],
            linkOrientations=[axle] * n + [[0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0]] * (n + 1),
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * (n + 1),
            linkParentIndices=[0] * (n + 1),
            linkJointTypes=[p.JOINT_REVOLUTE] * n + [p.JOINT_FIXED],
            linkJointAxis=[[0, 0, 1]] * n + [[0, 0, 1]],  # the rotated cylinder's axis
            physicsClientId=cid,
        )
        for j in range(n):
            p.changeDynamics(
                body,
                j,
                lateralFriction=c.wheel_friction,
                rollingFriction=0.0,
                spinningFriction=0.0,
                anisotropicFriction=[1.0, 1.0, c.lateral_friction_scale],
                physicsClientId=cid,
            )
            p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, targetVelocity=0, force=0, physicsClientId=cid)
        return body

    def reset_pose(self, x: float, y: float, yaw: float) -> None:
        """Teleport to (x, y, yaw) at rest."""
        c = self.config
        z = c.chassis_clearance + c.chassis_size[2] / 2 + 0.002
        p.resetBasePositionAndOrientation(
            self.body, [x, y, z], p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=self.client
        )
        p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        for j in self.wheel_joints:
            p.resetJointState(self.body, j, 0.0, 0.0, physicsClientId=self.client)
        self.command(0.0, 0.0)
        self._integral = [0.0, 0.0]  # the PI state lives across commands, not across resets

    def clip_command(self, v: float, omega: float) -> tuple[float, float]:
        """Clip (v, ω) to the configured limits."""
        c = self.config
        return (float(np.clip(v, -c.max_linear, c.max_linear)), float(np.clip(omega, -c.max_angular, c.max_angular)))

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """Left and right wheel angular speeds (rad/s) for body command (v, ω)."""
        c = self.config
        half_track = 0.5 * c.track * c.icr_factor
        return ((v - omega * half_track) / c.wheel_radius, (v + omega * half_track) / c.wheel_radius)

    def command(self, v: float, omega: float) -> tuple[float, float]:
        """Set the body velocity target (clipped to limits); returns the clipped command.

        The wheels follow it through :meth:`update`, called every physics step.
        """
        self._target = self.clip_command(v, omega)
        return self._target

    def update(self, dt: float) -> None:
        """One step of the base controller: feed-forward wheel speeds plus PI on (v, ω).

        A real skid-steer base closes the loop with wheel odometry and a gyro, because
        lateral slip makes the open-loop mapping turn too little; this does the same with
        the body's measured velocity.
        """
        c = self.config
        v_ref, w_ref = self._target
        lin, ang = p.getBaseVelocity(self.body, physicsClientId=self.client)
        _, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        yaw = p.getEulerFromQuaternion(orn)[2]
        v_meas = lin[0] * math.cos(yaw) + lin[1] * math.sin(yaw)
        err_v, err_w = v_ref - v_meas, w_ref - ang[2]
        # Anti-windup. The integral is there to cancel the steady slip, so it accumulates only
        # near the set point (conditional integration: integrating through an acceleration
        # transient, or while a bumper holds the robot still, wound it up and the base overshot
        # its limit — 1.15 m/s from rest, 1.4-1.7 m/s after breaking free of a box), and not
        # while the forward command is held at the speed limit and the error pushes further
        # into it (clamping). Away from the set point it leaks (time constant
        # INTEGRAL_LEAK_S) instead of holding: a held integral larger than the band's worth
        # would keep the error outside the band for good, and the base would not stop.
        i_v, i_w = self._integral
        leak = dt / INTEGRAL_LEAK_S
        if abs(err_v) < c.integral_band_linear:
            trial = _clip(i_v + err_v * dt, 0.5)
            free = v_ref + c.kp_linear * err_v + c.ki_linear * trial
            if abs(free) <= c.max_linear or (free > 0) != (err_v > 0):
                i_v = trial
        else:
            i_v -= i_v * leak
        if abs(err_w) < c.integral_band_angular:
            i_w = _clip(i_w + err_w * dt, 1.0)
        else:
            i_w -= i_w * leak
        self._integral = [i_v, i_w]
        v_cmd = v_ref + c.kp_linear * err_v + c.ki_linear * i_v
        w_cmd = w_ref + c.kp_angular * err_w + c.ki_angular * i_w
        # Never ask for a forward speed above the limit (the body then cannot exceed it but by
        # the wheels' slip). Turning is not clipped: a skid-steer base needs wheel speeds past
        # the open-loop ones to turn at the commanded rate, and the yaw loop settles at it.
        v_cmd = _clip(v_cmd, c.max_linear)
        wl, wr = self.wheel_speeds(v_cmd, w_cmd)
        limit = c.max_wheel_speed
        wl, wr = _clip(wl, limit), _clip(wr, limit)
        # The wheel cylinders' axis points along body -y after the rotation, so a positive
        # joint speed rolls the wheel backwards; negate to drive forwards.
        p.setJointMotorControlArray(
            self.body,
            self.wheel_joints,
            p.VELOCITY_CONTROL,
            targetVelocities=[-wl, -wl, -wr, -wr],
            forces=[c.max_wheel_torque] * 4,
            physicsClientId=self.client,
        )

    def state(self) -> RobotState:
        """Current planar pose and body-frame velocity (v, ω and the sideways slide)."""
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        lin, ang = p.getBaseVelocity(self.body, physicsClientId=self.client)
        yaw = p.getEulerFromQuaternion(orn)[2]
        c, s = math.cos(yaw), math.sin(yaw)
        v, v_lat = lin[0] * c + lin[1] * s, -lin[0] * s + lin[1] * c
        return RobotState(pos[0], pos[1], yaw, v, ang[2], z=pos[2], v_lat=v_lat)

    def contacts(self, floor_bodies: set[int]) -> list[tuple[int, int]]:
        """(body, link) pairs the robot touches, excluding floor bodies."""
        pts = p.getContactPoints(bodyA=self.body, physicsClientId=self.client)
        return sorted({(pt[2], pt[4]) for pt in pts if pt[2] not in floor_bodies})

    def contact_points(self, floor_bodies: set[int]) -> list[tuple[int, int, float, float]]:
        """(body, link, x, y) of each point where the robot touches something now (world frame,
        on the other body's surface; floor bodies excluded)."""
        pts = p.getContactPoints(bodyA=self.body, physicsClientId=self.client)
        return [(pt[2], pt[4], float(pt[6][0]), float(pt[6][1])) for pt in pts if pt[2] not in floor_bodies]
