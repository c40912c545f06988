"""The scripted grasp-and-return expert: determinism, one neutral posture, side-free center pose."""

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from scipy import stats

import lcdp.envs  # noqa: E402
from lcdp.datagen.experts.grasp_return import GraspReturnExpert  # noqa: E402
from lcdp.datagen.analytics import episode_analytics, memory_gap  # noqa: E402
from lcdp.datagen.rollout import run_episode  # noqa: E402
from lcdp.datagen.experts.grasp_return import release_poses  # noqa: E402
from lcdp.envs.geometry import brick_pose_from_state  # noqa: E402

N_PER_SIDE = 50


def _run_until(env, expert, seed, mode, stage, extra_frames=0):
    """Roll the expert out until it starts `stage` (+ `extra_frames` steps); returns the last obs."""
    obs, _ = env.reset(seed=seed, mode=mode)
    expert.reset(env.initial_condition, np.random.default_rng([seed, 1]))
    left = None
    while left is None or left > 0:
        obs, info = env.step(expert.act(obs))
        if left is None and any(s == stage for s, _ in expert.log):
            left = extra_frames
        elif left is not None:
            left -= 1
        assert not info["done"], info
    return obs


def _wrap_half(a):
    return (np.asarray(a) + np.pi / 2) % np.pi - np.pi / 2


def _same_distribution(a, b, names, fraction=0.6):
    """KS p >= 0.01 and means within `fraction` of the spread (0.6 is 3 standard errors of the
    difference of two means of 50: a false alarm rate near 0.3%)."""
    for k, name in enumerate(names):
        ks = stats.ks_2samp(a[:, k], b[:, k])
        spread = np.sqrt(0.5 * (a[:, k].var() + b[:, k].var()))
        if ks.pvalue < 0.01 or abs(a[:, k].mean() - b[:, k].mean()) > fraction * spread:
            return False, f"{name}: KS p={ks.pvalue:.3g}, means {a[:, k].mean():.4f} vs {b[:, k].mean():.4f}, spread {spread:.4f}"
    return True, ""


def test_brick_pose_at_center_is_distributed_the_same_for_both_sides():
    """50 demos per side (independent seeds), run until the brick has been let go at the center.

    The pose itself is dominated by the random target (same distribution by construction); the
    placement error against that target is where a side bias would show, so it is compared too."""
    ctx = mp.get_context("spawn")
    left_seeds, right_seeds = list(range(N_PER_SIDE)), list(range(1000, 1000 + N_PER_SIDE))
    jobs = [(s, "left") for s in left_seeds] + [(s, "right") for s in right_seeds]
    with ProcessPoolExecutor(2, mp_context=ctx) as pool:
        parts = list(pool.map(release_poses, [jobs[0::2], jobs[1::2]]))
    poses = np.empty((len(jobs), 7))
    poses[0::2], poses[1::2] = parts
    modes = np.array([m for _, m in jobs])
    left, right = poses[modes == "left"], poses[modes == "right"]
    for side in (left, right):
        side[:, 3] = _wrap_half(side[:, 3])
    names = ["x", "y", "yaw"]
    pose = lambda s: np.column_stack([s[:, 0], s[:, 1], s[:, 3]])  # noqa: E731
    ok, why = _same_distribution(pose(left), pose(right), names)
    assert ok, why
    # The brick lands where it was meant to, with an error that does not depend on the side.
    err = lambda s: np.column_stack([s[:, 0] - s[:, 4], s[:, 1] - s[:, 5], _wrap_half(s[:, 3] - s[:, 6])])  # noqa: E731
    el, er = err(left), err(right)
    assert np.abs(el[:, :2]).max() < 0.004 and np.abs(er[:, :2]).max() < 0.004
    assert np.abs(el[:, 2]).max() < 0.05 and np.abs(er[:, 2]).max() < 0.05
    # Mean placement errors of the two sides within 0.5 mm / 0.01 rad (a tenth of an overhead pixel;
    # the errors themselves are ~0.1 mm, so a statistical test would flag invisible micrometres).
    def same_error(a, b):
        return bool(np.all(np.abs(a.mean(0) - b.mean(0)) < [0.0005, 0.0005, 0.01]))

    assert same_error(el, er), (el.mean(0), er.mean(0))
    # The checks can fail: a 2 cm pull toward the side the brick came from shows in the pose,
    # a 1 mm one in the placement error.
    biased = pose(left).copy()
    biased[:, 1] += 0.02
    assert not _same_distribution(biased, pose(right), names)[0]
    biased = el.copy()
    biased[:, 1] += 0.001
    assert not same_error(biased, er)


