"""Mirroring a saved demo (push-and-return, grasp-and-return): replayed from the mirrored initial
state, re-rendered, kept if it succeeds.

The demo is driven through the teleop session by the scripted expert (a scripted input source that
sends absolute targets), so it is recorded exactly as a keyboard demo is, without a browser.

Tolerances, push-and-return: the mirrored replay's privileged states equal the reflection of the
original's within 1 mm in position (object and pusher) and 0.02 rad in the block's yaw. The contact
simulation is not bitwise mirror-symmetric, so round-off grows a little during the pushes: over
expert demos of seeds 1, 3, 4, 5, 7 the largest differences measured were 0.25 mm and 0.0073 rad
(seed 3 happens to be exact to 1e-5). The re-rendered overhead images equal the original's flipped
left-right (the overhead camera sits on the symmetry plane x = 0, looking straight down) up to
shading: mean absolute difference below 3 grey levels.

grasp-and-return: within 2 mm (brick, end effector) and 0.03 rad (brick yaw, joints); the overhead
camera sits on its symmetry plane y = 0, so its images flip left-right too.
"""

import numpy as np

import lcdp.envs as envs
from lcdp.datagen.dataset import Dataset, DatasetWriter
from lcdp.envs.mirror import mirror_action, mirror_proprio
from lcdp.teleop import bindings as B
from lcdp.teleop.inputs import InputFrame, ScriptedInput
from lcdp.teleop.mapping import mapping_for
from lcdp.teleop.mirroring import Mirrorer
from lcdp.teleop.session import FastClock, TeleopSession

POSITION_TOL = 1e-3  # m
YAW_TOL = 0.02  # rad
IMAGE_TOL = 3.0


def record_expert_demo(task_name: str, seed: int, mode: str, path):
    """One scripted demo of `task_name` recorded through a teleop session with the task's mirror;
    returns the dataset, the task's Mirror and the session's log lines."""
    task = envs.TASKS[task_name]
    env = task.make_env(cameras=True)
    expert = task.make_expert(env.scene)
    saved = {"sent": False}

    def expert_input(k, obs):
        if session.state == "over":  # the monitor ended the episode: the operator presses Enter
            saved["sent"] = True
            return InputFrame(commands={B.SAVE: 1})
        if k == 0:
            expert.reset(session.ic, np.random.default_rng([seed, 1]))
        return InputFrame(target=expert.act(obs))

    writer = DatasetWriter(path, {**env.spec.to_meta(), "images": True})
    lines = []
    mirror = task.mirror_for(env.scene)
    session = TeleopSession(env, writer, ScriptedInput(fn=expert_input), mapping_for(task.robot, env.scene),
                            seed=seed, mode=mode, mirrorer=Mirrorer(task, mirror), log=lines.append, clock=FastClock())
    for _ in range(int(task.spec.time_limit * task.spec.fps) + 2):
        session.tick()
        if saved["sent"]:
            break
    assert saved["sent"], "the expert demo did not end"
    return Dataset(path), mirror, lines


def check_mirrored_pair(ds, mirror, lines, seed):
    """Episode 0 (teleop, left) and its kept mirror, episode 1 (right); returns both episodes."""
    assert ds.n_episodes == 2 and ds.sources() == ["teleop", "mirror"] and ds.modes() == ["left", "right"]
    original, mirrored = ds.episode(0), ds.episode(1)
    m0, m1 = ds.episode_meta(0), ds.episode_meta(1)
    assert m0.task_success and m1.task_success and m1.mirror_of == 0 and m1.seed == m0.seed == seed
    assert [e["event"] for e in m1.info["events"]] == ["center", "neutral", "returned"]
    assert len(mirrored["action"]) == len(original["action"])
    np.testing.assert_array_equal(mirrored["action"], mirror.action(original["action"]))
    # Re-rendered, not copied: the overhead view of the mirror is the original's, flipped left-right.
    flipped = original["overhead_image"][:, :, ::-1].astype(float)
    assert not np.array_equal(mirrored["overhead_image"], original["overhead_image"])
    assert np.abs(mirrored["overhead_image"].astype(float) - flipped).mean() < IMAGE_TOL
    assert any(line.startswith("mirror: episode 0 mirrored into mode right succeeded; kept as episode 1")
               for line in lines)
    return original, mirrored


def test_saved_successful_demo_is_mirrored_reflected_and_kept(tmp_path):
    ds, mirror, lines = record_expert_demo("push-return", 7, "left", tmp_path / "d.zarr")
    original, mirrored = check_mirrored_pair(ds, mirror, lines, 7)
    assert mirror.action is mirror_action  # push-and-return's reflection x -> -x
    diff = np.abs(mirrored["state"] - mirror.state(original["state"]))
    assert diff[:, [0, 1, 3, 4]].max() < POSITION_TOL and diff[:, 2].max() < YAW_TOL, diff.max(axis=0)
    np.testing.assert_allclose(mirrored["proprio"], mirror_proprio(original["proprio"]), atol=POSITION_TOL)
    # the square block's yaw is reported as the scene's own demos of that mode report it (about 45 deg)
    assert np.abs(mirrored["state"][:, 2] - np.pi / 4).max() < np.deg2rad(10)


def test_a_grasp_demo_is_mirrored_onto_the_other_mat(tmp_path):
    ds, mirror, lines = record_expert_demo("grasp-return", 5, "left", tmp_path / "g.zarr")
    original, mirrored = check_mirrored_pair(ds, mirror, lines, 5)
    expected, got = mirror.state(original["state"]), mirrored["state"]
    assert original["state"][0, 1] > 0.1 and got[0, 1] < -0.1 and got[-1, 1] < -0.1  # from and back to the right mat
    assert np.abs(expected[:, :3] - got[:, :3]).max() < 2 * POSITION_TOL
    assert np.abs(expected[:, 9:16] - got[:, 9:16]).max() < 0.03  # joints (rad)
    np.testing.assert_allclose(mirrored["proprio"][:, :3], mirror.proprio(original["proprio"])[:, :3],
                               atol=2 * POSITION_TOL)
