"""push-T: the scripted expert, the success rule at the goal, and the goal coverage each trial records."""

import json

import numpy as np
import pytest
import shapely

import lcdp.envs as envs
from lcdp.datagen.rollout import run_episode
from lcdp.envs.monitor import place
from lcdp.envs.pushing import PlanarInitialCondition
from lcdp.eval.metrics import coverage_summary
from lcdp.tests.helpers import run_lcdp


@pytest.fixture(scope="module")
def push_t():
    return envs.make("push-t", cameras=False)


def test_the_expert_reaches_the_goal_from_fixed_seeds_without_leaving_the_workspace(push_t):
    task = envs.get_task("push-t")
    for seed in (0, 1, 2):
        episode = run_episode(push_t, task.make_expert(push_t.scene), seed=seed, mode="default")
        assert episode.task_success, (seed, episode.outcome)
        assert episode.outcome["coverage"] >= 0.95 and episode.outcome["max_coverage"] >= 0.95
        assert episode.outcome["duration"] < push_t.spec.time_limit
        assert episode.outcome["clipped_actions"] == 0


def test_a_t_started_at_its_goal_pose_is_a_success_at_once(push_t):
    x, y, yaw = push_t.scene.goal_pose
    obs, info = push_t.reset(initial_condition=PlanarInitialCondition("default", (x, y), yaw, (0.0, -0.2)))
    assert info["t"] == 0.0 and info["task_success"] and info["done"] and info["failure_reason"] is None
    assert info["coverage"] == pytest.approx(1.0) and info["max_coverage"] == pytest.approx(1.0)
    assert [e["event"] for e in info["events"]] == ["goal"]


def test_spawned_ts_stay_in_the_spawn_region_off_the_goal_and_clear_of_the_pusher(push_t):
    scene = push_t.scene
    region = scene.params["spawn_region"]
    for seed in range(30):
        ic = scene.sample_initial_condition(np.random.default_rng(seed), "default")
        assert region["x"][0] <= ic.object_xy[0] <= region["x"][1] and region["y"][0] <= ic.object_xy[1] <= region["y"][1]
        t = place(scene.object_footprint, *ic.object_xy, ic.object_yaw)
        assert t.intersection(scene.goal).area / scene.goal.area <= scene.params["goal_clearance"]
        assert t.distance(shapely.Point(ic.robot_xy)) > 0.02


def test_coverage_summary_means_and_the_diffusion_policy_score():
    records = [{"coverage": 0.96, "max_coverage": 0.96}, {"coverage": 0.40, "max_coverage": 0.76},
               {"task_success": False}]
    c = coverage_summary(records, threshold=0.95)
    assert c["n"] == 2 and c["final_mean"] == pytest.approx(0.68) and c["max_mean"] == pytest.approx(0.86)
    assert c["score_mean"] == pytest.approx((1.0 + 0.76 / 0.95) / 2, abs=1e-4)
    assert coverage_summary([{"task_success": True}], threshold=0.95) is None


def test_push_t_trials_record_their_final_coverage_and_the_summary_its_mean(tmp_path):
    """Two expert trials cut off at 2 s (timeouts, coverage below the threshold) through `lcdp eval`."""
    out = tmp_path / "eval"
    run_lcdp("eval", "push-t", "--policy", "expert", "--trials", "2", "--time-limit", "2", "--quiet",
             "--out", str(out), timeout=300)
    records = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert [r["failure_reason"] for r in records] == ["timeout", "timeout"]
    for r in records:
        assert 0.0 <= r["coverage"] <= r["max_coverage"] < 0.95
    summary = json.loads((out / "summary.json").read_text())
    assert summary["coverage"]["n"] == 2 and summary["coverage"]["threshold"] == 0.95
    assert summary["coverage"]["final_mean"] == pytest.approx(np.mean([r["coverage"] for r in records]), abs=1e-4)
    assert summary["coverage"]["max_mean"] == pytest.approx(np.mean([r["max_coverage"] for r in records]), abs=1e-4)
    assert "Goal coverage over 2 trials" in (out / "summary.md").read_text()


@pytest.mark.parametrize("kwargs, message", [({"execution_noise": -0.001}, "--execution-noise"), ({"n": 1}, "--n"),
                                             ({"min_score": 1.5}, "--min-score")])
def test_bench_push_t_refuses_bad_settings_before_any_work(tmp_path, kwargs, message):
    """`lcdp bench push-t` checks its settings first: a bad one is a clear error, and no demos, training
    or evaluation folder is written."""
    from lcdp.eval.bench.push_t import bench_push_t

    with pytest.raises(ValueError, match=message):
        bench_push_t(tmp_path / "bench", progress=False, **kwargs)
    assert not (tmp_path / "bench").exists()