def test_same_seed_same_demo_and_it_succeeds():
    env = lcdp.envs.make("grasp-return", cameras=False)
    expert = GraspReturnExpert(env.scene)
    a = run_episode(env, expert, seed=11, mode="right")
    b = run_episode(env, expert, seed=11, mode="right")
    assert a.task_success and a.outcome["clipped_actions"] == 0
    for key in a.frames:
        np.testing.assert_array_equal(a.frames[key], b.frames[key])
    assert a.initial_condition == b.initial_condition
    c = run_episode(env, expert, seed=12, mode="right", max_steps=5)
    assert not np.array_equal(c.frames["state"][0], a.frames["state"][0])
    # The memory gaps: the neutral rest, and the gap from the last frame that shows the side
    # (the brick's last sideways motion, on its way to the center) to the first side-dependent action
    # (the carry back). The second spans release, the move to neutral, the rest and the re-grasp:
    # 25-44 frames, so T_o = 48 (the paper's longest grasp-and-return context) sees the side and
    # T_o <= 24 cannot.
    G = memory_gap(*env.scene.robot_and_command(a.frames))
    info = episode_analytics(lcdp.envs.get_task("grasp-return"), env.scene, a.frames)
    assert info["memory_gap"] == G
    assert 8 < G < 25 <= info["memory_gap_side"] <= 44
    # Independently, from the brick alone: it slides sideways in two bursts (to the center; the
    # re-grasp's squeeze, then the carry back); the side gap is about the still time between them.
    moved = np.flatnonzero(np.linalg.norm(np.diff(a.frames["state"][:, :2], axis=0), axis=1) > 5e-4)
    split = int(np.argmax(np.diff(moved)))
    still = int(moved[split + 1]) - int(moved[split])
    assert abs(info["memory_gap_side"] - still) <= 5
    assert info["contact_offset"] < 0.005
    # The action layout: 13 wide, rotations orthonormal.
    R = a.frames["action"][:, 3:12].reshape(-1, 3, 3).astype(float)
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)


def test_neutral_posture_and_images_are_the_same_for_both_modes():
    env = lcdp.envs.make("grasp-return", cameras=False)
    expert = GraspReturnExpert(env.scene)
    plant = env.scene.plant
    states, joints = {}, {}
    for mode in ("left", "right"):
        obs = _run_until(env, expert, 4, mode, "wait", extra_frames=6)
        context = plant.GetMyContextFromRoot(env.context)
        states[mode] = (plant.GetPositions(context).copy(), plant.GetVelocities(context).copy())
        joints[mode] = obs["state"][9:17].copy()
    np.testing.assert_allclose(joints["left"], joints["right"], atol=1e-5)
    np.testing.assert_allclose(joints["left"][:7], env.scene.q_neutral, atol=1e-4)

    cam = lcdp.envs.make("grasp-return", cameras=True)
    cam.reset(seed=0, mode="left")
    cplant = cam.scene.plant
    cctx = cplant.GetMyMutableContextFromRoot(cam.context)
    brick = cam.scene.brick_body
    images = {}
    for mode in ("left", "right"):
        q, v = states[mode]
        cplant.SetPositions(cctx, q)
        cplant.SetVelocities(cctx, v)
        # The same brick pose at the center in both (each mode's own is a random draw).
        cplant.SetFreeBodyPose(cctx, brick, brick_pose_from_state(np.r_[[0.55, 0.01, 0.025], 1, 0, 0, 0, 1, 0]))
        images[mode] = cam.observe()
    # Pixels that differ by more than 2 grey levels: at most a few, on edges where two faces of the
    # brick meet (which face a pixel on the shared edge shows flips with joint differences of 1e-9
    # rad: measured 2 pixels of 16384 in the wrist image, none in the overhead one).
    def changed(a, b):
        return int((np.abs(a.astype(int) - b.astype(int)).max(axis=-1) > 2).sum())

    for name in ("overhead_image", "wrist_image"):
        assert changed(images["left"][name], images["right"][name]) <= 8, name
    # ... while a pose 10 cm off neutral is visible in both cameras (the check can fail).
    q, v = states["left"]
    q_off = q.copy()
    q_off[0] += 0.25
    cplant.SetPositions(cctx, q_off)
    off = cam.observe()
    for name in ("overhead_image", "wrist_image"):
        assert changed(off[name], images["left"][name]) > 200, name


