"""The arm's control path: differential IK at the policy rate and the end-effector controller system.

`ArmDiffIk.step` moves a joint command toward a target end-effector pose for one policy period
(Drake's DoDifferentialInverseKinematics QP with joint position and velocity limits and a null-space
pull toward q_neutral). `EndEffectorController` is the LeafSystem that turns 13-D actions into the
joint and finger desired states, ramped over each period; the scene and the hardware deploy both use it.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem

from lcdp.envs.geometry import pose_error, project_rotation, vector_to_pose
from lcdp.envs.scene import make_parser
from lcdp.models import MODELS_DIR

ACTION_DIM = 13


class ArmDiffIk:
    """Differential IK of the arm alone (7 joints, the grasp frame on iiwa_link_7).

    `step(q, X_target, width)` moves a joint command toward a target end-effector pose for one policy
    period and says whether the target was reached; it is a pure function of its arguments.
    """

    def __init__(self, task: dict, period: float):
        self.period = period
        cfg = task["diff_ik"]
        self.substeps = int(cfg["substeps"])
        self.dt = period / self.substeps
        self.plant = MultibodyPlant(0.0)
        parser = make_parser(self.plant)
        (arm,) = parser.AddModels(str(MODELS_DIR / "iiwa14" / "iiwa14.sdf"))
        self.plant.WeldFrames(self.plant.world_frame(), self.plant.GetFrameByName("iiwa_link_0", arm))
        X_7G = RigidTransform(RollPitchYaw(np.deg2rad(task["X_7G"]["rpy_deg"])), task["X_7G"]["translation"])
        self.G = self.plant.AddFrame(FixedOffsetFrame("grasp_frame", self.plant.GetFrameByName("iiwa_link_7", arm), X_7G))
        self.plant.Finalize()
        self.context = self.plant.CreateDefaultContext()
        self.q_neutral = np.array(task["q_neutral"], dtype=float)
        lo, hi = self.plant.GetPositionLowerLimits(), self.plant.GetPositionUpperLimits()
        margin = 0.02
        self.q_lo, self.q_hi = lo + margin, hi - margin
        self.v_max = float(cfg["joint_velocity_scale"]) * self.plant.GetVelocityUpperLimits()
        p = DifferentialInverseKinematicsParameters(7, 7)
        p.set_time_step(self.dt)
        p.set_joint_position_limits((self.q_lo, self.q_hi))
        p.set_joint_velocity_limits((-self.v_max, self.v_max))
        p.set_nominal_joint_position(self.q_neutral)
        p.set_joint_centering_gain(float(cfg["joint_centering_gain"]) * np.eye(7))
        self.params = p
        self.X_neutral = self.fk(self.q_neutral)
        self.snap_position = float(cfg["neutral_snap"]["position"])
        self.snap_angle = float(cfg["neutral_snap"]["angle"])
        self.reached_position = float(cfg["reached"]["position"])
        self.reached_angle = float(cfg["reached"]["angle"])

    def fk(self, q: np.ndarray) -> RigidTransform:
        self.plant.SetPositions(self.context, q)
        return self.G.CalcPoseInWorld(self.context)

    def near_neutral(self, X: RigidTransform) -> bool:
        d, a = pose_error(X, self.X_neutral)
        return d <= self.snap_position and a <= self.snap_angle

    def step(self, q: np.ndarray, X_target: RigidTransform) -> tuple[np.ndarray, bool]:
        """(next joint command, whether the target was clamped) after one policy period."""
        q = np.clip(np.asarray(q, dtype=float), self.q_lo, self.q_hi)
        if self.near_neutral(X_target):
            # Joint space: straight to q_neutral at the joints' speed limits.
            step = np.clip(self.q_neutral - q, -self.v_max * self.period, self.v_max * self.period)
            return q + step, False
        world = self.plant.world_frame()
        zero = np.zeros(7)
        for _ in range(self.substeps):
            self.plant.SetPositions(self.context, q)
            X = self.G.CalcPoseInWorld(self.context)
            J = self.plant.CalcJacobianSpatialVelocity(
                self.context, JacobianWrtVariable.kV, self.G, np.zeros(3), world, world)
            aa = (X_target.rotation() @ X.rotation().inverse()).ToAngleAxis()
            V = np.concatenate([aa.axis() * aa.angle(), X_target.translation() - X.translation()]) / self.dt
            result = DoDifferentialInverseKinematics(q, zero, V, J, self.params)
            if result.status == DifferentialInverseKinematicsStatus.kNoSolutionFound:
                break
            q = np.clip(q + result.joint_velocities * self.dt, self.q_lo, self.q_hi)
        d, a = pose_error(self.fk(q), X_target)
        return q, bool(d > self.reached_position or a > self.reached_angle)


class EndEffectorController(LeafSystem):
    """`action` (13) -> joint and finger desired states, by differential IK at the policy rate.

    Discrete state: previous and current arm command (7 + 7), previous and current opening
    (1 + 1), the time of the last update, and the number of updates whose target was clamped.
    Outputs ramp linearly from the previous to the current command over one period.
    """

    def __init__(self, ik: ArmDiffIk, width_range: tuple[float, float], workspace: dict,
                 projection_tolerance: float = 1e-3, tick_offset: float = 0.0):
        super().__init__()
        self.ik = ik
        self.projection_tolerance = projection_tolerance
        self.period = ik.period
        self.width_lo, self.width_hi = width_range
        self.box_lo = np.array([workspace["x"][0], workspace["y"][0], workspace["z"][0]], dtype=float)
        self.box_hi = np.array([workspace["x"][1], workspace["y"][1], workspace["z"][1]], dtype=float)
        self._memo: dict = {}  # (q_cmd, cleaned action) bytes -> diff IK's result
        self._targets: dict = {}  # cleaned action bytes -> its target pose
        self.DeclareVectorInputPort("action", ACTION_DIM)
        default = np.concatenate([ik.q_neutral, ik.q_neutral, [0.1, 0.1, 0.0, 0.0]])
        self._xd = self.DeclareDiscreteState(BasicVector(default))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, tick_offset, self._update)
        deps = {self.time_ticket(), self.xd_ticket()}
        self.DeclareVectorOutputPort("arm_desired_state", 14, self._calc_arm, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("wsg_desired_state", 4, self._calc_wsg, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("iiwa_position", 7, self._calc_iiwa_position, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("wsg_position", 1, self._calc_wsg_position, prerequisites_of_calc={self.xd_ticket()})

    # -- pure pieces, shared with GraspScene.prepare_action --
    def clean(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        """(cleaned action, rotation projected materially, position or opening clipped).

        The rotation is projected here, once per action: the cleaned action is remembered with its
        target pose, so cleaning it again (this system's update after `GraspScene.prepare_action`)
        and solving for it project nothing. An action equal to a cleaned one is clean (cleaning is
        idempotent), so a raw action wired straight to the port is still projected."""
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.tobytes() in self._targets:
            return a.copy(), False, False
        a = a.copy()
        R, moved = project_rotation(a[3:12])
        if moved > 1e-12:  # (an orthonormal block stays bit-identical)
            a[3:12] = R.reshape(-1)
        p = np.clip(a[:3], self.box_lo, self.box_hi)
        w = float(np.clip(a[12], self.width_lo, self.width_hi))
        clipped = bool(np.any(p != a[:3]) or w != a[12])
        a[:3], a[12] = p, w
        if len(self._targets) > 4:
            self._targets.clear()
        self._targets[a.tobytes()] = RigidTransform(RotationMatrix(R), a[:3])
        return a, moved > self.projection_tolerance, clipped

    def solve(self, q_cmd: np.ndarray, cleaned: np.ndarray) -> tuple[np.ndarray, bool]:
        """(next joint command, target not reached) for a cleaned action, from joint command `q_cmd`."""
        cleaned = np.asarray(cleaned, dtype=float)
        key = (np.asarray(q_cmd, dtype=float).tobytes(), cleaned.tobytes())
        if key not in self._memo:
            X = self._targets.get(key[1])
            if X is None:  # not cleaned here
                X, _ = vector_to_pose(cleaned)
            if len(self._memo) > 4:
                self._memo.clear()
            self._memo[key] = self.ik.step(q_cmd, X)
        q, limited = self._memo[key]
        return q.copy(), limited

    @staticmethod
    def initial_state(q: np.ndarray, width: float) -> np.ndarray:
        return np.concatenate([q, q, [width, width, 0.0, 0.0]])

    # -- the system --
    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._xd).get_value()
        cleaned, _, _ = self.clean(self.get_input_port(0).Eval(context))
        q_cmd = x[7:14]
        q_next, limited = self.solve(q_cmd, cleaned)
        new = np.concatenate([q_cmd, q_next, [x[15], cleaned[12], context.get_time(), x[17] + limited]])
        discrete_state.get_mutable_vector(self._xd).SetFromVector(new)

    def _ramp(self, context):
        x = context.get_discrete_state(self._xd).get_value()
        s = (context.get_time() - x[16]) / self.period
        moving = s < 1.0
        s = min(max(s, 0.0), 1.0)
        q = x[:7] + s * (x[7:14] - x[:7])
        v = (x[7:14] - x[:7]) / self.period if moving else np.zeros(7)
        w = x[14] + s * (x[15] - x[14])
        vw = (x[15] - x[14]) / self.period if moving else 0.0
        return q, v, w, vw

    def _calc_arm(self, context, output):
        q, v, _, _ = self._ramp(context)
        output.SetFromVector(np.concatenate([q, v]))

    def _calc_wsg(self, context, output):
        _, _, w, vw = self._ramp(context)
        output.SetFromVector([-w / 2, w / 2, -vw / 2, vw / 2])

    def _calc_iiwa_position(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._xd).get_value()[7:14])

    def _calc_wsg_position(self, context, output):
        output.SetFromVector([context.get_discrete_state(self._xd).get_value()[15]])
