"""Barrett WAM models in pinocchio, built from the DH and inertia tables of wam_facts.md.

Two arms:
- `follower_model()`: the standard 7-DoF WAM, with the reflected rotor inertias as armature and the
  BarrettHand mass lumped into link 7 (the hand's fingers are simulated separately, `sim.hand`).
- `leader_model()`: the 4-DoF WAM (4-DoF forearm link, tool plate at d = 0.36 m) carrying a 3-DoF wrist
  exoskeleton whose joint axes are configurable.

Conventions (wam_facts.md): standard DH, theta_i = q_i, base frame at the shoulder with z up along J1,
gravity -z. Barrett's published URDF is *not* used (its inertias, limits and base placement differ).

In pinocchio a revolute joint i turns about z of DH frame i-1; the fixed part of DH row i,
Tz(d_i) Tx(a_i) Rx(alpha_i), is the placement of joint i+1 (and of link i's inertia, which the tables
give in DH frame i) relative to joint i.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tp_wam_bridge.model import dynamics

# ----------------------------------------------------------------------------------------- wam_facts.md tables


@dataclass(frozen=True)
class DHRow:
    """One standard DH row [rad, m]."""

    alpha_rad: float
    a_m: float
    d_m: float

    def placement(self) -> pin.SE3:
        """Tz(d) Tx(a) Rx(alpha): DH frame i in the frame of joint i (frame i-1 turned by q_i)."""
        ca, sa = np.cos(self.alpha_rad), np.sin(self.alpha_rad)
        rot = np.array([[1.0, 0.0, 0.0], [0.0, ca, -sa], [0.0, sa, ca]])
        return pin.SE3(rot, np.array([self.a_m, 0.0, self.d_m]))


@dataclass(frozen=True)
class LinkInertia:
    """Mass [kg], COM [m] and inertia about the COM [kg m^2], all in DH frame i."""

    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_diag: tuple[float, float, float]  # Ixx, Iyy, Izz
    inertia_off: tuple[float, float, float]  # Ixy, Ixz, Iyz

    def to_pin(self) -> pin.Inertia:
        ixx, iyy, izz = self.inertia_diag
        ixy, ixz, iyz = self.inertia_off
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        return pin.Inertia(self.mass_kg, np.array(self.com_m), tensor)


WAM_DH = (
    DHRow(-np.pi / 2, 0.0, 0.0),
    DHRow(+np.pi / 2, 0.0, 0.0),
    DHRow(-np.pi / 2, 0.045, 0.55),
    DHRow(+np.pi / 2, -0.045, 0.0),
    DHRow(-np.pi / 2, 0.0, 0.30),
    DHRow(+np.pi / 2, 0.0, 0.0),
    DHRow(0.0, 0.0, 0.0609),
)
WAM4_TOOL_PLATE_D_M = 0.36  # 4-DoF WAM tool plate along z of DH frame 4

WAM_LINKS_7DOF = (
    LinkInertia(10.7677, (-0.00443, 0.12189, -0.00066), (0.13488, 0.11328, 0.09046), (-0.00213, -0.000125, 0.000686)),
    LinkInertia(3.8749, (-0.00237, 0.03106, 0.01542), (0.02141, 0.01378, 0.01559), (0.000272, 0.0000246, -0.00182)),
    LinkInertia(1.8023, (-0.03826, 0.20751, 0.00003), (0.05911, 0.003246, 0.05927), (-0.002496, 0.0000074, -0.0000177)),
    LinkInertia(2.17266, (0.005534, 0.0000682, 0.119277), (0.010675, 0.010587, 0.002820),
                (0.0000450, -0.001356, -0.000110)),
    LinkInertia(0.35656, (0.0000548, 0.028863, 0.001485), (0.000371, 0.000194, 0.000382), (-8e-8, -3e-8, -0.0000161)),
    LinkInertia(0.40916, (-0.0000592, -0.016861, 0.024191), (0.000549, 0.000238, 0.000451),
                (1.9e-7, -1e-7, -0.0000443)),
    LinkInertia(0.07548, (0.000148, 0.0000725, -0.003352), (0.0000391, 0.0000388, 0.0000761), (1.9e-7, 0.0, 0.0)),
)
# Link 4 of the 4-DoF WAM: the forearm without the wrist.
WAM4_LINK4 = LinkInertia(1.0651, (0.01095, -0.00003, 0.14054), (0.018486, 0.018917, 0.001975),
                         (2.19e-6, -0.001609, 5.15e-6))

# BH8-280 figures (no BH8-262 figures are published), in the tool frame.
BHAND_INERTIA = LinkInertia(1.2, (0.006, 0.0, 0.057), (0.00152, 0.00207, 0.00162), (0.0, 0.0, 0.0))

# Reflected rotor inertia at each joint [kg m^2], used as armature.
WAM_ARMATURE = (0.205, 0.094, 0.094, 0.038, 0.0014, 0.0014, 0.0003)

# Joint stops [rad] (the first published set of wam_facts.md).
WAM_LOWER_RAD = (-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0)
WAM_UPPER_RAD = (2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0)
# Conservative published velocity limits [rad/s] (exported to URDF; the sim does not enforce them).
WAM_VELOCITY_LIMIT_RAD_S = (0.5, 0.5, 0.5, 0.2, 0.2, 0.2, 0.2)
# libbarrett stock joint PID torque caps and gains. libbarrett saturates the controller's output with these
# caps and adds gravity compensation after it, so they limit the commanded torque on top of gravity.
WAM_TORQUE_LIMIT_NM = (25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0)
# Peak joint torque of the motors, gravity compensation included (assumed: not in the public figures; each
# is at least the joint's largest gravity load with the hand plus its cap, rounded up).
WAM_MOTOR_LIMIT_NM = (30.0, 60.0, 30.0, 30.0, 8.0, 8.0, 6.0)
WAM_STOCK_KP = (900.0, 2500.0, 600.0, 500.0, 50.0, 50.0, 8.0)
WAM_STOCK_KD = (10.0, 20.0, 5.0, 2.0, 0.5, 0.5, 0.05)

FOLLOWER_JOINTS = tuple(f"wam_j{i}" for i in range(1, 8))
LEADER_JOINTS = ("wam_j1", "wam_j2", "wam_j3", "wam_j4", "wrist_j1", "wrist_j2", "wrist_j3")

# The wrist exoskeleton is not in the public tables: light links (assumed figures), the follower's wrist
# motors' armature, limits and gains, joint axes spaced along the forearm axis for drawing.
EXO_LINKS = (
    LinkInertia(0.25, (0.0, 0.0, 0.02), (2e-4, 2e-4, 1e-4), (0.0, 0.0, 0.0)),
    LinkInertia(0.20, (0.0, 0.0, 0.02), (1.5e-4, 1.5e-4, 8e-5), (0.0, 0.0, 0.0)),
    LinkInertia(0.15, (0.0, 0.0, 0.03), (1e-4, 1e-4, 5e-5), (0.0, 0.0, 0.0)),
)
EXO_AXIS_SPACING_M = 0.04  # distance between consecutive exoskeleton joints along the forearm axis
EXO_HANDLE_M = 0.06  # the operator's handle (leader tool frame) beyond the last exoskeleton joint
# Default exoskeleton axes, in the forearm frame (DH frame 4) at q = 0: the follower wrist's own z-y-z
# sequence (J5 about z4, J6 about y, J7 about z), so equal wrist angles give equal orientations.
DEFAULT_WRIST_AXES = ("z", "y", "z")

GRAVITY_M_S2 = np.array([0.0, 0.0, -9.81])


# ----------------------------------------------------------------------------------------- the model object
class ArmModel:
    """One arm: a pinocchio Model/Data pair plus limits, armature and stock gains, in the cell spec's joint order.

    Every method takes joint vectors of length `nq` [rad, rad/s, N m] and returns base-frame quantities.
    Methods share one `data` object: an ArmModel is not thread-safe (make one per thread).
    """

    def __init__(
        self,
        name: str,
        model: pin.Model,
        tool_frame: str,
        link_frames: Sequence[str],
        torque_limit_nm: Sequence[float],
        stock_kp: Sequence[float],
        stock_kd: Sequence[float],
        joint_axes: Sequence[np.ndarray] | None = None,
        motor_limit_nm: Sequence[float] = WAM_MOTOR_LIMIT_NM,
    ):
        self.name = name
        self.model = model
        self.data = model.createData()
        self.nq = int(model.nq)
        self.joint_names = tuple(model.names[1:])
        self.lower_rad = np.array(model.lowerPositionLimit, dtype=np.float64)
        self.upper_rad = np.array(model.upperPositionLimit, dtype=np.float64)
        self.armature = np.array(model.armature, dtype=np.float64)
        self.torque_limit_nm = np.asarray(torque_limit_nm, dtype=np.float64)  # commanded torque beside gravity
        self.motor_limit_nm = np.asarray(motor_limit_nm, dtype=np.float64)  # total, gravity compensation included
        self.stock_kp = np.asarray(stock_kp, dtype=np.float64)
        self.stock_kd = np.asarray(stock_kd, dtype=np.float64)
        # Each joint's rotation axis in its own joint frame (all z for DH joints).
        z = np.array([0.0, 0.0, 1.0])
        self.joint_axes = tuple(np.asarray(a, dtype=np.float64) for a in (joint_axes or [z] * self.nq))
        self.tool_frame = tool_frame
        self.tool_frame_id = model.getFrameId(tool_frame)
        self.link_frame_ids = tuple(model.getFrameId(f) for f in link_frames)
        for label, arr in (("torque_limit_nm", self.torque_limit_nm), ("motor_limit_nm", self.motor_limit_nm),
                           ("stock_kp", self.stock_kp), ("stock_kd", self.stock_kd)):
            if arr.shape != (self.nq,):
                raise ValueError(f"{name}: {label} has shape {arr.shape}, expected ({self.nq},)")

    def __repr__(self) -> str:
        return f"ArmModel({self.name!r}, nq={self.nq}, joints={list(self.joint_names)})"

    def _vec(self, values, label: str) -> np.ndarray:
        arr = np.asarray(values, dtype=np.float64)
        if arr.shape != (self.nq,):
            raise ValueError(f"{self.name}: {label} has shape {arr.shape}, expected ({self.nq},)")
        return arr

    # -------------------------------------------------------------------- kinematics
    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tool frame position (3,) [m] and rotation (3, 3) in the base frame."""
        q = self._vec(q, "q")
        pin.forwardKinematics(self.model, self.data, q)
        pose = pin.updateFramePlacement(self.model, self.data, self.tool_frame_id)
        return pose.translation.copy(), pose.rotation.copy()

    def link_poses(self, q) -> list[tuple[np.ndarray, np.ndarray]]:
        """Pose (position, rotation) of the base and of every DH link frame 1..n (the last is the tool frame).

        Consecutive origins are the arm's skeleton (the renderer draws links between them).
        """
        q = self._vec(q, "q")
        pin.forwardKinematics(self.model, self.data, q)
        poses = [(np.zeros(3), np.eye(3))]
        for fid in self.link_frame_ids:
            pose = pin.updateFramePlacement(self.model, self.data, fid)
            poses.append((pose.translation.copy(), pose.rotation.copy()))
        return poses

    def jacobian(self, q) -> np.ndarray:
        """(6, nq) Jacobian of the tool frame, rows [linear; angular], LOCAL_WORLD_ALIGNED (base axes at the tool)."""
        q = self._vec(q, "q")
        return pin.computeFrameJacobian(self.model, self.data, q, self.tool_frame_id, pin.LOCAL_WORLD_ALIGNED).copy()

    # -------------------------------------------------------------------- dynamics
    def gravity(self, q) -> np.ndarray:
        """(nq,) joint torque that holds the arm still against gravity [N m]."""
        return pin.computeGeneralizedGravity(self.model, self.data, self._vec(q, "q")).copy()

    def nonlinear_effects(self, q, dq) -> np.ndarray:
        """(nq,) Coriolis, centrifugal and gravity torque C(q, dq) dq + g(q) [N m]."""
        return pin.nonLinearEffects(self.model, self.data, self._vec(q, "q"), self._vec(dq, "dq")).copy()

    def mass_matrix(self, q) -> np.ndarray:
        """(nq, nq) joint-space inertia matrix including the armature on the diagonal [kg m^2]."""
        return dynamics.mass_matrix(self.model, self.data, self._vec(q, "q"))

    def forward_dynamics(self, q, dq, tau) -> np.ndarray:
        """Joint accelerations ddq = M(q)^-1 (tau - C dq - g) with armature (ABA) [rad/s^2]."""
        return dynamics.aba(self.model, self.data, self._vec(q, "q"), self._vec(dq, "dq"), self._vec(tau, "tau"))

    # -------------------------------------------------------------------- limits
    def clamp(self, q) -> np.ndarray:
        """q clipped into the joint limits."""
        return np.clip(self._vec(q, "q"), self.lower_rad, self.upper_rad)

    def within_limits(self, q, margin_rad: float = 0.0) -> bool:
        q = self._vec(q, "q")
        return bool(np.all(q >= self.lower_rad + margin_rad) and np.all(q <= self.upper_rad - margin_rad))


