"""The grasp-and-return scene: a 7-joint arm (iiwa14 kinematics) with a parallel-jaw gripper, a brick
and two mats, as a Drake diagram.

Diagram ports (exported):
  input  `action`          13: commanded end-effector (wsg::grasp_frame) position (3, m), rotation
                           matrix row-major (9) and gripper opening (1, m). `prepare_action` projects
                           the rotation to the nearest rotation (SVD) and clips position and opening,
                           once per action (the controller recognizes what it cleaned); the controller
                           cleans any other action itself, so a system wired straight to the port is
                           safe too.
  output `proprio`         13: measured end-effector position (3), rotation row-major (9), opening (1)
  output `state`           17, privileged: brick position (3), the first two columns of the brick's
                           rotation matrix (6, continuous; the third is their cross product), arm
                           joint positions (7), gripper opening (1)
  output `iiwa_position`, `wsg_position`   the joint / opening commands of the controller, the values
                           Drake's IiwaDriver (position_only) and SchunkWsgDriver take on hardware
  output `overhead_image`, `wrist_image`  ImageRgba8U, rendered when evaluated (if cameras are on)

Control path (chosen for speed and robustness at the 5 ms plant step):
  action -> `EndEffectorController` (Python, discrete, at the policy rate): differential IK
  (Drake's DoDifferentialInverseKinematics QP on a 7-joint model of the arm: joint position and
  velocity limits, a null-space pull toward q_neutral), integrated from the previous joint command
  over a few substeps; the joint command is then ramped linearly over the period (first-order hold
  with velocity feed-forward) into the plant's implicit PD controllers (the arm's seven joints and
  the two fingers), with gravity compensation (Drake's InverseDynamics, C++) as feed-forward
  actuation. Implicit PD is unconditionally stable at 5 ms with stiff gains, the only Python code
  running at the plant rate is the ramp, and the controller exposes the same joint / opening
  commands that Drake's IiwaDriver and SchunkWsgDriver take, under the model instance names
  `iiwa` and `wsg` those drivers need, so the hardware issue swaps the plant PD for the drivers.
  A target within `diff_ik.neutral_snap` of the neutral end-effector pose is reached by moving
  the joints straight to q_neutral: the neutral posture is one joint configuration, whatever path
  led there. A target that diff IK cannot reach within one period (out of reach, joint limits,
  too far for the velocity limits) is approached as far as it allows and counted by
  `prepare_action`'s flag (Env's `info["clipped_actions"]`), never an error.

Task logic (all from the observation, so teleop and eval score the same way):
  "moved to center": the brick's lowest point touches the table (z <= contact tolerance) at a
  point inside the center region between the mats; "returned": the brick rests on a mat (lowest
  point at the mat's top, its center over the mat) and the gripper has let go; "at neutral": the
  arm's joints within `neutral_joint_tolerance` of q_neutral and the opening at the home opening;
  "dropped": the brick's center off the table or below it. Time limit and rate: the `task:` block
  of models/scenarios/grasp_return.yaml (60 s, 10 Hz).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Context, Diagram, LeafSystem
from pydrake.systems.primitives import MatrixGain

from lcdp.envs.arm_control import ACTION_DIM, ArmDiffIk, EndEffectorController
from lcdp.envs.geometry import box_corners, brick_pose_from_state, extent_along, pose_to_vector, vector_to_pose
from lcdp.envs.monitor import MemoryTaskMonitor
from lcdp.envs.scene import (Scenario, box_footprints, export_observations_and_build, load_scenario, model_body,
                             start_diagram, tick_offset)
from lcdp.envs.spec import TaskSpec

PROPRIO_DIM = 13
STATE_DIM = 17


class GraspObservation(LeafSystem):
    """Plant state and body poses -> `proprio` (13) and privileged `state` (17)."""

    def __init__(self, plant: MultibodyPlant, brick_body, gripper_body, X_bodyG: RigidTransform,
                 arm_q: list[int], finger_q: tuple[int, int]):
        super().__init__()
        self._brick = brick_body.index()
        self._gripper = gripper_body.index()
        self._X_bodyG = X_bodyG
        self._arm_q = np.asarray(arm_q)
        self._left, self._right = finger_q
        self._poses = self.DeclareAbstractInputPort("body_poses", plant.get_body_poses_output_port().Allocate())
        self._x = self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self.DeclareVectorOutputPort("proprio", PROPRIO_DIM, self._calc_proprio)
        self.DeclareVectorOutputPort("state", STATE_DIM, self._calc_state)

    def _width(self, context) -> float:
        x = self._x.Eval(context)
        return float(x[self._right] - x[self._left])

    def _calc_proprio(self, context, output):
        X_WG = self._poses.Eval(context)[self._gripper] @ self._X_bodyG
        output.SetFromVector(pose_to_vector(X_WG, self._width(context)))

    def _calc_state(self, context, output):
        X_WB = self._poses.Eval(context)[self._brick]
        R = X_WB.rotation().matrix()
        x = self._x.Eval(context)
        output.SetFromVector(np.concatenate([X_WB.translation(), R[:, 0], R[:, 1], x[self._arm_q], [self._width(context)]]))


@dataclass(frozen=True)
class GraspInitialCondition:
    """Where a grasp-and-return episode starts: the mode, the brick's planar pose on its mat, the arm."""

    mode: str
    brick_xy: tuple[float, float]
    brick_yaw: float
    q_arm: tuple[float, ...]
    gripper_width: float

    def to_dict(self) -> dict:
        return {"mode": self.mode, "brick_xy": list(self.brick_xy), "brick_yaw": self.brick_yaw,
                "q_arm": list(self.q_arm), "gripper_width": self.gripper_width}

    @classmethod
    def from_dict(cls, d: dict) -> "GraspInitialCondition":
        return cls(d["mode"], tuple(float(v) for v in d["brick_xy"]), float(d["brick_yaw"]),
                   tuple(float(v) for v in d["q_arm"]), float(d["gripper_width"]))


