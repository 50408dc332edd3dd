"""A Panda-like 7-DoF arm with a parallel-jaw gripper, built from primitives, and its controller.

Kinematics follow the Franka Panda (MuJoCo Menagerie's joint frames and limits); links are
visual-only capsules, only the hand and the finger pads collide. The arm is gravity-compensated
(`gravcomp`) and driven by stiff joint position servos.

Control choice: damped-least-squares differential IK on `mj_jacSite` (one 6x7 solve per control
step, with a null-space pull towards the home posture). It is a few lines of numpy, needs no extra
dependency in the hot loop and runs in microseconds; `mink` would add a QP solve per step for joint
limits we already clip. As in robosuite's OSC_POSE, each action is a delta from the *measured* pose,
so a blocked arm cannot wind up (a carried load sags slightly when commanded to stay still, which a
closed-loop policy corrects).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_left", "finger_right")
FINGER_OPEN = 0.045  # metres per finger: 9 cm between the pads when open
HOME_QPOS = np.array([0.0, -0.35, 0.0, -2.45, 0.0, 2.1, 0.785])
GRIP_SITE = "grip_site"

_LIMITS = [
    (-2.8973, 2.8973),
    (-1.7628, 1.7628),
    (-2.8973, 2.8973),
    (-3.0718, -0.0698),
    (-2.8973, 2.8973),
    (-0.0175, 3.7525),
    (-2.8973, 2.8973),
]


def _link(i: int, pos: str, quat: str, geoms: str, inner: str) -> str:
    lo, hi = _LIMITS[i - 1]
    return (
        f'<body name="link{i}" pos="{pos}" quat="{quat}" gravcomp="1">'
        f'<inertial pos="0 0 0" mass="{max(3.5 - 0.4 * i, 0.6):.2f}" diaginertia="0.02 0.02 0.02"/>'
        f'<joint name="joint{i}" range="{lo} {hi}" class="arm"/>{geoms}{inner}</body>'
    )


def _cap(fromto: str, r: float = 0.055, rgba: str = "0.92 0.92 0.92 1") -> str:
    return f'<geom type="capsule" fromto="{fromto}" size="{r}" rgba="{rgba}" class="visual"/>'


def _finger(side: str, quat: str) -> str:
    return (
        f'<body name="{side}_finger" pos="0 0 0.0584" quat="{quat}" gravcomp="1">'
        '<inertial pos="0 0.01 0.03" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>'
        f'<joint name="finger_{side}" type="slide" axis="0 1 0" range="0 {FINGER_OPEN}" class="finger"/>'
        '<geom type="box" size="0.008 0.006 0.012" pos="0 0.012 0.006" rgba="0.25 0.25 0.25 1" '
        'class="visual"/>'
        f'<geom name="{side}_pad" type="box" size="0.018 0.006 0.02" pos="0 0.007 0.03" '
        'rgba="0.15 0.15 0.15 1" class="pad"/></body>'
    )


def robot_xml(base_pos: tuple[float, float, float]) -> tuple[str, str, str]:
    """MJCF fragments (defaults, worldbody, actuators) for the arm mounted at `base_pos`."""
    defaults = """
    <default class="arm"><joint damping="40" armature="0.2"/></default>
    <default class="finger"><joint damping="5" armature="0.01"/></default>
    <default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>
    <default class="pad"><geom contype="2" conaffinity="1" condim="4" friction="1.5 0.02 0.002"
      solref="0.004 1" solimp="0.95 0.99 0.001" group="1"/></default>"""
    grey = "0.2 0.2 0.22 1"
    hand = (
        '<body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834" gravcomp="1">'
        '<inertial pos="0 0 0.03" mass="0.7" diaginertia="0.002 0.002 0.002"/>'
        '<geom name="hand_box" type="box" size="0.02 0.09 0.022" pos="0 0 0.03" rgba="0.92 0.92 0.92 1" '
        'contype="2" conaffinity="1" group="1"/>'
        f'<site name="{GRIP_SITE}" pos="0 0 0.0884" size="0.005" rgba="1 0 0 0" group="4"/>'
        '<camera name="wrist" pos="0.07 0 0.01" xyaxes="0 -1 0 -0.866 0 -0.5" fovy="75"/>'
        f"{_finger('left', '1 0 0 0')}{_finger('right', '0 0 0 1')}</body>"
    )
    chain = _link(7, "0.088 0 0", "1 1 0 0", _cap("0 0 -0.02 0 0 0.08", 0.045, grey), hand)
    chain = _link(6, "0 0 0", "1 1 0 0", _cap("0 0 -0.03 0.088 0 0", 0.05), chain)
    chain = _link(5, "-0.0825 0.384 0", "1 -1 0 0", _cap("0 0 -0.25 0 0 0", 0.05), chain)
    chain = _link(4, "0.0825 0 0", "1 1 0 0", _cap("0 0 0 -0.0825 0.1 0", 0.05, grey), chain)
    chain = _link(3, "0 -0.316 0", "1 1 0 0", _cap("0 0 -0.1 0.0825 0 0", 0.055), chain)
    chain = _link(2, "0 0 0", "1 -1 0 0", _cap("0 0 0 0 -0.25 0", 0.06, grey), chain)
    chain = _link(1, "0 0 0.333", "1 0 0 0", _cap("0 0 -0.19 0 0 0", 0.06), chain)
    x, y, z = base_pos
    body = (
        f'<body name="robot_base" pos="{x} {y} {z}">'
        '<geom type="cylinder" size="0.09 0.07" pos="0 0 0.07" rgba="0.92 0.92 0.92 1" class="visual"/>'
        f"{chain}</body>"
    )
    acts = "".join(
        f'<position joint="{j}" kp="1500" ctrlrange="{lo} {hi}"/>'
        for j, (lo, hi) in zip(ARM_JOINTS, _LIMITS, strict=True)
    )
    acts += "".join(
        f'<position name="act_{j}" joint="{j}" kp="600" ctrlrange="0 {FINGER_OPEN}" forcerange="-12 12"/>'
        for j in FINGER_JOINTS
    )
    return defaults, body, acts


@dataclass(frozen=True)
class IKConfig:
    damping: float = 0.05  # DLS lambda
    nullspace_gain: float = 0.1  # pull towards HOME_QPOS per step

    def __post_init__(self) -> None:
        for name in ("damping", "nullspace_gain"):
            if not getattr(self, name) > 0:
                raise ValueError(f"IKConfig.{name} must be > 0, got {getattr(self, name)!r}")


class ArmController:
    """Maps end-effector pose deltas to joint position targets (see the module docstring)."""

    def __init__(self, model: mujoco.MjModel, config: IKConfig = IKConfig()):
        self.model, self.config = model, config
        self.site = model.site(GRIP_SITE).id
        self.qpos_ids = np.array([model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self.dof_ids = np.array([model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self.finger_qpos = np.array([model.joint(j).qposadr[0] for j in FINGER_JOINTS])
        self.arm_act = np.array([model.actuator(i).id for i in range(7)])
        self.finger_act = np.array([model.actuator(f"act_{j}").id for j in FINGER_JOINTS])
        self.lo, self.hi = model.jnt_range[[model.joint(j).id for j in ARM_JOINTS]].T
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def eef_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        return data.site_xpos[self.site].copy(), data.site_xmat[self.site].reshape(3, 3).copy()

    def gripper_opening(self, data: mujoco.MjData) -> float:
        """Pad separation as a fraction of the fully open gripper (1 open, 0 closed)."""
        return float(np.clip(data.qpos[self.finger_qpos].sum() / (2 * FINGER_OPEN), 0.0, 1.0))

    def apply(self, data: mujoco.MjData, dpos: np.ndarray, drot: np.ndarray, grip: float) -> None:
        """Write servo targets to ctrl that move the hand by dpos (m) and drot (world axis-angle)."""
        cfg = self.config
        err = np.concatenate([dpos, drot])
        mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, self.site)
        jac = np.vstack([self._jacp[:, self.dof_ids], self._jacr[:, self.dof_ids]])
        q = data.qpos[self.qpos_ids]
        dq = dls_step(jac, err, cfg.damping)
        # Null-space posture term: keeps the redundant elbow near home without moving the hand.
        null = np.eye(7) - np.linalg.pinv(jac) @ jac
        dq += null @ (cfg.nullspace_gain * (HOME_QPOS - q))
        data.ctrl[self.arm_act] = np.clip(q + dq, self.lo, self.hi)
        data.ctrl[self.finger_act] = FINGER_OPEN * (1.0 - grip) / 2.0


def dls_step(jac: np.ndarray, err: np.ndarray, damping: float) -> np.ndarray:
    """Damped least squares: dq = J^T (J J^T + lambda^2 I)^-1 e."""
    jjt = jac @ jac.T + damping**2 * np.eye(jac.shape[0])
    return jac.T @ np.linalg.solve(jjt, err)


__all__ = ["ArmController", "IKConfig", "robot_xml"]
