"""Task monitors: the single source of task progress and success.

A monitor watches the object and the robot once per policy step and records events; datagen keeps
demos by it, teleop shows it live, eval scores with it, sim-robot reports it.

Memory tasks (push-and-return, grasp-and-return):
- *task success*: the object reached the center, the robot then visited the neutral configuration,
  and the object was then returned to the spawn location it came from;
- *manipulation completion*: the object reached the center and was then returned to *either* spawn
  location (the paper's definition: the memory requirement relaxed).
An episode is over once the object is returned somewhere after the center, or leaves the table.

`episode_outcome` turns a monitor, the time and the time limit into the one `EpisodeOutcome` every
loop that steps a scene reports (Env, the eval runner, sim-robot, teleop); its `to_record()` is
what trials.jsonl and datasets store.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely import affinity


def place(footprint: shapely.Polygon, x: float, y: float, yaw: float) -> shapely.Polygon:
    """A body-frame footprint placed at a planar pose."""
    return affinity.translate(affinity.rotate(footprint, yaw, origin=(0, 0), use_radians=True), x, y)


def overlap_fraction(part: shapely.Polygon, region: shapely.Polygon) -> float:
    """Fraction of `part`'s area that lies inside `region`."""
    return float(part.intersection(region).area / part.area)


@dataclass
class Event:
    name: str
    t: float
    detail: str = ""

    def to_dict(self) -> dict:
        out = {"event": self.name, "t": round(self.t, 4)}
        if self.detail:
            out["detail"] = self.detail
        return out


@dataclass
class MemoryTaskMonitor:
    """Events of a center-neutral-return task; the scene decides what "at" means for each place.

    Call `update(t, at_center, at_spawn, at_neutral, dropped)` once per policy step, where
    `at_spawn` is the name of the spawn location the object is at (or None).
    """

    mode: str
    events: list[Event] = field(default_factory=list)
    phase: str = "to_center"  # to_center -> to_neutral -> to_return -> done
    returned_to: str | None = None
    dropped: bool = False

    def update(self, t: float, *, at_center: bool, at_spawn: str | None, at_neutral: bool, dropped: bool) -> None:
        if self.phase == "done":
            return
        if dropped:
            self.dropped = True
            self._event("dropped", t)
            self.phase = "done"
            return
        if self.phase == "to_center" and at_center:
            self._event("center", t)
            self.phase = "to_neutral"
        if self.phase == "to_neutral" and at_neutral:
            self._event("neutral", t)
            self.phase = "to_return"
        if self.phase in ("to_neutral", "to_return") and at_spawn is not None:
            self.returned_to = at_spawn
            self._event("returned", t, at_spawn)
            self.phase = "done"

    def _event(self, name: str, t: float, detail: str = "") -> None:
        self.events.append(Event(name, t, detail))

    def has(self, name: str) -> bool:
        return any(e.name == name for e in self.events)

    @property
    def done(self) -> bool:
        return self.phase == "done"

    @property
    def manipulation_completion(self) -> bool:
        return self.has("center") and self.returned_to is not None

    @property
    def task_success(self) -> bool:
        return self.manipulation_completion and self.has("neutral") and self.returned_to == self.mode

    @property
    def failure_reason(self) -> str | None:
        """Why the episode failed so far (None while it may still succeed or once it has)."""
        if self.task_success:
            return None
        if self.dropped:
            return "dropped"
        if self.returned_to is not None:
            return "skipped_neutral" if self.returned_to == self.mode else "wrong_side"
        return None

    def outcome(self) -> dict:
        return {
            "task_success": self.task_success,
            "manipulation_completion": self.manipulation_completion,
            "events": [e.to_dict() for e in self.events],
        }