def _task_spec(task: dict, name: str | None) -> TaskSpec:
    return TaskSpec(
        name=name or task["name"],
        modes=tuple(task["modes"]),
        fps=float(task["control_rate"]),
        time_limit=float(task["time_limit"]),
        dims={"proprio": PROPRIO_DIM, "action": ACTION_DIM, "state": STATE_DIM},
        scene_version=str(task.get("scene_version", 1)),
        layout={
            "proprio": ["ee_x", "ee_y", "ee_z", *[f"ee_R{i}{j}" for i in range(3) for j in range(3)], "gripper_width"],
            "action": ["target_x", "target_y", "target_z",
                       *[f"target_R{i}{j}" for i in range(3) for j in range(3)], "target_gripper_width"],
            "state": ["brick_x", "brick_y", "brick_z",
                      "brick_R00", "brick_R10", "brick_R20", "brick_R01", "brick_R11", "brick_R21",
                      *[f"iiwa_joint_{k}" for k in range(1, 8)], "gripper_width"],
        },
    )


def _set_pd_gains(plant, arm, arm_gains: dict, wsg, finger_gains: dict) -> None:
    """The PD gains of the arm's joint actuators (one per joint) and of the fingers' (shared)."""
    for k, index in enumerate(plant.GetJointActuatorIndices(arm)):
        gains = PdControllerGains(p=arm_gains["kp"][k], d=arm_gains["kd"][k])
        plant.get_joint_actuator(index).set_controller_gains(gains)
    for index in plant.GetJointActuatorIndices(wsg):
        gains = PdControllerGains(p=finger_gains["kp"], d=finger_gains["kd"])
        plant.get_joint_actuator(index).set_controller_gains(gains)


def _add_gravity_compensation(builder, plant, instances) -> None:
    """Gravity compensation of each model instance as feed-forward actuation (C++ systems)."""
    gravity = builder.AddNamedSystem(
        "gravity_compensation", InverseDynamics(plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation))
    builder.Connect(plant.get_state_output_port(), gravity.get_input_port_estimated_state())
    for instance in instances:
        indices = plant.GetJointActuatorIndices(instance)
        select = np.zeros((len(indices), plant.num_velocities()))
        for row, index in enumerate(indices):
            select[row, plant.get_joint_actuator(index).joint().velocity_start()] = 1.0
        gain = builder.AddNamedSystem(f"gravity_{plant.GetModelInstanceName(instance)}", MatrixGain(select))
        builder.Connect(gravity.get_output_port_generalized_force(), gain.get_input_port())
        builder.Connect(gain.get_output_port(), plant.get_actuation_input_port(instance))


