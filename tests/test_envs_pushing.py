"""Scenes, task monitor and mirroring of the pushing tasks."""

import numpy as np
import pytest
import shapely

import lcdp.envs as envs
from lcdp.datagen.experts.push_return import PushReturnExpert
from lcdp.datagen.rollout import run_episode
from lcdp.envs.env import InvalidActionError
from lcdp.envs.mirror import mirror_action, mirror_initial_condition, mirror_state
from lcdp.envs.monitor import overlap_fraction, place
from lcdp.envs.pushing import PlanarInitialCondition


@pytest.fixture(scope="module")
def push_return():
    return envs.make("push-return", cameras=False)


@pytest.fixture(scope="module")
def push_return_cams():
    return envs.make("push-return", cameras=True)


def _events_at(env, x, y, yaw, pusher=(0.2, -0.2), mode="left"):
    """The monitor's events after starting an episode with the block at a pose."""
    _, info = env.reset(initial_condition=PlanarInitialCondition(mode, (x, y), yaw, pusher))
    return [e["event"] for e in info["events"]]


def test_block_on_marker_counts_and_shift_gives_analytic_overlap(push_return):
    scene = push_return.scene
    marker = scene.spawn_markers["left"]
    cx, cy = marker.centroid.coords[0]
    block_side = np.sqrt(scene.object_footprint.area)
    marker_side = np.sqrt(marker.area)
    assert overlap_fraction(place(scene.object_footprint, cx, cy, 0.0), marker) == pytest.approx(1.0)
    # Shift along x so the block pokes out of the marker by d: the inside part is (side - d) / side.
    d = 0.02
    shift = (marker_side - block_side) / 2 + d
    fraction = overlap_fraction(place(scene.object_footprint, cx + shift, cy, 0.0), marker)
    assert fraction == pytest.approx((block_side - d) / block_side, abs=1e-9)
    # Through the monitor with the simulated scene: exactly on the center marker counts as center.
    center = scene.center_marker.centroid.coords[0]
    assert _events_at(push_return, center[0], center[1], 0.0) == ["center"]
    # A block hanging 4 mm out of the center marker (5/6 of 6 cm = 93% inside) does not.
    assert _events_at(push_return, center[0] + (marker_side - block_side) / 2 + 0.004, center[1], 0.0) == []
    env = push_return
    # Center, then a block set on its own spawn marker: that is a return to the side it came from.
    env.monitor.update(1.0, at_center=True, at_spawn=None, at_neutral=True, dropped=False)
    env.scene.update_monitor(env.monitor, 2.0, {"state": np.array([cx, cy, 0.0, 0.2, -0.2], dtype=np.float32)})
    assert env.monitor.returned_to == "left" and env.monitor.task_success


def test_push_t_goal_pose_succeeds_and_rotated_t_fails():
    env = envs.make("push-t", cameras=False)
    x, y, yaw = env.scene.goal_pose
    obs, info = env.reset(initial_condition=PlanarInitialCondition("default", (x, y), yaw, (0.0, -0.2)))
    obs, info = env.step([0.0, -0.2])
    assert info["task_success"] and info["done"]
    assert info["coverage"] >= 0.95
    obs, info = env.reset(initial_condition=PlanarInitialCondition("default", (x, y), yaw + np.deg2rad(20), (0.0, -0.2)))
    obs, info = env.step([0.0, -0.2])
    assert not info["task_success"] and 0.3 < info["coverage"] < 0.95


def test_same_seed_gives_identical_observations(push_return_cams):
    def rollout():
        obs, _ = push_return_cams.reset(seed=11, mode="right")
        frames = [obs]
        for a in ([0.05, -0.1], [0.1, -0.05], [0.15, 0.0]):
            obs, _ = push_return_cams.step(a)
            frames.append(obs)
        return frames

    first, second = rollout(), rollout()
    for a, b in zip(first, second):
        for key in ("overhead_image", "wrist_image", "proprio", "state"):
            np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(first[0]["overhead_image"], first[-1]["overhead_image"])


