"""Scenario files and the Drake building blocks every scene shares.

A scenario YAML (in `models/scenarios/`) holds model directives, the plant configuration, the
camera configurations and a `task:` block of task constants; it follows the "manipulation"
course's station style.
"""


import dataclasses
import typing
from pathlib import Path

import numpy as np
import shapely
from pydrake.geometry import (
    Box,
    MakeRenderEngineVtk,
    RenderEngineVtkParams,
    Role,
    SceneGraph,
)
from pydrake.common.yaml import yaml_load_file, yaml_load_typed
from pydrake.manipulation import IiwaDriver, SchunkWsgDriver, ZeroForceDriver
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import ModelDirective, ModelDirectives, Parser, ProcessModelDirectives
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraConfig, RgbdSensor

from lcdp.models import MODELS_DIR, scenario_path

RENDERER_NAME = "vtk"


@dataclasses.dataclass
class Scenario:
    """The Drake part of a scenario YAML. `model_drivers` (the hardware station's driver configs,
    applied with ApplyDriverConfigs) is read only by `lcdp sim-robot`; the scenes drive their plant
    themselves."""

    directives: typing.List[ModelDirective] = dataclasses.field(default_factory=list)
    plant_config: MultibodyPlantConfig = dataclasses.field(default_factory=MultibodyPlantConfig)
    cameras: typing.Mapping[str, CameraConfig] = dataclasses.field(default_factory=dict)
    model_drivers: typing.Mapping[str, typing.Union[IiwaDriver, SchunkWsgDriver, ZeroForceDriver]] = (
        dataclasses.field(default_factory=dict))


def load_scenario(name_or_path: str | Path) -> tuple[Scenario, dict, list[str]]:
    """The typed scenario, its raw `task:` block, and the package.xml files its models may need
    besides lcdp's own. A name is looked up in lcdp's models/scenarios/; anything with a suffix is a path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = scenario_path(str(name_or_path))
    if not path.is_file():
        raise FileNotFoundError(f"no scenario file {path}")
    scenario = yaml_load_typed(schema=Scenario, filename=str(path), allow_yaml_with_no_schema=True)
    task = yaml_load_file(str(path)).get("task")
    if not isinstance(task, dict):
        raise ValueError(f"{path}: a scenario needs a `task:` block of task constants")
    return scenario, task, [str(p) for p in _package_xmls(path)]


def _package_xmls(scenario_file: Path) -> list[Path]:
    """package.xml files beside a scenario file or one folder up (a plugin's own models), besides lcdp's."""
    found = []
    for folder in (scenario_file.parent, scenario_file.parent.parent):
        xml = folder / "package.xml"
        if xml.is_file() and xml.resolve() != (MODELS_DIR / "package.xml").resolve():
            found.append(xml)
    return found


def make_parser(plant: MultibodyPlant, packages: list[str] = ()) -> Parser:
    """A parser that resolves `package://lcdp/...` (and the packages of a plugin's scenario)."""
    parser = Parser(plant)
    parser.package_map().Add("lcdp", str(MODELS_DIR))
    for xml in packages:
        parser.package_map().AddPackageXml(xml)
    return parser


def add_plant(builder: DiagramBuilder, scenario: Scenario, packages: list[str] = ()) -> tuple[MultibodyPlant, SceneGraph]:
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    ProcessModelDirectives(ModelDirectives(directives=scenario.directives), make_parser(plant, packages))
    return plant, scene_graph


def start_diagram(scenario: Scenario, packages: list[str] = ()) -> tuple[DiagramBuilder, MultibodyPlant, SceneGraph]:
    """A builder holding the scenario's plant, finalized, and its scene graph: how every scene starts."""
    builder = DiagramBuilder()
    plant, scene_graph = add_plant(builder, scenario, packages)
    plant.Finalize()
    return builder, plant, scene_graph


def tick_offset(plant: MultibodyPlant, task: dict) -> float:
    """Seconds after each multiple of the control period at which a scene's policy ticks (observes, and
    its controller takes the new action): `task.tick_offset_plant_steps` plant steps, default 0.

    At an offset of 0 a tick falls on a plant step in exact arithmetic but not always in floating
    point (73 * 0.1 != 1460 * 0.005): at some ticks the plant steps once more before the observation,
    or once before the controller's update, than at others, a 5 ms jump of what is observed or
    commanded that depends on the tick's absolute time. Half a plant step keeps every tick away from
    every plant step, so what happens at a tick does not depend on when in the episode it comes."""
    return plant.time_step() * float(task.get("tick_offset_plant_steps", 0.0))


def scene_tick_offset(scene) -> float:
    """A scene's `tick_offset` (seconds), 0 for a scene that declares none (e.g. a plugin's)."""
    return float(getattr(scene, "tick_offset", 0.0))


def model_body(plant: MultibodyPlant, model: str):
    """The body named like its model instance (a scenario's object models: `brick`, `block`, ...)."""
    return plant.GetBodyByName(model, plant.GetModelInstanceByName(model))


def add_cameras(
    builder: DiagramBuilder,
    plant: MultibodyPlant,
    scene_graph: SceneGraph,
    cameras: dict[str, CameraConfig],
) -> dict[str, RgbdSensor]:
    """RgbdSensors that render when their output is evaluated (no sampling, no LCM).

    `ApplyCameraConfig` would add a sampled sensor (one frame of latency at the policy rate) and an
    LCM publisher; the scenes want the image of the state they are observed in.
    """
    if not scene_graph.HasRenderer(RENDERER_NAME):
        scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams(backend="EGL")))
    sensors = {}
    for name, config in cameras.items():
        color, depth = config.MakeCameras()
        parent = config.X_PB.base_frame or "world"
        frame = plant.world_frame() if parent == "world" else _frame_by_scoped_name(plant, parent)
        X_PB = config.X_PB.GetDeterministicValue()
        X_BodyB = frame.GetFixedPoseInBodyFrame() @ X_PB
        sensor = builder.AddNamedSystem(
            f"{name}_camera",
            RgbdSensor(plant.GetBodyFrameIdOrThrow(frame.body().index()), X_BodyB, color, depth),
        )
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
        sensors[name] = sensor
    return sensors