def test_a_side_blind_expert_returns_independently_of_the_origin():
    """Closed loop: the expert with its memory of the side replaced by a coin (`CoinFlipGraspExpert`),
    8 seeds in both modes (the coin is drawn from the seed, so both origins of a seed get the same
    coin), completes every manipulation and returns the brick where the coin says, whichever mat it
    came from: Fisher's exact p over the origin x returned table is 1 when each seed's two trials
    return to the same mat. The same machinery on the expert itself (4 seeds in both modes, every
    brick back on its own mat) gives p = 0.029: the test sees a returned side that follows the origin."""
    from lcdp.datagen.experts.grasp_return import closed_loop_records
    from lcdp.eval.metrics import returned_side, side_independence

    ctx = mp.get_context("spawn")
    coin_jobs = [(s, m) for s in range(8) for m in ("left", "right")]
    memory_jobs = [(s, m) for s in range(100, 104) for m in ("left", "right")]
    with ProcessPoolExecutor(2, mp_context=ctx) as pool:
        coin = [r for part in pool.map(closed_loop_records, [coin_jobs[0::2], coin_jobs[1::2]], [True, True])
                for r in part]
        memory = [r for part in pool.map(closed_loop_records, [memory_jobs[0::2], memory_jobs[1::2]], [False, False])
                  for r in part]
    assert all(r["manipulation_completion"] for r in coin + memory)
    blind = side_independence(coin, ("left", "right"))
    assert blind["n"] == 16 and blind["fisher_p"] > 0.05, blind
    # jobs[0::2] are the left trials, jobs[1::2] the right ones, seed by seed
    left, right = coin[:8], coin[8:]
    assert [returned_side(r) for r in left] == [returned_side(r) for r in right]
    assert 0 < sum(returned_side(r) == "left" for r in left) < 8  # the coin did land both ways
    remembered = side_independence(memory, ("left", "right"))
    assert remembered["table"] == [[4, 0], [0, 4]] and remembered["fisher_p"] < 0.05, remembered


# Columns of `windows_before_carry_back` (state 17, then proprio 13) and the largest mean left - right
# difference of one seed's two demos each may show: 25 um for positions, 0.1 mrad for tilts.
_WINDOW_LIMITS = {"brick x": (0, 25e-6), "brick y": (1, 25e-6), "brick z": (2, 25e-6),
                  "brick tilt R20": (5, 1e-4), "brick tilt R21": (8, 1e-4), "gripper width": (16, 25e-6),
                  "gripper x": (17, 25e-6), "gripper y": (18, 25e-6), "gripper z": (19, 25e-6),
                  "gripper tilt R02": (22, 1e-4), "gripper tilt R12": (25, 1e-4),
                  "gripper tilt R20": (26, 1e-4), "gripper tilt R21": (27, 1e-4)}


def _side_effects(left, right):
    """What differs beyond `_WINDOW_LIMITS` between the modes of the same seeds (n x K x 30 each)."""
    d = (left.astype(float) - right.astype(float)).mean(axis=0)
    return [f"{name}: {np.abs(d[:, col]).max():.2e} (frame {int(np.argmax(np.abs(d[:, col]))) - d.shape[0] + 1})"
            for name, (col, limit) in _WINDOW_LIMITS.items() if np.abs(d[:, col]).max() > limit]


def test_the_window_before_the_carry_back_is_the_same_for_both_sides():
    """What a T_o = 8 policy sees when it must choose the mat (the 8 frames ending at the first step of
    the carry back), for 12 seeds each run in both modes. A seed fixes the center target and the
    grasps, so its two demos differ only by where the brick came from: the mean over seeds of their
    difference is the side's effect alone, free of the +-2 cm, +-45 degree spread of the center pose
    that hides small effects from a comparison of independent demos.

    Power: the two demos of a seed land within about 12 um of each other (standard deviation over
    seeds), so 12 seeds know the mean to about 3.5 um, and a side offset of 25 um (about 7 standard
    errors) fails the test; the expert before the hover and re-measure at the center landed 100 um
    apart along the carry's travel. The limits are physical (25 um, 0.1 mrad), not statistical:
    a single seed whose grasp jumps (a discrete choice flipped by micrometres) moves a mean of 12
    by a twelfth of the jump, and fails it too. So does a tick that falls on a plant step (scene
    version 1, `tick_offset_plant_steps` 0): the two modes of a seed reach the descent onto the brick
    at different times, floating point lets the plant step once more before some of their ticks than
    others, and the gripper's measured height jumps by up to 2.4 mm between them (gripper z at frames
    -12 to -5: mean differences of 0.02-0.5 mm)."""
    from lcdp.datagen.experts.grasp_return import windows_before_carry_back

    ctx = mp.get_context("spawn")
    jobs = [(s, m) for s in range(12) for m in ("left", "right")]
    with ProcessPoolExecutor(2, mp_context=ctx) as pool:
        left, right = pool.map(windows_before_carry_back, [jobs[0::2], jobs[1::2]], [8, 8])
    assert left.shape == right.shape == (12, 8, 30)
    assert not _side_effects(left, right), _side_effects(left, right)
    # the left demos' brick and gripper 0.1 mm further along -y (the old expert's offset) fail it
    shifted = left.copy()
    shifted[:, :, [1, 18]] -= 1e-4
    assert {e.split(":")[0] for e in _side_effects(shifted, right)} >= {"brick y", "gripper y"}