# ----------------------------------------------------------------------------------------- builders
_AXIS_LETTERS = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def parse_axis(axis) -> np.ndarray:
    """'x', 'y', 'z', '-x', ... or a 3-vector -> unit 3-vector."""
    if isinstance(axis, str):
        text = axis.strip().lower()
        sign = -1.0 if text.startswith("-") else 1.0
        letter = text.lstrip("+-")
        if letter not in _AXIS_LETTERS:
            raise ValueError(f"wrist axis {axis!r}: expected x, y, z (optionally signed) or a 3-vector")
        return sign * np.array(_AXIS_LETTERS[letter])
    vec = np.asarray(axis, dtype=np.float64)
    if vec.shape != (3,) or not np.all(np.isfinite(vec)) or np.linalg.norm(vec) < 1e-9:
        raise ValueError(f"wrist axis {axis!r}: expected a finite non-zero 3-vector")
    return vec / np.linalg.norm(vec)


def _revolute(axis: np.ndarray):
    """The cheapest pinocchio revolute joint for this axis (RX/RY/RZ when axis-aligned)."""
    for i, ctor in enumerate((pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)):
        unit = np.zeros(3)
        unit[i] = 1.0
        if np.allclose(axis, unit):
            return ctor()
    return pin.JointModelRevoluteUnaligned(axis)


