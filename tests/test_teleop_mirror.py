"""Mirroring a saved push-return demo: replayed from the mirrored initial state, re-rendered, kept if it succeeds.

The demo is driven through the teleop session by the scripted expert (a scripted input source that
sends absolute targets), so it is recorded exactly as a keyboard demo is, without a browser.

Tolerances: the mirrored replay's privileged states equal the reflection of the original's within
1 mm in position (object and pusher) and 0.02 rad in the block's yaw. The contact simulation is not
bitwise mirror-symmetric, so round-off grows a little during the pushes: over expert demos of seeds
1, 3, 4, 5, 7 the largest differences measured were 0.25 mm and 0.0073 rad (seed 3 happens to be
exact to 1e-5). The re-rendered overhead images equal the original's flipped left-right (the
overhead camera sits on the symmetry plane x = 0, looking straight down) up to shading: mean
absolute difference below 3 grey levels.
"""

import numpy as np

import lcdp.envs as envs
from lcdp.datagen.dataset import Dataset, DatasetWriter
from lcdp.datagen.experts.push_return import PushReturnExpert
from lcdp.envs.mirror import mirror_action, mirror_proprio, mirror_state
from lcdp.teleop import bindings as B
from lcdp.teleop.inputs import InputFrame, ScriptedInput
from lcdp.teleop.mapping import PlanarMapping
from lcdp.teleop.mirroring import Mirrorer
from lcdp.teleop.session import FastClock, TeleopSession

POSITION_TOL = 1e-3  # m
YAW_TOL = 0.02  # rad
IMAGE_TOL = 3.0


def test_saved_successful_demo_is_mirrored_reflected_and_kept(tmp_path):
    env = envs.make("push-return", cameras=True)
    expert = PushReturnExpert(env.scene)
    saved = {"sent": False}

    def expert_input(k, obs):
        if session.state == "over":  # the monitor ended the episode: the operator presses Enter
            saved["sent"] = True
            return InputFrame(commands={B.SAVE: 1})
        if k == 0:
            expert.reset(session.ic, np.random.default_rng([7, 1]))
        return InputFrame(target=expert.act(obs))

    writer = DatasetWriter(tmp_path / "d.zarr", {**env.spec.to_meta(), "images": True})
    lines = []
    task = envs.TASKS["push-return"]
    session = TeleopSession(env, writer, ScriptedInput(fn=expert_input), PlanarMapping.for_scene(env.scene), seed=7,
                            mode="left", mirrorer=Mirrorer(task, task.mirror_for(env.scene)),
                            log=lines.append, clock=FastClock())
    for _ in range(600):
        session.tick()
        if saved["sent"]:
            break
    assert saved["sent"], "the expert demo did not end"

    ds = Dataset(tmp_path / "d.zarr")
    assert ds.n_episodes == 2 and ds.sources() == ["teleop", "mirror"] and ds.modes() == ["left", "right"]
    original, mirrored = ds.episode(0), ds.episode(1)
    m0, m1 = ds.episode_meta(0), ds.episode_meta(1)
    assert m0.task_success and m1.task_success and m1.mirror_of == 0 and m1.seed == m0.seed == 7
    assert [e["event"] for e in m1.info["events"]] == ["center", "neutral", "returned"]
    assert len(mirrored["action"]) == len(original["action"])
    np.testing.assert_array_equal(mirrored["action"], mirror_action(original["action"]))
    diff = np.abs(mirrored["state"] - mirror_state(original["state"]))
    assert diff[:, [0, 1, 3, 4]].max() < POSITION_TOL and diff[:, 2].max() < YAW_TOL, diff.max(axis=0)
    np.testing.assert_allclose(mirrored["proprio"], mirror_proprio(original["proprio"]), atol=POSITION_TOL)
    # Re-rendered, not copied: the overhead view of the mirror is the original's, flipped left-right.
    flipped = original["overhead_image"][:, :, ::-1].astype(float)
    assert not np.array_equal(mirrored["overhead_image"], original["overhead_image"])
    assert np.abs(mirrored["overhead_image"].astype(float) - flipped).mean() < IMAGE_TOL
    assert any(line.startswith("mirror: episode 0 mirrored into mode right succeeded; kept as episode 1")
               for line in lines)

