"""The robot side in simulation (`lcdp sim-robot`): a deployable task's cell (grasp-and-return's) behind Drake's drivers.

    LcmInterfaceSystem(DrakeLcm(url))   pumps the drivers' subscriptions
    IIWA_COMMAND ─▶ IiwaDriver (position_only, SimIiwaDriver: inverse-dynamics position control
                    of the arm with the gripper's inertia) ─▶ plant ─▶ IIWA_STATUS (200 Hz)
    SCHUNK_WSG_COMMAND ─▶ SchunkWsgDriver (SchunkWsgPositionController) ─▶ plant ─▶ SCHUNK_WSG_STATUS
    RgbdSensor per camera (ApplyCameraConfig, 10 Hz) ─▶ DRAKE_RGBD_CAMERA_IMAGES_<name> (lcmt_image_array)
    GraspObservation (the scene's) ─▶ `state`, `proprio` for the task monitor (read by the CLI loop)
                                  ─▶ brick pose (9) ─▶ LcmScopeSystem ─▶ LCDP_BRICK_STATE (10 Hz)

The drivers, the cameras and the models are those of the task's scenario YAML (the TaskDef's
`scenario`: its `directives:`, `model_drivers:` and `cameras:`, read into envs/scene.Scenario, the
one scenario schema), applied with ApplyDriverConfigs / ApplyCameraConfig exactly as the
manipulation course's hardware station does; only the plant's own PD controllers and the scene's
diff-IK controller (envs/arm_control.py) are absent: that part runs in `lcdp deploy`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import MakeRenderEngineVtk, RenderEngineVtkParams
from pydrake.manipulation import ApplyDriverConfigs
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.parsing import ModelDirectives, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmBuses, LcmInterfaceSystem, LcmScopeSystem
from pydrake.systems.primitives import MatrixGain
from pydrake.systems.sensors import ApplyCameraConfig

from lcdp.envs import TaskDef
from lcdp.envs.grasping import GraspObservation, GraspScene
from lcdp.envs.scene import RENDERER_NAME, load_scenario, make_parser
from lcdp.eval.hardware import channels as ch


@dataclass
class SimRobot:
    diagram: object
    plant: object
    scene: GraspScene  # task logic (places, monitor, initial conditions); its own diagram is unused
    observation: GraspObservation
    brick_body: object
    arm: object  # model instances of the arm and the gripper in `plant`
    wsg: object
    lcm: object
    cameras: list[str]

    def set_initial_condition(self, root_context, ic) -> None:
        plant, scene = self.plant, self.scene
        context = plant.GetMyMutableContextFromRoot(root_context)
        plant.SetFreeBodyPose(context, self.brick_body, scene.brick_rest_pose(ic.brick_xy, ic.brick_yaw, scene.mat_z))
        plant.SetFreeBodySpatialVelocity(context, self.brick_body, SpatialVelocity(np.zeros(3), np.zeros(3)))
        plant.SetPositions(context, self.arm, np.asarray(ic.q_arm, float))
        plant.SetVelocities(context, self.arm, np.zeros(len(ic.q_arm)))
        plant.SetPositions(context, self.wsg, [-ic.gripper_width / 2, ic.gripper_width / 2])
        plant.SetVelocities(context, self.wsg, np.zeros(2))

    def observe(self, root_context) -> dict:
        context = self.observation.GetMyContextFromRoot(root_context)
        return {name: np.asarray(self.observation.GetOutputPort(name).Eval(context))
                for name in ("proprio", "state")}


def build_sim_robot(task: TaskDef, lcm, *, cameras: bool = True, meshcat=None) -> SimRobot:
    """The cell of `task` (a deployable TaskDef) behind Drake's LCM drivers on `lcm`."""
    scene = task.make_scene(cameras=False)
    scenario, _, packages = load_scenario(task.scenario_path())
    builder = DiagramBuilder()
    # (as envs.scene.add_plant, keeping the directives' model infos, which the drivers need)
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    added = ProcessModelDirectives(ModelDirectives(directives=scenario.directives), make_parser(plant, packages))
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

    params = scene.params
    arm = plant.GetModelInstanceByName(params["robot_model"])
    wsg = plant.GetModelInstanceByName(params["gripper_model"])
    brick_body = plant.GetBodyByName(params["object_model"], plant.GetModelInstanceByName(params["object_model"]))
    arm_joints = [plant.GetJointByName(f"iiwa_joint_{k}", arm) for k in range(1, 8)]
    left = plant.GetJointByName("left_finger_sliding_joint", wsg)
    right = plant.GetJointByName("right_finger_sliding_joint", wsg)
    G = plant.GetFrameByName("grasp_frame", wsg)
    observation = builder.AddNamedSystem("observation", GraspObservation(
        plant, brick_body, plant.GetBodyByName("body", wsg), G.GetFixedPoseInBodyFrame(),
        [j.position_start() for j in arm_joints], (left.position_start(), right.position_start())))
    builder.Connect(plant.get_body_poses_output_port(), observation.GetInputPort("body_poses"))
    builder.Connect(plant.get_state_output_port(), observation.GetInputPort("plant_state"))
    select = builder.AddNamedSystem("brick_pose", MatrixGain(np.eye(ch.BRICK_STATE_DIM, scene.spec.dims["state"])))
    builder.Connect(observation.GetOutputPort("state"), select.get_input_port())
    LcmScopeSystem.AddToBuilder(builder, lcm, select.get_output_port(), ch.BRICK_STATE, scene.control_period)
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer

        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    diagram = builder.Build()
    diagram.set_name("lcdp_sim_robot")
    return SimRobot(diagram, plant, scene, observation, brick_body, arm, wsg, lcm, camera_names)