def test_images_at_neutral_are_the_same_for_both_modes(push_return_cams):
    """Expert demos of the two modes, paused at neutral mid-wait, look the same."""
    env = push_return_cams
    expert = PushReturnExpert(env.scene)
    neutral_frames = {}
    for mode in ("left", "right"):
        obs, info = env.reset(seed=5, mode=mode)
        expert.reset(env.initial_condition, np.random.default_rng([5, 1]))
        while not (expert.phase == "wait" and expert.wait_left == expert.config.wait_steps // 2):
            obs, info = env.step(expert.act(obs))
        neutral_frames[mode] = obs
        np.testing.assert_allclose(obs["proprio"], env.scene.neutral_xy, atol=1e-3)
    spawn_frames = [env.reset(seed=5, mode=m)[0] for m in ("left", "right")]
    for camera in ("overhead_image", "wrist_image"):
        left = neutral_frames["left"][camera].astype(float)
        right = neutral_frames["right"][camera].astype(float)
        mode_difference_at_spawn = np.abs(spawn_frames[0][camera].astype(float) - spawn_frames[1][camera]).mean()
        assert np.abs(left - right).mean() < 0.05 * mode_difference_at_spawn, camera
        assert np.abs(left - right).mean() < 1.0, camera


@pytest.mark.parametrize("seed", [3, 4])
def test_mirrored_initial_condition_and_actions_give_mirrored_trajectory(push_return, seed):
    """Replaying mirrored actions from the mirrored start reproduces the mirrored trajectory.

    Not bit-exact: contact resolution is not exactly symmetric in floating point, and pushing is
    unstable, so differences grow to ~0.3 mm and ~0.01 rad over a demo; tolerance 1 mm / 0.02 rad.
    """
    class Replay:
        def __init__(self, actions):
            self.actions = actions

        def reset(self, ic, rng):
            self.k = 0

        def act(self, obs):
            self.k += 1
            return self.actions[self.k - 1]

    original = run_episode(push_return, PushReturnExpert(push_return.scene), seed=seed, mode="left")
    assert original.task_success
    ic = mirror_initial_condition(PlanarInitialCondition.from_dict(original.initial_condition))
    assert ic.mode == "right"
    mirrored = run_episode(push_return, Replay(mirror_action(original.frames["action"])), initial_condition=ic,
                           max_steps=original.n_frames)
    error = np.abs(mirrored.frames["state"] - mirror_state(original.frames["state"]))
    assert error[:, [0, 1, 3, 4]].max() < 1e-3 and error[:, 2].max() < 0.02
    assert mirrored.task_success


def test_out_of_workspace_action_is_clipped_and_counted(push_return):
    push_return.reset(seed=0, mode="left")
    obs, info = push_return.step([5.0, 0.0])
    assert info["clipped_actions"] == 1
    for _ in range(20):
        obs, info = push_return.step([5.0, -0.2])
    assert info["clipped_actions"] == 21
    assert obs["proprio"][0] == pytest.approx(push_return.scene.workspace.hi[0], abs=2e-3)


def test_nan_action_raises_naming_the_step(push_return):
    push_return.reset(seed=0, mode="left")
    push_return.step([0.0, -0.17])
    push_return.step([0.0, -0.17])
    with pytest.raises(InvalidActionError, match="step 2"):
        push_return.step([np.nan, 0.0])
    with pytest.raises(InvalidActionError, match="shape"):
        push_return.step([0.0, 0.0, 0.0])


def test_unknown_task_and_mode_are_refused(push_return):
    with pytest.raises(ValueError, match="unknown task"):
        envs.make("push-x")
    with pytest.raises(ValueError, match="modes"):
        push_return.reset(seed=0, mode="up")


def test_footprints_come_from_the_model_files(push_return):
    scene = push_return.scene
    assert scene.object_footprint.area == pytest.approx(0.06 * 0.06)
    assert scene.center_marker.area == pytest.approx(0.08 * 0.08)
    # The scene is symmetric about x = 0.
    left = shapely.affinity.scale(scene.spawn_markers["left"], xfact=-1, origin=(0, 0))
    assert left.equals_exact(scene.spawn_markers["right"].normalize(), 1e-9) or left.symmetric_difference(
        scene.spawn_markers["right"]).area < 1e-12


@pytest.mark.parametrize("noise_std", [0.0, 0.008])
def test_block_pose_at_center_has_the_same_distribution_for_both_sides(noise_std):
    """Nothing but memory tells the side: 50 expert demos per side, block pose when the pusher is at
    neutral; also with datagen's execution noise (DART), which must not leave a trace of the side."""
    from functools import partial

    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from scipy.stats import ks_2samp

    from lcdp.datagen.experts.push_return import center_poses

    jobs = [(1000 + seed, mode) for seed in range(50) for mode in ("left", "right")]
    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        halves = list(pool.map(partial(center_poses, noise_std=noise_std), [jobs[0::2], jobs[1::2]]))
    left, right = halves  # jobs alternate left, right
    assert min(len(left), len(right)) >= 40  # with noise, the few whose block misses the center are left out
    spread = np.sqrt((left.var(0) + right.var(0)) / 2)
    for j, name in enumerate(("x", "y", "yaw")):
        assert abs(left[:, j].mean() - right[:, j].mean()) < 0.35 * spread[j], name
        assert ks_2samp(left[:, j], right[:, j]).pvalue > 0.01, name
