"""The push-and-return failure classes and the departure pose, on synthetic step logs."""

import numpy as np

from lcdp.eval.experiments.push_return_failures import classify, departure

CENTER = np.array([0.0, 0.10])
YAW0 = np.pi / 4


def _log(block_path, yaw, pusher=(0.0, -0.17)):
    block = np.asarray(block_path, dtype=float)
    n = len(block)
    state = np.column_stack([block, np.full(n, yaw), np.tile(pusher, (n, 1))])
    return {"t": np.arange(n) * 0.1, "state": state}


def _record(events, success=False, mode="left"):
    return {"trial": 0, "mode": mode, "task_success": success, "events": events, "failure_reason": None if success else "timeout"}


def test_trials_that_never_reach_the_center_are_told_apart_by_how_close_and_how_square():
    toward = np.linspace([-0.15, -0.05], CENTER - [0.0, 0.015], 20)  # stops 15 mm short
    assert classify(_log(toward, YAW0), _record([]), CENTER, YAW0)["class"] == "short_square"
    # a square's yaw counts modulo 90 degrees: 45 + 90 is as square as 45
    assert classify(_log(toward, YAW0 + np.pi / 2), _record([]), CENTER, YAW0)["class"] == "short_square"
    turned = classify(_log(toward, YAW0 + np.deg2rad(20)), _record([]), CENTER, YAW0)
    assert turned["class"] == "short_turned" and abs(turned["yaw_error_deg"] - 20) < 0.1
    far = np.linspace([-0.15, -0.05], CENTER - [0.0, 0.05], 20)
    info = classify(_log(far, YAW0), _record([]), CENTER, YAW0)
    assert info["class"] == "short_far" and abs(info["closest_mm"] - 50) < 0.1


def test_returns_are_split_by_the_visit_to_neutral():
    path = np.linspace([-0.15, -0.05], CENTER, 20)
    center = {"event": "center", "t": 1.0}
    neutral = {"event": "neutral", "t": 1.5}
    back = {"event": "returned", "t": 1.9, "detail": "right"}
    assert classify(_log(path, YAW0), _record([center, neutral, back]), CENTER, YAW0)["class"] == "wrong_side"
    assert classify(_log(path, YAW0), _record([center, back]), CENTER, YAW0)["class"] == "pass_through"
    assert classify(_log(path, YAW0), _record([center]), CENTER, YAW0)["class"] == "after_center"


def test_the_departure_pose_is_taken_when_the_pusher_leaves_neutral():
    n = 20
    block = np.tile(CENTER, (n, 1))
    block[:, 0] += np.arange(n) * 1e-4  # the block's x tells the tick
    log = _log(block, YAW0)
    log["state"][12:, 3] = 0.01 * np.arange(1, n - 11)  # the pusher rests at neutral until tick 11
    record = _record([{"event": "center", "t": 0.2}, {"event": "neutral", "t": 0.5},
                      {"event": "returned", "t": 1.9, "detail": "left"}])
    d = departure(log, record)
    # tick 12 is 1 cm from where it arrived (tick 5), the first more than 5 mm away
    assert d["returned"] == "left" and abs(d["pose"][0] - 12e-4) < 1e-9
    assert departure(log, _record([{"event": "center", "t": 0.2}])) is None
