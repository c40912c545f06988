"""Scenes, task monitor and mirroring of the pushing tasks."""

import functools

import numpy as np
import pytest
import shapely

import lcdp.envs as envs
from lcdp.datagen.experts.push_return import PushReturnExpert
from lcdp.datagen.rollout import run_episode
from lcdp.envs.env import InvalidActionError
from lcdp.envs.mirror import planar_mirror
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
    yaw = np.deg2rad(scene.params["spawn_yaw_deg"])  # the markers are turned like the block on them
    axis = np.array([np.cos(yaw), np.sin(yaw)])
    block_side = np.sqrt(scene.object_footprint.area)
    marker_side = np.sqrt(marker.area)
    assert overlap_fraction(place(scene.object_footprint, cx, cy, yaw), marker) == pytest.approx(1.0)
    # Shift along the marker's edge so the block pokes out by d: the inside part is (side - d) / side.
    d = 0.02
    sx, sy = axis * ((marker_side - block_side) / 2 + d)
    fraction = overlap_fraction(place(scene.object_footprint, cx + sx, cy + sy, yaw), marker)
    assert fraction == pytest.approx((block_side - d) / block_side, abs=1e-9)
    # Through the monitor with the simulated scene: exactly on the center marker counts as center.
    center = scene.center_marker.centroid.coords[0]
    assert _events_at(push_return, center[0], center[1], yaw) == ["center"]
    # A block hanging 4 mm out of the center marker (5/6 of 6 cm = 93% inside) does not.
    ox, oy = axis * ((marker_side - block_side) / 2 + 0.004)
    assert _events_at(push_return, center[0] + ox, center[1] + oy, yaw) == []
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
    """Expert demos of the two modes from one seed (one draw of the center offsets), paused at neutral
    mid-wait, look alike. Not pixel for pixel: the block's pose at the center differs between them by
    the expert's cross-track error at the end of its push (1.4 mm standard deviation, along the
    push's normal), which moves a few pixels of the block's edge; the distribution of that pose is
    the same for both sides (`test_what_a_short_policy_sees_before_leaving_neutral_...`)."""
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
        assert np.abs(left - right).mean() < 0.1 * mode_difference_at_spawn, camera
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
    mirror = planar_mirror(push_return.scene)
    ic = mirror.initial_condition(PlanarInitialCondition.from_dict(original.initial_condition))
    assert ic.mode == "right"
    mirrored = run_episode(push_return, Replay(mirror.action(original.frames["action"])), initial_condition=ic,
                           max_steps=original.n_frames)
    error = np.abs(mirrored.frames["state"] - mirror.state(original.frames["state"]))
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


