"""The deploy diagram and the evaluation diagram hold the same `DiffusionPolicySystem` class and, fed
the same observations, give the same actions.

The evaluation side is `ClosedLoop` (eval/runner.py) on the grasp-and-return scene with its
cameras; the frames its policy system reads are recorded. The deploy side gets the *same* frames
the way hardware delivers them: joint positions in IIWA_STATUS, the opening in SCHUNK_WSG_STATUS,
images as lcmt_image_array on the camera channels (an in-process memq:// LCM bus), so the check
covers the decoders and the forward kinematics that rebuild proprio, not only the policy class.
"""

import numpy as np
import pytest

import torch  # noqa: E402
from pydrake.lcm import DrakeLcm  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402

from lcdp.envs.arm_control import EndEffectorController  # noqa: E402
from lcdp.eval.config import PolicySpec
from lcdp.eval.policy_systems import make_policy_factory  # noqa: E402
from lcdp.eval.hardware import channels as ch  # noqa: E402
from lcdp.eval.hardware.deploy_diagram import DeployOptions, build_deploy_diagram  # noqa: E402
from lcdp.eval.runner import ClosedLoop  # noqa: E402
from lcdp.policy.system import DiffusionPolicySystem  # noqa: E402
from lcdp.tests.helpers import (  # noqa: E402
    image_array_message, iiwa_status_message, tiny_checkpoint, wsg_status_message)

torch.set_num_threads(1)
TICKS, SEED = 12, 11


def test_deploy_and_eval_give_the_same_actions(tmp_path):
    ckpt = tiny_checkpoint(tmp_path / "tiny", obs="image", context=2, spread=0.06)
    factory = make_policy_factory(PolicySpec(kind="checkpoint", ckpt=str(ckpt)), "grasp-return")

    # ---- evaluation diagram: record the frames and the actions ---------------------------------
    loop = ClosedLoop("grasp-return", factory, cameras=True)
    scene, period = loop.scene, loop.scene.control_period
    ic = scene.sample_initial_condition(np.random.default_rng(5), "left")
    loop.context.SetTime(0.0)
    scene.set_initial_condition(loop.context, ic)
    eval_ctx = loop.policy.GetMyMutableContextFromRoot(loop.context)
    loop.policy.reset_trial(eval_ctx, seed=SEED, initial_action=scene.initial_action(ic))
    frames, robot = [], []
    scene_system = loop.diagram.GetSubsystemByName("scene")

    def on_frame(frame):  # the robot's joints at the frame, for the deploy side's IIWA_STATUS
        frames.append(frame)
        state = np.asarray(scene_system.GetOutputPort("state").Eval(scene_system.GetMyContextFromRoot(loop.context)))
        robot.append((state[9:16].copy(), float(state[16])))

    loop.policy.on_frame = on_frame
    eval_actions = []
    loop.simulator.Initialize()
    for k in range(TICKS):
        loop.simulator.AdvanceTo((k + 0.5) * period)  # tick k has run
        eval_actions.append(np.array(loop.policy.GetOutputPort("action").Eval(eval_ctx)))
    assert len(frames) == TICKS
    # The arm really moved, so the frames differ (the comparison is not of a static scene).
    assert np.abs(frames[-1]["proprio"] - frames[0]["proprio"]).max() > 1e-3

    # ---- deploy diagram on an in-process bus, fed the same frames as hardware would ------------
    lcm = DrakeLcm(f"memq://lcdp_equivalence_{id(tmp_path)}")
    deploy = build_deploy_diagram(factory(scene), scene, lcm, DeployOptions(status_timeout=60, camera_timeout=60))
    assert type(deploy.policy) is type(loop.policy) is DiffusionPolicySystem
    simulator = Simulator(deploy.diagram)
    root = simulator.get_mutable_context()
    ctx = deploy.contexts(root)
    q0, w0 = robot[0]
    ctx["controller"].SetDiscreteState(EndEffectorController.initial_state(q0, w0))
    deploy.policy.reset_trial(ctx["policy"], seed=SEED, initial_action=scene.initial_action(ic))
    deploy.safety.initialize(ctx["safety"], q0, w0)
    seen = []
    deploy.policy.on_frame = seen.append

    def publish(k):
        q, w = robot[k]
        lcm.Publish(ch.IIWA_STATUS, iiwa_status_message(q, k))
        lcm.Publish(ch.WSG_STATUS, wsg_status_message(w, k))
        for camera in ("overhead", "wrist"):
            lcm.Publish(ch.camera_channel(camera), image_array_message(frames[k][f"{camera}_image"], camera, k))

    publish(0)
    lcm.HandleSubscriptions(0)
    simulator.Initialize()  # the subscribers copy the messages already received
    deploy_actions = []
    for k in range(TICKS):
        if k > 0:
            publish(k)
        simulator.AdvanceTo((k + 0.5) * period)
        deploy_actions.append(np.array(deploy.policy.GetOutputPort("action").Eval(ctx["policy"])))

    assert len(seen) == TICKS
    for k in range(TICKS):
        for camera in ("overhead", "wrist"):
            np.testing.assert_array_equal(seen[k][f"{camera}_image"], frames[k][f"{camera}_image"])
        # proprio: the scene measures the grasp frame on the full plant; deploy by FK of the arm model
        np.testing.assert_allclose(seen[k]["proprio"], frames[k]["proprio"], atol=1e-6)
    np.testing.assert_allclose(np.array(deploy_actions), np.array(eval_actions), atol=1e-5)
    assert np.abs(np.diff(np.array(eval_actions), axis=0)).max() > 1e-4  # actions change over time