def _frame_by_scoped_name(plant: MultibodyPlant, scoped: str):
    model, _, frame = scoped.partition("::")
    return plant.GetFrameByName(frame, plant.GetModelInstanceByName(model))


def rgb(image) -> np.ndarray:
    """Drake's ImageRgba8U as a uint8 H x W x 3 array (a copy)."""
    return np.array(image.data[:, :, :3], dtype=np.uint8, copy=True)


def box_footprints(plant: MultibodyPlant, scene_graph: SceneGraph, model: str, *, world: bool) -> dict[str, shapely.Polygon]:
    """Footprints (xy polygons) of a model's box *visual* geometries, keyed by visual name.

    With `world=True` they are placed at the bodies' default poses (for welded markers); otherwise
    they are expressed in their body's frame (for free objects, placed later at their pose).
    """
    inspector = scene_graph.model_inspector()
    instance = plant.GetModelInstanceByName(model)
    context = plant.CreateDefaultContext()
    out = {}
    for body_index in plant.GetBodyIndices(instance):
        body = plant.get_body(body_index)
        X_WB = plant.EvalBodyPoseInWorld(context, body) if world else RigidTransform()
        frame_id = plant.GetBodyFrameIdOrThrow(body_index)
        for geometry_id in inspector.GetGeometries(frame_id, Role.kIllustration):
            shape = inspector.GetShape(geometry_id)
            if not isinstance(shape, Box):
                continue
            X_WG = X_WB @ inspector.GetPoseInFrame(geometry_id)
            hx, hy = shape.width() / 2, shape.depth() / 2
            corners = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]])
            xy = (X_WG.rotation().matrix() @ corners.T).T[:, :2] + X_WG.translation()[:2]
            name = inspector.GetName(geometry_id).split("::")[-1]
            out[name] = shapely.Polygon(xy)
    if not out:
        raise ValueError(f"model {model!r} has no box visuals to take footprints from")
    return out


def export_observations_and_build(builder: DiagramBuilder, plant: MultibodyPlant, scene_graph: SceneGraph,
                                  scenario: Scenario, observation, *, cameras: bool, meshcat=None):
    """The common end of every scene: export `proprio` and `state` from the scene's observation
    system, add and export the cameras (`<name>_image`) when asked, visualize in Meshcat when given
    one, and build the diagram."""
    builder.ExportOutput(observation.GetOutputPort("proprio"), "proprio")
    builder.ExportOutput(observation.GetOutputPort("state"), "state")
    if cameras:
        for name, sensor in add_cameras(builder, plant, scene_graph, scenario.cameras).items():
            builder.ExportOutput(sensor.color_image_output_port(), f"{name}_image")
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer

        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)
    return builder.Build()

