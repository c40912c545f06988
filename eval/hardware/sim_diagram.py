"""The robot side in simulation (`lcdp sim-robot`): the grasp-and-return cell behind Drake's drivers.

    LcmInterfaceSystem(DrakeLcm(url))   pumps the drivers' subscriptions
    IIWA_COMMAND ─▶ IiwaDriver (position_only, SimIiwaDriver: inverse-dynamics position control
                    of the arm with the gripper's inertia) ─▶ plant ─▶ IIWA_STATUS (200 Hz)
    SCHUNK_WSG_COMMAND ─▶ SchunkWsgDriver (SchunkWsgPositionController) ─▶ plant ─▶ SCHUNK_WSG_STATUS
    RgbdSensor per camera (ApplyCameraConfig, 10 Hz) ─▶ DRAKE_RGBD_CAMERA_IMAGES_<name> (lcmt_image_array)
    GraspObservation (the scene's) ─▶ `state`, `proprio` for the task monitor (read by the CLI loop)
                                  ─▶ brick pose (9) ─▶ LcmScopeSystem ─▶ LCDP_BRICK_STATE (10 Hz)

The drivers, the cameras and the models are those of models/scenarios/grasp_return.yaml (its
`model_drivers:` and `cameras:`), applied with ApplyDriverConfigs / ApplyCameraConfig exactly as
the manipulation course's hardware station does; only the plant's own PD controllers and the
scene's diff-IK controller (envs/grasping.py) are absent: that part now runs in `lcdp deploy`.
"""

# (no `from __future__ import annotations`: yaml_load_typed reads the dataclass's real types)
import typing
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.geometry import MakeRenderEngineVtk, RenderEngineVtkParams
from pydrake.manipulation import ApplyDriverConfigs, IiwaDriver, SchunkWsgDriver, ZeroForceDriver
from pydrake.multibody.parsing import ModelDirective, ModelDirectives, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmBuses, LcmInterfaceSystem, LcmScopeSystem
from pydrake.systems.primitives import MatrixGain
from pydrake.systems.sensors import ApplyCameraConfig, CameraConfig

from lcdp.envs.grasping import GraspObservation, GraspScene
from lcdp.envs.scene import RENDERER_NAME, make_parser
from lcdp.eval.hardware import channels as ch
from lcdp.models import scenario_path


@dataclass
class StationScenario:
    """The scenario YAML with its driver section (envs/scene.Scenario leaves `model_drivers` out)."""

    directives: typing.List[ModelDirective] = field(default_factory=list)
    plant_config: MultibodyPlantConfig = field(default_factory=MultibodyPlantConfig)
    cameras: typing.Mapping[str, CameraConfig] = field(default_factory=dict)
    model_drivers: typing.Mapping[str, typing.Union[IiwaDriver, SchunkWsgDriver, ZeroForceDriver]] = field(
        default_factory=dict)


def load_station_scenario(name: str = "grasp_return") -> StationScenario:
    return yaml_load_typed(schema=StationScenario, filename=str(scenario_path(name)),
                           allow_yaml_with_no_schema=True)


@dataclass
class SimRobot:
    diagram: object
    plant: object
    scene: GraspScene  # task logic (places, monitor, initial conditions); its own diagram is unused
    observation: GraspObservation
    brick_body: object
    lcm: object
    cameras: list[str]

    def set_initial_condition(self, root_context, ic) -> None:
        plant, scene = self.plant, self.scene
        context = plant.GetMyMutableContextFromRoot(root_context)
        plant.SetFreeBodyPose(context, self.brick_body, scene.brick_rest_pose(ic.brick_xy, ic.brick_yaw, scene.mat_z))
        plant.SetFreeBodySpatialVelocity(context, self.brick_body, SpatialVelocity(np.zeros(3), np.zeros(3)))
        arm, wsg = plant.GetModelInstanceByName("iiwa"), plant.GetModelInstanceByName("wsg")
        plant.SetPositions(context, arm, np.asarray(ic.q_arm, float))
        plant.SetVelocities(context, arm, np.zeros(7))
        plant.SetPositions(context, wsg, [-ic.gripper_width / 2, ic.gripper_width / 2])
        plant.SetVelocities(context, wsg, np.zeros(2))

    def observe(self, root_context) -> dict:
        context = self.observation.GetMyContextFromRoot(root_context)
        return {name: np.asarray(self.observation.GetOutputPort(name).Eval(context))
                for name in ("proprio", "state")}


def build_sim_robot(lcm, *, cameras: bool = True, meshcat=None, scenario_name: str = "grasp_return") -> SimRobot:
    scenario = load_station_scenario(scenario_name)
    scene = GraspScene(scenario_name, cameras=False)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    added = ProcessModelDirectives(ModelDirectives(directives=scenario.directives), make_parser(plant))
    plant.Finalize()

    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    buses = LcmBuses()
    buses.Add("default", lcm)  # the same DrakeLcm the interface system above pumps
    drivers = dict(scenario.model_drivers)
    for name, driver in drivers.items():
        if getattr(driver, "lcm_bus", "default") != "default":
            raise ValueError(f"driver {name!r} uses LCM bus {driver.lcm_bus!r}; sim-robot has only 'default'")
    ApplyDriverConfigs(driver_configs=drivers, sim_plant=plant, models_from_directives=added,
                       lcm_buses=buses, builder=builder)

    camera_names = []
    if cameras:
        scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL")))
        for config in scenario.cameras.values():
            ApplyCameraConfig(config=config, builder=builder, plant=plant, scene_graph=scene_graph, lcm=lcm)
            camera_names.append(config.name)

    task = scene.params
    arm = plant.GetModelInstanceByName(task["robot_model"])
    wsg = plant.GetModelInstanceByName(task["gripper_model"])
    brick_body = plant.GetBodyByName(task["object_model"], plant.GetModelInstanceByName(task["object_model"]))
    arm_joints = [plant.GetJointByName(f"iiwa_joint_{k}", arm) for k in range(1, 8)]
    left = plant.GetJointByName("left_finger_sliding_joint", wsg)
    right = plant.GetJointByName("right_finger_sliding_joint", wsg)
    G = plant.GetFrameByName("grasp_frame", wsg)
    observation = builder.AddNamedSystem("observation", GraspObservation(
        plant, brick_body, plant.GetBodyByName("body", wsg), G.GetFixedPoseInBodyFrame(),
        [j.position_start() for j in arm_joints], (left.position_start(), right.position_start())))
    builder.Connect(plant.get_body_poses_output_port(), observation.GetInputPort("body_poses"))
    builder.Connect(plant.get_state_output_port(), observation.GetInputPort("plant_state"))
    select = builder.AddNamedSystem("brick_pose", MatrixGain(np.eye(ch.BRICK_STATE_DIM, 17)))
    builder.Connect(observation.GetOutputPort("state"), select.get_input_port())
    LcmScopeSystem.AddToBuilder(builder, lcm, select.get_output_port(), ch.BRICK_STATE, scene.control_period)
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer

        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name("lcdp_sim_robot")
    return SimRobot(diagram, plant, scene, observation, brick_body, lcm, camera_names)