@dataclass
class CoverageMonitor:
    """push-T: success once the object covers at least `fraction` of the goal region's area, seen at a
    policy step; the episode ends then (or when the object leaves the table, or at the time limit).
    `coverage` is the fraction covered at the last step seen, `max_coverage` the largest seen."""

    goal: shapely.Polygon
    fraction: float
    mode: str = "default"
    events: list[Event] = field(default_factory=list)
    coverage: float = 0.0
    max_coverage: float = 0.0
    dropped: bool = False

    def update(self, t: float, *, object_polygon: shapely.Polygon, dropped: bool) -> None:
        if self.done:
            return
        if dropped:
            self.dropped = True
            self.events.append(Event("dropped", t))
            return
        self.coverage = float(object_polygon.intersection(self.goal).area / self.goal.area)
        self.max_coverage = max(self.max_coverage, self.coverage)
        if self.coverage >= self.fraction:
            self.events.append(Event("goal", t, f"coverage {self.coverage:.3f}"))

    @property
    def task_success(self) -> bool:
        return any(e.name == "goal" for e in self.events)

    @property
    def manipulation_completion(self) -> bool:
        return self.task_success

    @property
    def done(self) -> bool:
        return self.task_success or self.dropped

    @property
    def failure_reason(self) -> str | None:
        return "dropped" if self.dropped else None

    def outcome(self) -> dict:
        return {
            "task_success": self.task_success,
            "manipulation_completion": self.manipulation_completion,
            "coverage": round(self.coverage, 4),
            "max_coverage": round(self.max_coverage, 4),
            "events": [e.to_dict() for e in self.events],
        }


FAILURE_REASONS = ("timeout", "wrong_side", "skipped_neutral", "dropped", "invalid_action", "simulator_error")


@dataclass(frozen=True)
class EpisodeOutcome:
    """How an episode went, as every loop that steps a scene reports it: the monitor's verdict and
    events, why it failed (None while it may still succeed, or once it has), whether it is over, and
    a coverage task's goal coverage (push-T: final and largest; None for other tasks).

    `to_record()` is what trials.jsonl and a dataset's episode info store; `from_record` reads it back
    (from those files, old ones included, or from an `Env` step's info)."""

    task_success: bool
    manipulation_completion: bool
    events: tuple[dict, ...]
    failure_reason: str | None
    done: bool = True
    coverage: float | None = None
    max_coverage: float | None = None

    def to_record(self, **loop_figures) -> dict:
        """The stored keys, in the order records have always had them; `loop_figures` (what the loop
        adds, e.g. a dataset's `clipped_actions`) come before the coverage, where datasets keep them."""
        record = {
            "task_success": self.task_success,
            "manipulation_completion": self.manipulation_completion,
            "events": [dict(e) for e in self.events],
            "failure_reason": self.failure_reason,
            **loop_figures,
        }
        if self.coverage is not None:
            record.update(coverage=self.coverage, max_coverage=self.max_coverage)
        return record

    @classmethod
    def from_record(cls, record: dict) -> "EpisodeOutcome":
        """The outcome a record (or an `Env` step's info) holds; a stored record is of an episode that is over."""
        return cls(
            task_success=bool(record["task_success"]),
            manipulation_completion=bool(record["manipulation_completion"]),
            events=tuple(dict(e) for e in record.get("events") or ()),
            failure_reason=record.get("failure_reason"),
            done=bool(record.get("done", True)),
            coverage=record.get("coverage"),
            max_coverage=record.get("max_coverage"),
        )


def episode_outcome(monitor, t: float, time_limit: float, aborted: str | None = None) -> EpisodeOutcome:
    """The outcome of an episode at time `t`.

    `aborted` names a reason the loop itself ended the episode (`invalid_action`, `simulator_error`):
    an aborted episode is over and counts as failed, whatever the monitor saw. An episode that reaches
    `time_limit` without succeeding fails with `timeout` unless the monitor already knows why.
    """
    seen = monitor.outcome()
    metrics = {"coverage": seen.get("coverage"), "max_coverage": seen.get("max_coverage")}
    events = tuple(seen["events"])
    if aborted is not None:
        if aborted not in FAILURE_REASONS:
            raise ValueError(f"unknown failure reason {aborted!r}")
        return EpisodeOutcome(False, False, events, aborted, done=True, **metrics)
    timed_out = t >= time_limit - 1e-9
    reason = monitor.failure_reason
    if reason is None and timed_out and not seen["task_success"]:
        reason = "timeout"
    return EpisodeOutcome(bool(seen["task_success"]), bool(seen["manipulation_completion"]), events, reason,
                          done=bool(monitor.done or timed_out), **metrics)


def yaw_of(rotation: np.ndarray) -> float:
    return float(np.arctan2(rotation[1, 0], rotation[0, 0]))