def _add_joint(model: pin.Model, parent: int, joint_model, placement: pin.SE3, name: str,
               lower: float, upper: float, effort: float, velocity: float) -> int:
    return model.addJoint(
        parent, joint_model, placement, name,
        np.array([effort]), np.array([velocity]), np.array([lower]), np.array([upper]),
    )


def _add_link_frame(model: pin.Model, joint_id: int, name: str, placement: pin.SE3) -> None:
    parent_frame = model.getFrameId(model.names[joint_id])
    model.addFrame(pin.Frame(name, joint_id, parent_frame, placement, pin.FrameType.OP_FRAME))


def follower_model(with_hand: bool = True, joint_names: Sequence[str] = FOLLOWER_JOINTS) -> ArmModel:
    """The 7-DoF WAM follower; with_hand lumps the BarrettHand's mass into link 7 (tool frame = DH frame 7)."""
    names = tuple(joint_names)
    if len(names) != 7:
        raise ValueError(f"the follower has 7 joints, got {len(names)} names")
    model = pin.Model()
    model.name = "wam7_follower" + ("_bhand" if with_hand else "")
    model.gravity.linear = GRAVITY_M_S2
    parent, placement = 0, pin.SE3.Identity()
    link_frames = []
    for i, (row, link) in enumerate(zip(WAM_DH, WAM_LINKS_7DOF)):
        jid = _add_joint(model, parent, pin.JointModelRZ(), placement, names[i], WAM_LOWER_RAD[i],
                         WAM_UPPER_RAD[i], WAM_TORQUE_LIMIT_NM[i], WAM_VELOCITY_LIMIT_RAD_S[i])
        body = row.placement().act(link.to_pin())
        if i == 6 and with_hand:
            body = body + row.placement().act(BHAND_INERTIA.to_pin())
        model.appendBodyToJoint(jid, body, pin.SE3.Identity())
        _add_link_frame(model, jid, f"link{i + 1}", row.placement())
        link_frames.append(f"link{i + 1}")
        parent, placement = jid, row.placement()
    _add_link_frame(model, parent, "tool", WAM_DH[6].placement())
    model.armature = np.array(WAM_ARMATURE)
    return ArmModel("follower", model, "tool", link_frames, WAM_TORQUE_LIMIT_NM, WAM_STOCK_KP, WAM_STOCK_KD)