def _in_two_processes(function, jobs, **kwargs) -> list:
    """`function(jobs[0::2])` and `function(jobs[1::2])` in two spawned processes (module-level functions)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    from functools import partial

    with ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(partial(function, **kwargs), [jobs[0::2], jobs[1::2]]))


@functools.lru_cache
def _departure_windows(noise_std: float) -> tuple[np.ndarray, np.ndarray]:
    """(left, right): the 8-frame windows ending at the departure from neutral of 50 expert demos per
    side (seeds 1000-1049), computed once per noise level for the tests below."""
    from lcdp.datagen.experts.push_return import departure_windows

    jobs = [(1000 + seed, mode) for seed in range(50) for mode in ("left", "right")]
    left, right = _in_two_processes(departure_windows, jobs, frames=8, noise_std=noise_std)  # jobs alternate
    return left, right


@pytest.mark.parametrize("noise_std", [0.0, pytest.param(0.008, marks=pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "open (issue 26): with the quickstart's 8 mm of execution noise the block's yaw at the center has a "
    "5-degree spread, and these 50 demos per side differ in its mean by 0.45 pooled SD (left 0.798, right "
    "0.758 rad); over the 200 demos of README's side-cue table the difference is 0.24 SD (permutation "
    "p = 0.20) and the classifier is at chance")))])
def test_what_a_short_policy_sees_before_leaving_neutral_is_the_same_for_both_sides(noise_std):
    """Nothing but memory tells the side. For 50 expert demos per side, the 8 frames (state and
    proprio) ending at the departure from neutral, the first side-dependent action: all that a T_o = 4
    or 8 policy sees when it must choose the marker. Also with the quickstart's execution noise (DART,
    8 mm), which should not leave a trace of the side either (open: see the expected failure).

    In those frames the pusher rests at the one neutral point and the block lies still at the center,
    so the windows come down to the block's pose, compared per side: the difference of the means has
    a standard error of 0.2 pooled standard deviations at 50 demos per side, so a true shift of 0.7 SD
    in x, y or yaw fails the 0.35 SD bound with probability >= 0.95; the KS test catches a change of
    shape (how yaw goes with position is the next test). A cross-validated logistic classifier on the whole K = 4 and K = 8 windows (the one `lcdp
    dataset side-cue` uses) must not read the side: the lower end of its Wilson interval <= 0.5 means
    an accuracy below about 0.6 on 100 demos, and a cue it reads at 0.7 fails that with probability
    about 0.99.
    """
    from scipy.stats import ks_2samp

    from lcdp.eval.experiments.side_cue import cross_validated_accuracy
    from lcdp.eval.metrics import rate

    neutral = np.array(envs.make("push-return", cameras=False).scene.neutral_xy)
    left, right = _departure_windows(noise_std)
    assert min(len(left), len(right)) >= 40  # with noise, the few whose block misses the center are left out
    for windows in (left, right):
        # state and proprio at neutral in every frame but the departure's own: with noise, the expert's
        # first step of the way out (a rounding error from the rest point) is already executed perturbed,
        # by noise drawn apart from the side
        pusher = np.concatenate([windows[:, :-1, 3:5], windows[:, :-1, 5:7]], axis=1)
        assert np.abs(pusher - neutral).max() < 1e-3
        assert np.abs(windows[:, :, :3] - windows[:, -1:, :3]).max() < 1e-4  # the block lies still
    poses = [windows[:, -1, :3] for windows in (left, right)]
    spread = np.sqrt((poses[0].var(0) + poses[1].var(0)) / 2)
    for j, name in enumerate(("x", "y", "yaw")):
        assert abs(poses[0][:, j].mean() - poses[1][:, j].mean()) < 0.35 * spread[j], name
        assert ks_2samp(poses[0][:, j], poses[1][:, j]).pvalue > 0.01, name
    labels = np.repeat([0, 1], [len(left), len(right)])
    for frames in (4, 8):
        x = np.concatenate([left, right])[:, -frames:]
        correct, n = cross_validated_accuracy(x, labels, resolution=2e-4)  # 0.2 mm, 0.2 mrad
        assert rate(correct, n)["ci95"][0] <= 0.5, (frames, correct, n)


@pytest.mark.xfail(strict=True, raises=AssertionError, reason=(
    "open (issue 26): the expert's steering leaves the block's yaw at the center tied to its cross-track "
    "error, and the two sides' pushes are mirror images, so yaw goes with y with opposite signs: "
    "corr(yaw, y) -0.33 left, +0.41 right in scene version 2 (-0.50, +0.58 in version 1; noise-free, "
    "50 demos per side)"))
def test_how_the_yaw_at_the_center_goes_with_position_is_the_same_for_both_sides():
    """The per-coordinate checks above miss a cue in how the coordinates go together. A push steered
    back onto its line ends with a yaw tied to the cross-track error, with a sign set by the push
    direction, which the two sides mirror: then the side shows in the sign of corr(yaw, y) although
    neither yaw nor y alone tells it. For the noise-free windows of the test above, the correlations of
    yaw with x and with y (Fisher's z, standard error 0.21 for the difference at 50 demos per side)
    must agree within 3 standard errors."""
    left, right = _departure_windows(0.0)
    poses = [windows[:, -1, :3] for windows in (left, right)]
    for j, name in ((0, "x"), (1, "y")):
        z = [np.arctanh(np.corrcoef(p[:, 2], p[:, j])[0, 1]) for p in poses]
        assert abs(z[0] - z[1]) < 3 * np.sqrt(1 / (len(left) - 3) + 1 / (len(right) - 3)), ("yaw with", name, z)


def _push_into_center(env, seed: int, mode: str):
    """Run the expert, with the quickstart's execution noise, until it has pushed the block into the
    center; (obs, info, expert, the block's positions over that run)."""
    from lcdp.datagen.rollout import ExecutionNoise, Perturbation

    expert = PushReturnExpert(env.scene)
    obs, info = env.reset(seed=seed, mode=mode)
    expert.reset(env.initial_condition, np.random.default_rng([seed, 1]))
    perturb = Perturbation(ExecutionNoise(0.008, 2), env.scene.control_period, seed)
    blocks = [obs["state"][:2]]
    while expert.phase in ("approach_center", "push_center"):
        obs, info = env.step(perturb.executed(expert.act(obs), expert))
        blocks.append(obs["state"][:2])
    return obs, info, expert, np.array(blocks, dtype=float)


def test_a_push_carried_on_through_the_center_misses_the_other_marker(push_return):
    """The confound of scene version 1 (all markers on one line): a short-context policy that kept
    pushing at the end of the push into the center delivered the block onto the other spawn marker,
    and the end of the push in looked like the start of the push out. For expert demos with the
    quickstart's execution noise (8 mm), up to 4 per side, the block's direction of motion over the last 2 cm
    of its push into the center:
    1. its footprint swept along that line to the table's edge keeps >= 3 cm from the other marker;
    2. a pusher driven on along it at push speed for 8 s never lands the block on a marker, and the
       block keeps >= 3 cm from the other one;
    3. the expert's push out of the center, toward either marker, leaves >= 45 degrees off that
       direction.
    """
    scene = push_return.scene
    reach = 2 * float(np.max(np.abs(scene.table.bounds)))
    tested = 0
    for seed in (1, 2, 3, 4):
        for mode in ("left", "right"):
            obs, info, expert, blocks = _push_into_center(push_return, seed, mode)
            if [e["event"] for e in info["events"]] != ["center"]:
                continue  # the expert misses the center a few times in a hundred at 8 mm; datagen drops those
            tested += 1
            travelled = np.cumsum(np.linalg.norm(np.diff(blocks[::-1], axis=0), axis=1))
            end, before = blocks[-1], blocks[::-1][1 + int(np.searchsorted(travelled, 0.02))]
            direction = (end - before) / np.linalg.norm(end - before)
            other = scene.spawn_markers["right" if mode == "left" else "left"]
            block = scene.object_polygon(obs["state"])
            swept = shapely.union_all([shapely.affinity.translate(block, *(direction * d))
                                       for d in np.arange(0.0, reach, 0.005)])
            assert swept.distance(other) >= 0.03, (seed, mode, swept.distance(other))
            for coin in scene.spawn_markers:
                out = expert.spawn[coin] - end
                angle = np.degrees(np.arccos(direction @ out / np.linalg.norm(out)))
                assert angle >= 45, (seed, mode, coin, angle)
            target = obs["state"][3:5].astype(float)
            closest = np.inf
            for _ in range(80):
                target = target + direction * expert.config.push_speed * scene.control_period
                obs, info = push_return.step(target)
                closest = min(closest, scene.object_polygon(obs["state"]).distance(other))
            assert not any(e["event"] == "returned" for e in info["events"]), (seed, mode, info["events"])
            assert closest >= 0.03, (seed, mode, closest)
    assert tested >= 6


class _CoinExpert(PushReturnExpert):
    """The expert with its memory replaced by a coin: it returns the block to `coin`'s marker."""

    coin = "left"

    def reset(self, initial_condition, rng):
        super().reset(initial_condition, rng)
        self.return_goal = self.spawn[self.coin]


def test_a_side_blind_expert_returns_by_its_coin_and_always_through_neutral(push_return):
    """Closed loop, with the quickstart's execution noise: the expert whose return goal is a coin flip
    drawn apart from the origin completes every trial through neutral and puts the block on the
    coin's marker, from either side (4 trials per side, the coins balanced within each side): nothing
    in the scene steers the return toward or away from the origin, so a side-blind policy that pushes
    well returns independently of it, and no trial lands on a marker without visiting neutral."""
    from lcdp.datagen.rollout import ExecutionNoise

    expert = _CoinExpert(push_return.scene)
    coins = np.random.default_rng(0).permutation(["left", "left", "right", "right"])
    for mode in ("left", "right"):
        for seed, coin in enumerate(coins if mode == "left" else coins[::-1], start=20):
            expert.coin = coin
            episode = run_episode(push_return, expert, seed=seed, mode=mode, noise=ExecutionNoise(0.008, 2))
            events = episode.outcome["events"]
            assert [e["event"] for e in events] == ["center", "neutral", "returned"], (seed, mode, events)
            assert events[-1]["detail"] == coin, (seed, mode, coin)


def test_datasets_record_the_scene_version_and_refuse_demos_of_another(push_return, tmp_path):
    """Scene version 2 (the marker triangle) is recorded in every dataset; demos of version 1 (the
    markers on one line) are another scene, so the two do not mix in one dataset."""
    from lcdp.datagen.dataset import DatasetWriter

    meta = push_return.scene.spec.to_meta()
    assert meta["scene_version"] == "2"
    DatasetWriter(tmp_path / "v1.zarr", {**meta, "scene_version": "1"})
    with pytest.raises(ValueError, match="scene version 1"):
        DatasetWriter(tmp_path / "v1.zarr", meta)