class GraspScene:
    """The grasp-and-return scene: its diagram, its task constants and its task logic."""

    def __init__(self, scenario_path="grasp_return", *, name: str | None = None, cameras: bool = True,
                 meshcat=None):
        scenario, task, packages = load_scenario(scenario_path)
        self.scenario: Scenario = scenario
        self.params = task
        self.control_period = 1.0 / float(task["control_rate"])
        self.brick_size = np.array(task["brick_size"], dtype=float)
        self.q_neutral = np.array(task["q_neutral"], dtype=float)
        self.home_width = float(task["wsg_home_opening"])
        self.width_range = tuple(float(v) for v in task["wsg_opening_range"])
        self.spec = _task_spec(task, name)

        builder, plant, scene_graph = start_diagram(scenario, packages)
        self.plant, self.scene_graph = plant, scene_graph
        arm = plant.GetModelInstanceByName(task["robot_model"])
        wsg = plant.GetModelInstanceByName(task["gripper_model"])
        self.arm, self.wsg = arm, wsg
        self.brick_body = model_body(plant, task["object_model"])
        self.arm_joints = [plant.GetJointByName(f"iiwa_joint_{k}", arm) for k in range(1, 8)]
        self.left_joint = plant.GetJointByName("left_finger_sliding_joint", wsg)
        self.right_joint = plant.GetJointByName("right_finger_sliding_joint", wsg)
        _set_pd_gains(plant, arm, task["arm_pd_gains"], wsg, task["finger_pd_gains"])
        self.ik = ArmDiffIk(task, self.control_period)
        self.tick_offset = tick_offset(plant, task)
        self.controller = self._add_controller(builder, task)
        _add_gravity_compensation(builder, plant, (arm, wsg))
        observation = self._add_observation(builder)
        self.cameras = cameras
        self.diagram: Diagram = export_observations_and_build(builder, plant, scene_graph, scenario, observation,
                                                              cameras=cameras, meshcat=meshcat)
        self._root_context: Context | None = None
        self.projected_rotations = 0  # actions whose rotation block the projection moved materially
        self.ik_limited_actions = 0  # actions diff IK could not reach within one period
        self._find_places(task)
        self.X_home = self.ik.X_neutral
        self.neutral_vector = pose_to_vector(self.X_home, self.home_width)

    def _add_controller(self, builder, task: dict) -> EndEffectorController:
        """The end-effector controller between the `action` input and the plant's desired states."""
        plant = self.plant
        controller = builder.AddNamedSystem(
            "ee_controller", EndEffectorController(self.ik, self.width_range, task["workspace"],
                                                  float(task["rotation_projection_tolerance"]),
                                                  tick_offset=self.tick_offset))
        builder.Connect(controller.GetOutputPort("arm_desired_state"), plant.get_desired_state_input_port(self.arm))
        builder.Connect(controller.GetOutputPort("wsg_desired_state"), plant.get_desired_state_input_port(self.wsg))
        builder.ExportInput(controller.get_input_port(0), "action")
        builder.ExportOutput(controller.GetOutputPort("iiwa_position"), "iiwa_position")
        builder.ExportOutput(controller.GetOutputPort("wsg_position"), "wsg_position")
        return controller

    def _add_observation(self, builder) -> "GraspObservation":
        plant = self.plant
        gripper_body = plant.GetBodyByName("body", self.wsg)
        X_bodyG = plant.GetFrameByName("grasp_frame", self.wsg).GetFixedPoseInBodyFrame()
        observation = builder.AddNamedSystem("observation", GraspObservation(
            plant, self.brick_body, gripper_body, X_bodyG, [j.position_start() for j in self.arm_joints],
            (self.left_joint.position_start(), self.right_joint.position_start())))
        builder.Connect(plant.get_body_poses_output_port(), observation.GetInputPort("body_poses"))
        builder.Connect(plant.get_state_output_port(), observation.GetInputPort("plant_state"))
        return observation

    def _find_places(self, task: dict) -> None:
        """The table, the mats (one per mode) and the center region, in the world frame."""
        plant, scene_graph = self.plant, self.scene_graph
        self.table = next(iter(box_footprints(plant, scene_graph, "table", world=True).values()))
        mats = box_footprints(plant, scene_graph, "mats", world=True)
        self.mats = {mode: next(p for name, p in mats.items() if name.startswith(mode)) for mode in self.spec.modes}
        self.table_z = float(task["table_top_z"])
        self.mat_z = float(task["mat_top_z"])
        c, s = np.array(task["center_region"]["center"]), np.array(task["center_region"]["size"]) / 2
        self.center_region = shapely.box(c[0] - s[0], c[1] - s[1], c[0] + s[0], c[1] + s[1])

    # ---- initial conditions -------------------------------------------------------------------
    def sample_initial_condition(self, rng: np.random.Generator, mode: str) -> GraspInitialCondition:
        if mode not in self.spec.modes:
            raise ValueError(f"{self.spec.name} has modes {self.spec.modes}, not {mode!r}")
        p = self.params
        cx, cy = p["mat_centers"][mode]
        noise = float(p["spawn_position_noise"])
        xy = (cx + rng.uniform(-noise, noise), cy + rng.uniform(-noise, noise))
        yaw = np.deg2rad(rng.uniform(*p["spawn_yaw_range_deg"]))
        return GraspInitialCondition(mode, (float(xy[0]), float(xy[1])), float(yaw),
                                     tuple(float(v) for v in self.q_neutral), self.home_width)

    def brick_rest_pose(self, xy, yaw: float, surface_z: float) -> RigidTransform:
        return RigidTransform(RollPitchYaw(0, 0, yaw), [xy[0], xy[1], surface_z + self.brick_size[2] / 2])

    def set_initial_condition(self, root_context: Context, ic: GraspInitialCondition) -> None:
        self._root_context = root_context
        self.projected_rotations = 0
        self.ik_limited_actions = 0
        plant_context = self.plant.GetMyMutableContextFromRoot(root_context)
        self.plant.SetFreeBodyPose(plant_context, self.brick_body, self.brick_rest_pose(ic.brick_xy, ic.brick_yaw, self.mat_z))
        self.plant.SetFreeBodySpatialVelocity(plant_context, self.brick_body, SpatialVelocity(np.zeros(3), np.zeros(3)))
        self.plant.SetPositions(plant_context, self.arm, np.asarray(ic.q_arm, dtype=float))
        self.plant.SetVelocities(plant_context, self.arm, np.zeros(7))
        self.plant.SetPositions(plant_context, self.wsg, [-ic.gripper_width / 2, ic.gripper_width / 2])
        self.plant.SetVelocities(plant_context, self.wsg, np.zeros(2))
        controller_context = self.controller.GetMyMutableContextFromRoot(root_context)
        controller_context.SetDiscreteState(EndEffectorController.initial_state(np.asarray(ic.q_arm), ic.gripper_width))

    def initial_action(self, ic: GraspInitialCondition) -> np.ndarray:
        return pose_to_vector(self.ik.fk(np.asarray(ic.q_arm, dtype=float)), ic.gripper_width)

    def prepare_action(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """Project the rotation, clip position and opening; flag any of that, a rotation that moved
        materially, or a target diff IK cannot reach within the period (then it goes as far as it can)."""
        cleaned, projected, clipped = self.controller.clean(action)
        self.projected_rotations += int(projected)
        limited = False
        if self._root_context is not None:
            x = self.controller.GetMyContextFromRoot(self._root_context).get_discrete_state(0).get_value()
            _, limited = self.controller.solve(x[7:14], cleaned)
            self.ik_limited_actions += int(limited)
        return cleaned, bool(projected or clipped or limited)

    # ---- task logic ----------------------------------------------------------------------------
    def new_monitor(self, mode: str) -> MemoryTaskMonitor:
        return MemoryTaskMonitor(mode=mode)

    def places(self, obs: dict) -> dict:
        """What the monitor needs, from one observation."""
        p = self.params
        state = np.asarray(obs["state"], dtype=float)
        X_WB = brick_pose_from_state(state)
        corners = box_corners(X_WB, self.brick_size)
        z_min = float(corners[:, 2].min())
        tol = float(p["contact_tolerance"])
        touching = corners[corners[:, 2] <= z_min + 0.002]
        center_xy = shapely.Point(*X_WB.translation()[:2])
        at_center = z_min <= self.table_z + tol and any(
            self.center_region.contains(shapely.Point(c[0], c[1])) for c in touching)
        X_WG, width = vector_to_pose(obs["proprio"])
        held = (np.linalg.norm(X_WG.translation() - X_WB.translation()) < 0.08 and width < extent_along(
            X_WB.rotation().matrix(), self.brick_size, X_WG.rotation().col(0)) + float(p["release_margin"]))
        at_spawn = None
        if not held and self.mat_z - 0.003 <= z_min <= self.mat_z + tol:
            at_spawn = next((m for m, mat in self.mats.items() if mat.contains(center_xy)), None)
        q = state[9:16]
        at_neutral = bool(np.abs(q - self.q_neutral).max() <= p["neutral_joint_tolerance"]
                          and abs(state[16] - self.home_width) <= p["neutral_width_tolerance"])
        dropped = not self.table.contains(center_xy) or X_WB.translation()[2] < self.table_z - 0.02
        return {"at_center": bool(at_center), "at_spawn": at_spawn, "at_neutral": at_neutral,
                "dropped": bool(dropped), "held": bool(held)}

    def update_monitor(self, monitor, t: float, obs: dict) -> None:
        places = self.places(obs)
        monitor.update(t, at_center=places["at_center"], at_spawn=places["at_spawn"],
                       at_neutral=places["at_neutral"], dropped=places["dropped"])

    def robot_and_command(self, frames: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Measured end-effector poses + openings, commanded ones, and the neutral one (all 13-wide,
        the same layout), for `memory_gap`: at neutral the measured pose is the forward kinematics of
        q_neutral, which the controller reaches in joint space."""
        return frames["proprio"].astype(float), frames["action"].astype(float), self.neutral_vector