@functools.lru_cache(maxsize=1)
def _tool_kinematics() -> ArmModel:
    return follower_model(with_hand=True)


def tool_pose_features(q_rad) -> np.ndarray:
    """The follower's tool pose from its 7 joint positions [rad], as conditioning (cell_spec TOOL_POSE_COLUMNS):
    position [m] in the base frame, then the tool frame's x and z axes (9,). One function for the converter and
    the policy node (data/resampler.py), so training and deployment compute it alike."""
    pos, rot = _tool_kinematics().fk(q_rad)
    return np.concatenate([pos, rot[:, 0], rot[:, 2]])


def leader_model(
    wrist_axes: Sequence = DEFAULT_WRIST_AXES, joint_names: Sequence[str] = LEADER_JOINTS
) -> ArmModel:
    """The leader: 4-DoF WAM (DH rows 1-4, 4-DoF forearm) + a 3-DoF wrist exoskeleton on its tool plate.

    wrist_axes: the three exoskeleton joint axes, each 'x'/'y'/'z' (optionally '-x' ...) or a 3-vector,
    expressed in the forearm frame (DH frame 4) at q = 0 (all exoskeleton frames are aligned with it at zero).
    The leader's tool frame is the operator's handle; at q = 0 it is aligned with the follower's tool frame.
    """
    names = tuple(joint_names)
    if len(names) != 7:
        raise ValueError(f"the leader has 4 + 3 joints, got {len(names)} names")
    axes = [parse_axis(a) for a in wrist_axes]
    if len(axes) != 3:
        raise ValueError(f"the wrist exoskeleton has 3 joints, got {len(axes)} axes")
    model = pin.Model()
    model.name = "wam4_leader_wrist_exo"
    model.gravity.linear = GRAVITY_M_S2
    parent, placement = 0, pin.SE3.Identity()
    link_frames = []
    links = WAM_LINKS_7DOF[:3] + (WAM4_LINK4,)
    for i in range(4):
        row = WAM_DH[i]
        jid = _add_joint(model, parent, pin.JointModelRZ(), placement, names[i], WAM_LOWER_RAD[i],
                         WAM_UPPER_RAD[i], WAM_TORQUE_LIMIT_NM[i], WAM_VELOCITY_LIMIT_RAD_S[i])
        model.appendBodyToJoint(jid, row.placement().act(links[i].to_pin()), pin.SE3.Identity())
        _add_link_frame(model, jid, f"link{i + 1}", row.placement())
        link_frames.append(f"link{i + 1}")
        parent, placement = jid, row.placement()
    # Exoskeleton joints sit on the 4-DoF tool plate, spaced along the forearm axis.
    placement = WAM_DH[3].placement() * pin.SE3(np.eye(3), np.array([0.0, 0.0, WAM4_TOOL_PLATE_D_M]))
    step = pin.SE3(np.eye(3), np.array([0.0, 0.0, EXO_AXIS_SPACING_M]))
    for k in range(3):
        i = 4 + k
        jid = _add_joint(model, parent, _revolute(axes[k]), placement, names[i], WAM_LOWER_RAD[i],
                         WAM_UPPER_RAD[i], WAM_TORQUE_LIMIT_NM[i], WAM_VELOCITY_LIMIT_RAD_S[i])
        model.appendBodyToJoint(jid, EXO_LINKS[k].to_pin(), pin.SE3.Identity())
        out = step if k < 2 else pin.SE3(np.eye(3), np.array([0.0, 0.0, EXO_HANDLE_M]))
        _add_link_frame(model, jid, f"link{i + 1}", out)
        link_frames.append(f"link{i + 1}")
        parent, placement = jid, step
    _add_link_frame(model, parent, "tool", pin.SE3(np.eye(3), np.array([0.0, 0.0, EXO_HANDLE_M])))
    model.armature = np.array(WAM_ARMATURE)
    z = np.array([0.0, 0.0, 1.0])
    return ArmModel("leader", model, "tool", link_frames, WAM_TORQUE_LIMIT_NM, WAM_STOCK_KP, WAM_STOCK_KD,
                    joint_axes=[z] * 4 + axes)


# Useful poses [rad] (wam_facts.md).
HOME_Q_RAD = np.array([0.0, -2.0, 0.0, 3.13, 0.0, 0.0, 0.0])
SYNC_Q_RAD = np.array([0.0, -1.7, 0.0, 2.97, 0.0, 0.0, 0.0])
