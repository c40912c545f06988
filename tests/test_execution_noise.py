"""DART-style execution noise in scripted demos: perturbed execution, unperturbed labels, exact rests."""

import math

import numpy as np
import pytest

import lcdp.envs as envs
from lcdp.datagen.analytics import final_rest, memory_gap
from lcdp.datagen.experts.push_return import PushReturnExpert
from lcdp.datagen.rollout import ExecutionNoise, run_episode


def test_noise_has_the_stated_deviation_and_correlation_time():
    noise = ExecutionNoise(std=0.004, dims=2, tau=0.5)
    stream = noise.sequence(0.1, np.random.default_rng(0))
    x = np.array([next(stream) for _ in range(40000)])
    assert x.shape == (40000, 2)
    assert x.std(axis=0) == pytest.approx([0.004, 0.004], rel=0.05)
    lag1 = [np.corrcoef(x[:-1, i], x[1:, i])[0, 1] for i in range(2)]
    assert lag1 == pytest.approx([math.exp(-0.1 / 0.5)] * 2, abs=0.02)  # an OU process sampled at dt


@pytest.mark.parametrize("kwargs", [{"std": -0.001}, {"std": float("nan")}, {"std": 0.004, "tau": 0.0},
                                    {"std": 0.004, "dims": 0}])
def test_bad_noise_is_refused(kwargs):
    with pytest.raises(ValueError, match="execution noise"):
        ExecutionNoise(**{"dims": 2, **kwargs})


class Logged:
    """Passes a controller through, keeping every action it returned."""

    def __init__(self, controller):
        self.controller, self.actions = controller, []

    def reset(self, ic, rng):
        self.controller.reset(ic, rng)

    @property
    def perturbable(self):
        return self.controller.perturbable

    def act(self, obs):
        self.actions.append(np.array(self.controller.act(obs), dtype=np.float32))
        return self.actions[-1]


def test_noisy_demo_records_the_expert_command_rests_exactly_and_still_succeeds():
    env = envs.make("push-return", cameras=False)
    clean = run_episode(env, PushReturnExpert(env.scene), seed=3, mode="left")
    expert = Logged(PushReturnExpert(env.scene))
    noisy = run_episode(env, expert, seed=3, mode="left", noise=ExecutionNoise(0.004, envs.POSITION_DIMS["planar_pusher"]))

    assert noisy.task_success, noisy.outcome
    np.testing.assert_array_equal(noisy.frames["action"], np.stack(expert.actions))  # labels: the expert's own
    n = min(clean.n_frames, noisy.n_frames)
    pusher_gap = np.linalg.norm(noisy.frames["state"][:n, 3:5] - clean.frames["state"][:n, 3:5], axis=1)
    assert pusher_gap.max() > 0.003  # the execution was perturbed
    robot, command, neutral = env.scene.robot_and_command(noisy.frames)
    start, end = final_rest(robot, command, neutral)
    assert end - start >= 10  # the expert's 2 s hold at neutral is not perturbed
    assert abs(memory_gap(robot, command, neutral) - memory_gap(*env.scene.robot_and_command(clean.frames))) <= 1
