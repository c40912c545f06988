"""Both sides of the hardware interface are built from the task's scenario and scene, never from a
copy of their constants: a deployable task with a scenario file of its own (as a plugin would
register it) gets its own cell in `lcdp sim-robot` and its own dims and controller in `lcdp deploy`."""

import dataclasses

import numpy as np
import pytest

from pydrake.lcm import DrakeLcm  # noqa: E402

import lcdp.envs  # noqa: E402
from lcdp.eval.config import PolicySpec
from lcdp.eval.policy_systems import make_policy_factory  # noqa: E402
from lcdp.eval.hardware.deploy_diagram import build_deploy_diagram  # noqa: E402
from lcdp.eval.hardware.sim_diagram import build_sim_robot  # noqa: E402
from lcdp.eval.hardware.deployable import deployable_task  # noqa: E402


@pytest.fixture
def moved_task(tmp_path):
    """grasp-return with its brick's default pose moved to the other mat, from a scenario file in tmp_path."""
    base = lcdp.envs.get_task("grasp-return")
    text = base.scenario_path().read_text()
    moved = text.replace("translation: [0.55, 0.20, 0.029]", "translation: [0.55, -0.20, 0.029]")
    assert moved != text
    path = tmp_path / "grasp_return_moved.yaml"
    path.write_text(moved)
    return dataclasses.replace(base, name="grasp-return-moved", scenario=str(path))


def test_sim_robot_builds_the_cell_of_the_tasks_scenario(moved_task):
    robot = build_sim_robot(moved_task, DrakeLcm("memq://lcdp_cell_test"), cameras=False)
    assert robot.scene.spec.name == "grasp-return-moved"
    context = robot.plant.CreateDefaultContext()
    np.testing.assert_allclose(robot.plant.EvalBodyPoseInWorld(context, robot.brick_body).translation(),
                               [0.55, -0.20, 0.029])
    # The scenario's `model_drivers:` (read into envs.scene.Scenario) became Drake's drivers.
    names = [system.get_name() for system in robot.diagram.GetSystems()]
    assert "iiwa_iiwa_command_subscriber" in names and "wsg_wsg_command_subscriber" in names
    assert "wsg_wsg_status_publisher" in names and "iiwa_iiwa_status_publisher" in names


def test_deploy_diagram_takes_dims_and_controller_from_the_scene(moved_task):
    scene = moved_task.make_scene(cameras=False)
    system = make_policy_factory(PolicySpec(kind="expert"), "grasp-return")(scene)
    deploy = build_deploy_diagram(system, scene, DrakeLcm("memq://lcdp_cell_test_deploy"))
    dims = scene.spec.dims
    assert deploy.proprio.get_output_port().size() == dims["proprio"]
    assert deploy.diagram.GetSubsystemByName("privileged_state").get_output_port().size() == dims["state"]
    assert deploy.controller is not scene.controller and deploy.controller.ik is scene.controller.ik
    for name in ("box_lo", "box_hi"):
        np.testing.assert_array_equal(getattr(deploy.controller, name), getattr(scene.controller, name))
    assert (deploy.controller.width_lo, deploy.controller.width_hi) == scene.width_range
    assert deploy.controller.projection_tolerance == scene.controller.projection_tolerance
    assert deploy.n_joints == 7


def test_only_deployable_tasks_are_accepted():
    assert deployable_task("grasp-return", "deploy").deployable
    for name in lcdp.envs.TASKS.names(lambda task: not task.deployable):
        with pytest.raises(ValueError, match="no hardware counterpart"):
            deployable_task(name, "deploy")
    with pytest.raises(ValueError, match="unknown task"):
        deployable_task("no-such-task", "sim-robot")
