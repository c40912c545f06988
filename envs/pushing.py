"""The two pushing scenes, push-T and push-and-return, as Drake diagrams.

Diagram ports (exported):
  input  `action`          planar xy target of the pusher (m); clipped to the workspace
  output `proprio`         push-return: (pusher x, pusher y); push-T: (pusher x, pusher y, pusher yaw),
                           the yaw being 0 for the round pusher, kept so push-T data has the planar
                           end-effector pose layout (x, y, theta) of the reference study's data
  output `state`           (object x, object y, object yaw, pusher x, pusher y), privileged
  output `overhead_image`, `wrist_image`  ImageRgba8U, rendered when evaluated (if cameras are on)

The pusher's two prismatic joints track the target through the discrete plant's implicit PD
controllers (gains from the scenario), which stays stable at the 5 ms step with no extra system.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import Context, Diagram, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer, Saturation

from lcdp.envs.monitor import CoverageMonitor, MemoryTaskMonitor, place, overlap_fraction, yaw_of
from lcdp.envs.scene import (Scenario, box_footprints, export_observations_and_build, load_scenario, model_body,
                             start_diagram, tick_offset)
from lcdp.envs.spec import TaskSpec


@dataclass(frozen=True)
class Workspace:
    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def from_dict(cls, d: dict) -> "Workspace":
        lo = np.array([d["x"][0], d["y"][0]], dtype=float)
        hi = np.array([d["x"][1], d["y"][1]], dtype=float)
        if np.any(lo >= hi):
            raise ValueError(f"empty workspace {d}")
        return cls(lo, hi)

    def clip(self, xy: np.ndarray) -> np.ndarray:
        return np.clip(xy, self.lo, self.hi)


@dataclass(frozen=True)
class PlanarInitialCondition:
    """Where a pushing episode starts: the mode, the object's planar pose and the pusher's position."""

    mode: str
    object_xy: tuple[float, float]
    object_yaw: float
    robot_xy: tuple[float, float]

    def to_dict(self) -> dict:
        return {"mode": self.mode, "object_xy": list(self.object_xy), "object_yaw": self.object_yaw,
                "robot_xy": list(self.robot_xy)}

    @classmethod
    def from_dict(cls, d: dict) -> "PlanarInitialCondition":
        return cls(d["mode"], tuple(d["object_xy"]), float(d["object_yaw"]), tuple(d["robot_xy"]))


class PlanarObservation(LeafSystem):
    """Body poses -> `proprio` and privileged `state` of a pushing scene."""

    def __init__(self, plant: MultibodyPlant, object_body, pusher_body, proprio_dim: int):
        super().__init__()
        self._object = object_body.index()
        self._pusher = pusher_body.index()
        self._poses = self.DeclareAbstractInputPort("body_poses", plant.get_body_poses_output_port().Allocate())
        self.DeclareVectorOutputPort("proprio", proprio_dim, self._calc_proprio)
        self.DeclareVectorOutputPort("state", 5, self._calc_state)

    def _pusher_xy(self, context):
        return self._poses.Eval(context)[self._pusher].translation()[:2]

    def _calc_proprio(self, context, output):
        value = np.zeros(output.size())
        value[:2] = self._pusher_xy(context)
        output.SetFromVector(value)

    def _calc_state(self, context, output):
        X_WO = self._poses.Eval(context)[self._object]
        p = X_WO.translation()
        output.SetFromVector([p[0], p[1], yaw_of(X_WO.rotation().matrix()), *self._pusher_xy(context)])


class PushScene:
    """What both pushing scenes share: the diagram, the workspace, spawning and placing, the footprints.

    Subclasses say what the task is: `PROPRIO_DIM`, `_setup_task(markers)` (the places, from the
    marker model's box footprints), `sample_initial_condition`, `new_monitor` and `_update(monitor,
    t, polygon, state, dropped)`.
    """

    PROPRIO_DIM = 2

    def __init__(self, scenario_path, *, name: str | None = None, cameras: bool = True, meshcat=None):
        scenario, task, packages = load_scenario(scenario_path)
        self.scenario: Scenario = scenario
        self.params = task
        self.workspace = Workspace.from_dict(task["workspace"])
        self.control_period = 1.0 / float(task["control_rate"])
        proprio_dim = self.PROPRIO_DIM
        self.spec = TaskSpec(
            name=name or task["name"],
            modes=tuple(task["modes"]),
            fps=float(task["control_rate"]),
            time_limit=float(task["time_limit"]),
            dims={"proprio": proprio_dim, "action": 2, "state": 5},
            scene_version=str(task.get("scene_version", 1)),
            layout={
                "proprio": ["pusher_x", "pusher_y", "pusher_yaw"][:proprio_dim],
                "action": ["target_x", "target_y"],
                "state": ["object_x", "object_y", "object_yaw", "pusher_x", "pusher_y"],
            },
        )

        builder, plant, scene_graph = start_diagram(scenario, packages)
        self.plant, self.scene_graph = plant, scene_graph
        self.tick_offset = tick_offset(plant, task)
        robot = plant.GetModelInstanceByName(task["robot_model"])
        self.object_body = model_body(plant, task["object_model"])
        self.pusher_body = plant.GetBodyByName("pusher", robot)
        self._joints = [plant.GetJointByName(n, robot) for n in ("pusher_x", "pusher_y")]
        gains = task["pd_gains"]
        for index in plant.GetJointActuatorIndices(robot):
            plant.get_joint_actuator(index).set_controller_gains(PdControllerGains(p=gains["kp"], d=gains["kd"]))

        # action -> clip to the workspace -> (xy, zero velocity) as the PD desired state. Built from
        # C++ primitives: they are evaluated at every plant step.
        clip = builder.AddNamedSystem("workspace_clip", Saturation(self.workspace.lo, self.workspace.hi))
        zero_velocity = builder.AddNamedSystem("zero_velocity", ConstantVectorSource(np.zeros(2)))
        desired = builder.AddNamedSystem("desired_state", Multiplexer([2, 2]))
        builder.Connect(clip.get_output_port(), desired.get_input_port(0))
        builder.Connect(zero_velocity.get_output_port(), desired.get_input_port(1))
        builder.Connect(desired.get_output_port(), plant.get_desired_state_input_port(robot))
        builder.ExportInput(clip.get_input_port(), "action")
        observation = builder.AddNamedSystem(
            "observation", PlanarObservation(plant, self.object_body, self.pusher_body, proprio_dim)
        )
        builder.Connect(plant.get_body_poses_output_port(), observation.get_input_port())
        self.cameras = cameras
        self.diagram: Diagram = export_observations_and_build(builder, plant, scene_graph, scenario, observation,
                                                              cameras=cameras, meshcat=meshcat)

        markers = box_footprints(plant, scene_graph, task["marker_model"], world=True)
        self.table = box_footprints(plant, scene_graph, "table", world=True)["top"]
        self.object_footprint = shapely.union_all(
            list(box_footprints(plant, scene_graph, task["object_model"], world=False).values())
        )
        self._rest_height = _resting_height(plant, scene_graph, self.object_body)
        self._setup_task(markers)

    def _setup_task(self, markers: dict[str, shapely.Polygon]) -> None:
        raise NotImplementedError

    def _check_mode(self, mode: str) -> None:
        if mode not in self.spec.modes:
            raise ValueError(f"{self.spec.name} has modes {self.spec.modes}, not {mode!r}")

    # ---- initial conditions -------------------------------------------------------------------
    def set_initial_condition(self, root_context: Context, ic: PlanarInitialCondition) -> None:
        plant_context = self.plant.GetMyMutableContextFromRoot(root_context)
        X_WO = RigidTransform(
            RollPitchYaw(0, 0, ic.object_yaw), [ic.object_xy[0], ic.object_xy[1], self._rest_height]
        )
        self.plant.SetFreeBodyPose(plant_context, self.object_body, X_WO)
        self.plant.SetFreeBodySpatialVelocity(plant_context, self.object_body, _zero_spatial_velocity())
        for joint, value in zip(self._joints, ic.robot_xy):
            joint.set_translation(plant_context, value)
            joint.set_translation_rate(plant_context, 0.0)

    def initial_action(self, ic: PlanarInitialCondition) -> np.ndarray:
        return np.asarray(ic.robot_xy, dtype=float)

    def prepare_action(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        clipped = self.workspace.clip(action)
        return clipped, not np.array_equal(clipped, action)

    # ---- task logic ----------------------------------------------------------------------------
    def object_polygon(self, state: np.ndarray) -> shapely.Polygon:
        return place(self.object_footprint, state[0], state[1], state[2])

    def update_monitor(self, monitor, t: float, obs: dict) -> None:
        state = obs["state"]
        dropped = not self.table.contains(shapely.Point(state[0], state[1]))
        self._update(monitor, t, self.object_polygon(state), state, dropped)


class PushTScene(PushScene):
    """push-T: push the T block until it covers `success_fraction` of the goal region (the marker
    model's boxes). The proprio is (x, y, yaw), the yaw being 0 for the round pusher."""

    PROPRIO_DIM = 3

    def _setup_task(self, markers):
        self.goal = shapely.union_all(list(markers.values()))
        X_WG = self.plant.EvalBodyPoseInWorld(self.plant.CreateDefaultContext(), model_body(self.plant, "goal"))
        self.goal_pose = (*X_WG.translation()[:2], yaw_of(X_WG.rotation().matrix()))

    def sample_initial_condition(self, rng: np.random.Generator, mode: str) -> PlanarInitialCondition:
        self._check_mode(mode)
        p = self.params
        for _ in range(1000):
            xy = [rng.uniform(*p["spawn_region"]["x"]), rng.uniform(*p["spawn_region"]["y"])]
            yaw = rng.uniform(-np.pi, np.pi)
            poly = place(self.object_footprint, xy[0], xy[1], yaw)
            if poly.intersection(self.goal).area / self.goal.area <= p["goal_clearance"] and not poly.buffer(
                0.02
            ).contains(shapely.Point(p["start_xy"])):
                break
        return PlanarInitialCondition(mode, tuple(xy), float(yaw), tuple(p["start_xy"]))

    def new_monitor(self, mode: str) -> CoverageMonitor:
        return CoverageMonitor(goal=self.goal, fraction=float(self.params["success_fraction"]), mode=mode)

    def _update(self, monitor, t, polygon, state, dropped) -> None:
        monitor.update(t, object_polygon=polygon, dropped=dropped)


class PushReturnScene(PushScene):
    """push-and-return: spawn at one of the spawn markers, push to the center marker, visit neutral,
    push back to the marker the block came from."""

    def _setup_task(self, markers):
        task = self.params
        self.spawn_markers = {mode: markers[name] for mode, name in task["spawn_markers"].items()}
        self.center_marker = markers[task["center_marker"]]
        self.neutral_xy = np.array(task["neutral_xy"], dtype=float)

    def sample_initial_condition(self, rng: np.random.Generator, mode: str) -> PlanarInitialCondition:
        self._check_mode(mode)
        p = self.params
        center = self.spawn_markers[mode].centroid
        noise = p["spawn_position_noise"]
        xy = (center.x + rng.uniform(-noise, noise), center.y + rng.uniform(-noise, noise))
        yaw = np.deg2rad(p.get("spawn_yaw_deg", 0.0) + rng.uniform(-p["spawn_yaw_noise_deg"], p["spawn_yaw_noise_deg"]))
        return PlanarInitialCondition(mode, xy, float(yaw), tuple(p["start_xy"]))

    def new_monitor(self, mode: str) -> MemoryTaskMonitor:
        return MemoryTaskMonitor(mode=mode)

    def robot_and_command(self, frames: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Robot positions, commands and the neutral configuration of a recorded episode."""
        return frames["state"][:, 3:5], frames["action"], self.neutral_xy

    def _update(self, monitor, t, polygon, state, dropped) -> None:
        fraction = float(self.params["at_marker_fraction"])
        at_spawn = next(
            (mode for mode, marker in self.spawn_markers.items() if overlap_fraction(polygon, marker) >= fraction),
            None)
        monitor.update(
            t,
            at_center=overlap_fraction(polygon, self.center_marker) >= fraction,
            at_spawn=at_spawn,
            at_neutral=bool(np.linalg.norm(state[3:5] - self.neutral_xy) <= self.params["neutral_tolerance"]),
            dropped=dropped,
        )


def _resting_height(plant: MultibodyPlant, scene_graph, body) -> float:
    """Height of a body's origin above the table when it rests on its lowest collision spheres."""
    from pydrake.geometry import Role, Sphere

    inspector = scene_graph.model_inspector()
    bottoms = [
        inspector.GetPoseInFrame(g).translation()[2] - inspector.GetShape(g).radius()
        for g in inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(body.index()), Role.kProximity)
        if isinstance(inspector.GetShape(g), Sphere)
    ]
    if not bottoms:
        raise ValueError(f"{body.name()} has no collision spheres to rest on")
    return -min(bottoms)


def _zero_spatial_velocity():
    from pydrake.multibody.math import SpatialVelocity

    return SpatialVelocity(np.zeros(3), np.zeros(3))
