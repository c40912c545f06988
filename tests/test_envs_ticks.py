"""What happens at a policy tick must not depend on when in the episode the tick comes.

A memory task's two modes reach the same moment (the re-grasp at the center, leaving neutral) at
different times of their episodes. If the simulation of a tick depended on its absolute time, the
same commands from the same state would be observed differently in the two modes: a side cue that
no scene design can remove (envs.scene.tick_offset).
"""

import numpy as np
import pytest

import lcdp.envs
from lcdp.envs.geometry import pose_to_vector
from pydrake.math import RigidTransform


def _observed_move(env, seed: int, hold_ticks: int) -> np.ndarray:
    """Hold still for `hold_ticks`, then move the gripper 12 cm down and 6 cm sideways in 12 ticks
    (fast enough that 5 ms of the motion is about a millimetre); the proprio observed at each tick
    of the move."""
    env.reset(seed=seed, mode="left")
    hold = env.scene.initial_action(env.initial_condition)
    for _ in range(hold_ticks):
        env.step(hold)
    X0 = env.scene.ik.fk(np.asarray(env.initial_condition.q_arm, dtype=float))
    width = float(env.initial_condition.gripper_width)
    seen = []
    for k in range(1, 13):
        s = k / 12
        p = X0.translation() + s * np.array([0.0, 0.06, -0.12])
        obs, _ = env.step(pose_to_vector(RigidTransform(X0.rotation(), p), width))
        seen.append(np.asarray(obs["proprio"], dtype=float))
    return np.stack(seen)


def test_a_grasp_move_is_observed_the_same_whenever_it_starts():
    """The same move from the same resting arm, started after 0 to 39 ticks of holding still: the
    observed gripper poses agree to a micrometre. With ticks on the plant's steps (scene version 1)
    they did not: at ticks whose time floating point puts before or after a plant step (63, 68, 73,
    ... x 0.1 s) the observation jumped by one plant step of the motion, up to millimetres."""
    env = lcdp.envs.make("grasp-return", cameras=False)
    assert env.tick_offset == pytest.approx(env.plant.time_step() / 2)
    reference = _observed_move(env, 3, 0)
    worst = 0.0
    for hold in (5, 13, 26, 39):
        moved = _observed_move(env, 3, hold)
        worst = max(worst, float(np.abs(moved[:, :3] - reference[:, :3]).max()))
    assert worst < 1e-6, f"the same move observed {worst * 1e3:.3f} mm apart depending on when it started"
    # the move itself is large enough that one plant step of it is far above the tolerance
    assert np.abs(np.diff(reference[:, :3], axis=0)).max() > 0.005


def test_time_is_counted_in_ticks():
    """Records and monitors see whole periods, not the simulator's clock, which runs the offset ahead."""
    env = lcdp.envs.make("grasp-return", cameras=False)
    env.reset(seed=0, mode="left")
    hold = env.scene.initial_action(env.initial_condition)
    for _ in range(73):
        _, info = env.step(hold)
    assert env.time == 73 * env.scene.control_period
    assert env.context.get_time() == pytest.approx(7.3 + env.tick_offset, abs=1e-12)
    assert info["t"] == env.time
