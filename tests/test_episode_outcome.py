"""The episode outcome is one typed record: what trials.jsonl and datasets store is its `to_record()`,
with the keys (and their order) the files have always had, so old files read back and the metrics
find what they count."""

import json

import numpy as np
import shapely

from lcdp import envs
from lcdp.datagen.rollout import run_episode
from lcdp.envs.monitor import CoverageMonitor, EpisodeOutcome, MemoryTaskMonitor, episode_outcome
from lcdp.eval.metrics import summarize

# lines as the runner wrote them before the outcome was typed (keys of a trials.jsonl record, in order)
OLD_MEMORY_TRIAL = ('{"trial": 3, "seed": 1000003, "mode": "left", "task_success": true, "manipulation_completion": true, '
                    '"events": [{"event": "center", "t": 1.0}, {"event": "neutral", "t": 2.0}, '
                    '{"event": "returned", "t": 3.5, "detail": "left"}], "failure_reason": null, "sim_time": 3.5}')
OLD_COVERAGE_TRIAL = ('{"trial": 0, "seed": 7, "mode": "default", "task_success": false, "manipulation_completion": false, '
                      '"events": [], "failure_reason": "timeout", "coverage": 0.8, "max_coverage": 0.8, "sim_time": 30.0}')


def _returned_left(mode: str = "left") -> EpisodeOutcome:
    monitor = MemoryTaskMonitor(mode)
    monitor.update(1.0, at_center=True, at_spawn=None, at_neutral=False, dropped=False)
    monitor.update(2.0, at_center=False, at_spawn=None, at_neutral=True, dropped=False)
    monitor.update(3.5, at_center=False, at_spawn="left", at_neutral=False, dropped=False)
    return episode_outcome(monitor, 3.5, 20.0)


def _covered_timeout() -> EpisodeOutcome:
    monitor = CoverageMonitor(shapely.box(0, 0, 1, 1), 0.9)
    monitor.update(0.5, object_polygon=shapely.box(0.2, 0, 1.2, 1), dropped=False)
    return episode_outcome(monitor, 30.0, 30.0)


def _trial_line(trial: int, seed: int, mode: str, outcome: EpisodeOutcome, sim_time: float) -> str:
    return json.dumps({"trial": trial, "seed": seed, "mode": mode, **outcome.to_record(), "sim_time": sim_time})


def test_a_record_is_byte_for_byte_what_the_files_hold_and_reads_back():
    home, covered = _returned_left(), _covered_timeout()
    assert _trial_line(3, 1000003, "left", home, 3.5) == OLD_MEMORY_TRIAL
    assert _trial_line(0, 7, "default", covered, 30.0) == OLD_COVERAGE_TRIAL
    for outcome, line in ((home, OLD_MEMORY_TRIAL), (covered, OLD_COVERAGE_TRIAL)):
        read = EpisodeOutcome.from_record(json.loads(line))
        assert read == outcome and read.done
        assert json.dumps(read.to_record()) == json.dumps(outcome.to_record())


def test_an_aborted_episode_is_over_and_failed_whatever_the_monitor_saw():
    monitor = CoverageMonitor(shapely.box(0, 0, 1, 1), 0.5)
    monitor.update(0.5, object_polygon=shapely.box(0, 0, 1, 1), dropped=False)  # covered: a success so far
    outcome = episode_outcome(monitor, 1.0, 30.0, aborted="invalid_action")
    assert (outcome.task_success, outcome.manipulation_completion, outcome.done) == (False, False, True)
    assert outcome.failure_reason == "invalid_action" and outcome.max_coverage == 1.0


def test_the_record_keys_are_the_ones_the_metrics_count():
    records = [json.loads(OLD_MEMORY_TRIAL), json.loads(_trial_line(4, 1000004, "right", _returned_left("right"), 3.5))]
    summary = summarize("push-return", records, memory_task=True, sides=("left", "right"))
    assert summary["metrics"]["task_success"]["k"] == 1
    assert summary["metrics"]["manipulation_completion"]["k"] == 2
    assert summary["failure_reasons"] == {"wrong_side": 1}
    assert summary["side_independence"]["table"] == [[1, 0], [1, 0]]  # read from the "returned" event
    assert summary["pass_throughs"]["k"] == 0  # read from the events: both visited neutral
    pushed = summarize("push-t", [json.loads(OLD_COVERAGE_TRIAL)], memory_task=False, coverage_threshold=0.95)
    assert pushed["failure_reasons"] == {"timeout": 1}
    assert pushed["coverage"]["max_mean"] == 0.8 and pushed["coverage"]["score_mean"] == round(0.8 / 0.95, 4)


class _Hold:
    def reset(self, ic, rng):
        self.action = None

    def act(self, obs):
        return obs["proprio"][:2]


def test_a_dataset_episode_keeps_the_outcome_with_its_figures_in_the_stored_order():
    env = envs.make("push-t", cameras=False)
    episode = run_episode(env, _Hold(), seed=0, max_steps=2)
    assert list(episode.outcome) == ["task_success", "manipulation_completion", "events", "failure_reason",
                                     "clipped_actions", "coverage", "max_coverage", "duration"]
    assert EpisodeOutcome.from_record(episode.outcome).coverage == episode.outcome["coverage"]
    assert np.isclose(episode.outcome["duration"], 2 * env.scene.control_period)
