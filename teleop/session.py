"""The teleop loop: poll the operator, step the scene at the policy rate, record, save, mirror.

One `tick()` is one policy step:
  1. poll the input source (Meshcat or scripted) and print what it reports (tabs, gamepad);
  2. with no browser tab connected, do nothing else (the episode is paused, not advanced);
  3. episode commands: save (write the episode, then mirror it if it is a task success), discard
     (retry the same seed),
     reset (a new seed), quit;
  4. the mapping turns nudges and stick into the new target; the first move starts recording;
  5. while recording: keep (o_t, a_t), step the env by one control period (simulation and
     rendering), and stop the episode once the task monitor or the time limit ends it.
`run()` calls `tick()` every control period of wall time, sleeping what is left of the period, so the
scene runs in real time while the computer keeps up (a step is ~25 ms of 100 ms for the pushing
scenes on one core); a late step is counted and the schedule restarts from it (no catch-up burst).

Frames pair the observation o_t with the action a_t chosen after seeing it (rollout's
`FrameRecorder`, as in `run_episode`), and a saved episode keeps rollout's `episode_record` of the
last step's info (the monitor's one outcome). An episode lives in memory until saved; `DatasetWriter.add_episode` writes it whole, so killing
the process loses at most the episode in progress (and a mirror being replayed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from lcdp.datagen.dataset import Dataset, DatasetWriter
from lcdp.datagen.rollout import FrameRecorder, dataset_keys, episode_record
from lcdp.teleop import bindings as B
from lcdp.teleop.status import NullStatus


class RealClock:
    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class FastClock(RealClock):
    """Runs the loop as fast as it computes (tests)."""

    def sleep(self, seconds: float) -> None:
        pass


@dataclass
class Timing:
    step_s: list[float] = field(default_factory=list)  # compute time of recorded steps (sim + render + record)
    late: int = 0  # ticks whose compute exceeded the control period

    def summary(self) -> dict:
        if not self.step_s:
            return {"steps": 0, "late": self.late}
        s = np.asarray(self.step_s) * 1000
        return {"steps": len(s), "median_ms": round(float(np.median(s)), 1),
                "p95_ms": round(float(np.percentile(s, 95)), 1), "max_ms": round(float(s.max()), 1),
                "late": self.late}


def _phase(monitor) -> str:
    phase = getattr(monitor, "phase", None)
    if phase is not None:
        return phase
    coverage = getattr(monitor, "coverage", None)
    return f"coverage {coverage:.0%}" if coverage is not None else "-"


class TeleopSession:
    def __init__(self, env, writer: DatasetWriter, source, mapping, *, seed: int = 0, mode: str | None = None,
                 mirrorer=None, no_mirror_reason: str = "", status=None, log=print, clock=None):
        self.env = env
        self.writer = writer
        self.source = source
        self.mapping = mapping
        self.mode = mode
        self.seed = seed
        self.mirrorer = mirrorer
        self.no_mirror_reason = no_mirror_reason
        self.status = status or NullStatus()
        self._log = log
        self.clock = clock or RealClock()
        self.timing = Timing()
        self.saved: list[int] = []  # dataset indices written by this session (teleop and mirror)
        self.saved_teleop = 0
        self.saved_mirror = 0
        self.last = "-"
        self.quit = False
        self.connections = 0
        self._input_stats = {"key_events": 0, "gamepad_steps": 0}
        self.in_dataset = writer.n_episodes
        self.start_episode(seed)

    def log(self, line: str) -> None:
        self.last = line
        self._log(line)

    # ---- episodes ------------------------------------------------------------------------------
    def start_episode(self, seed: int) -> None:
        self.seed = seed
        self.obs, self.info = self.env.reset(seed=seed, mode=self.mode)
        self.ic = self.env.initial_condition
        self.target = np.asarray(self.env.scene.initial_action(self.ic), dtype=float)
        self.recorder = FrameRecorder()
        self.state = "ready"
        self._input_stats = {"key_events": 0, "gamepad_steps": 0}
        self._observe()
        self._log(f"episode: seed {seed}, mode {self.ic.mode} - move to start recording")

    def _observe(self) -> None:
        if hasattr(self.source, "observe"):
            self.source.observe(self.obs)

    @property
    def n_frames(self) -> int:
        return len(self.recorder)

    def save(self) -> None:
        if self.n_frames == 0:
            self.log("save: nothing recorded yet (move first); nothing written")
            return
        frames = self.recorder.frames()
        outcome = episode_record(self.info)
        info = {"initial_condition": self.ic.to_dict(), **outcome, "input": dict(self._input_stats),
                "timing": self.timing.summary(), "over": self.state == "over"}
        index = self.writer.add_episode(
            frames, mode=self.ic.mode, seed=self.seed, source="teleop", task_success=outcome["task_success"],
            manipulation_completion=outcome["manipulation_completion"], info=info,
        )
        self.saved.append(index)
        self.saved_teleop += 1
        self.in_dataset = index + 1
        verdict = "task success" if outcome["task_success"] else f"NOT a task success ({outcome['failure_reason'] or 'unfinished'})"
        self.log(f"saved: episode {index} ({self.n_frames} steps, {outcome['duration']:.1f} s, mode {self.ic.mode}, "
                 f"{verdict})")
        self._mirror(index, frames, outcome)
        if hasattr(self.source, "discard_pending"):
            dropped = self.source.discard_pending()
            if dropped:
                self.log(f"ignored {dropped} key events pressed while saving/mirroring")

    def _mirror(self, index: int, frames: dict, outcome: dict) -> None:
        if self.mirrorer is None:
            if self.no_mirror_reason:
                self.log(f"mirror: none ({self.no_mirror_reason})")
            return
        if not outcome["task_success"]:
            self.log(f"mirror: episode {index} is not a task success, so it is not mirrored")
            return
        self._show(busy=f"mirroring episode {index}...")
        started = self.clock.now()
        episode = self.mirrorer.mirror(self.ic, frames["action"], self.seed)
        took = self.clock.now() - started
        if not episode.task_success:
            self.log(f"mirror: episode {index} mirrored into mode {episode.mode} did NOT succeed "
                     f"({episode.outcome['failure_reason'] or 'unfinished'} after {episode.n_frames} steps); not kept "
                     f"[replayed in {took:.1f} s]")
            return
        m = self.writer.add_episode(
            dataset_keys(episode),
            mode=episode.mode, seed=self.seed, source="mirror", task_success=True,
            manipulation_completion=episode.outcome["manipulation_completion"], mirror_of=index,
            info={"initial_condition": episode.initial_condition, **episode.outcome, "mirror_of": index},
        )
        self.saved.append(m)
        self.saved_mirror += 1
        self.in_dataset = m + 1
        self.log(f"mirror: episode {index} mirrored into mode {episode.mode} succeeded; kept as episode {m} "
                 f"[replayed in {took:.1f} s]")

    # ---- one policy step -----------------------------------------------------------------------
    def tick(self) -> bool:
        """One policy step; False once the operator quit."""
        frame = self.source.poll()
        for line in frame.messages:
            self.log(line)
        self.connections = frame.connections
        if frame.connections == 0:
            self._show()
            return True
        if frame.commands.get(B.QUIT):
            if self.n_frames:
                self.log(f"quit: the unsaved episode in progress ({self.n_frames} steps) is discarded")
            self.log("quit")
            self.quit = True
            self._show()
            return False
        if frame.commands.get(B.SAVE):
            self.save()
            if self.n_frames:
                self.start_episode(self._next_seed())
            self._show()
            return True
        if frame.commands.get(B.DISCARD) or frame.commands.get(B.RESET):
            reset = bool(frame.commands.get(B.RESET))
            if self.n_frames:
                self.log(f"discarded: {self.n_frames} steps not saved")
            self.start_episode(self._next_seed() if reset else self.seed)
            self._show()
            return True

        if self.state in ("ready", "recording") and frame.moved():
            self._input_stats["key_events"] += sum(frame.nudges.values())
            self._input_stats["gamepad_steps"] += int(bool(frame.analog))
            self.target = self.mapping.update(self.target, frame, self.obs)
            if self.state == "ready":
                self.state = "recording"
                self._log(f"recording: seed {self.seed}, mode {self.ic.mode}")
        if self.state == "recording":
            started = self.clock.now()
            action = np.asarray(self.target, dtype=np.float32)
            self.recorder.add(self.obs, action)
            self.obs, self.info = self.env.step(action)
            self._observe()
            self.timing.step_s.append(self.clock.now() - started)
            if self.info["done"]:
                self.state = "over"
                result = "TASK SUCCESS" if self.info["task_success"] else (
                    f"over: {self.info['failure_reason'] or 'ended'}")
                self.log(f"episode over after {self.n_frames} steps ({self.info['t']:.1f} s): {result} - "
                         "Enter saves, Backspace discards")
        self._show()
        return True

    def _next_seed(self) -> int:
        return self.seed + 1

    # ---- status --------------------------------------------------------------------------------
    def status_lines(self, busy: str | None = None) -> tuple[list[str], str]:
        """Short lines (the Meshcat panel is ~35 characters wide) and the status light's state."""
        info, t = self.info, self.info["t"]
        where = f"seed {self.seed} {self.ic.mode}"
        if busy:
            head, light = f"BUSY {busy}", "busy"
        elif self.connections == 0:
            head, light = f"PAUSED (no tab), {where}", "paused"
        elif self.state == "ready":
            head, light = f"READY: move to start, {where}", "ready"
        elif self.state == "recording":
            head, light = f"REC {int(t)}/{int(self.env.spec.time_limit)} s, {where}", "recording"
        else:
            head, light = f"OVER {t:.1f} s: Enter saves, {where}", "over"
        success = bool(info["task_success"])
        if success and light in ("recording", "over"):
            light = "success"
        verdict = "SUCCESS" if success else (f"failed: {info['failure_reason']}" if info["failure_reason"]
                                             else "no success yet")
        task = f"{_phase(self.env.monitor)}, {verdict}"
        events = ", ".join(f"{e['event']} {e['t']:.0f}s" for e in info["events"]) or "none yet"
        saved = f"{self.saved_teleop} + {self.saved_mirror} mirror ({self.in_dataset} in file)"
        return [head, task, events, saved, self.last], light

    def _show(self, busy: str | None = None) -> None:
        lines, light = self.status_lines(busy)
        self.status.show(lines, light)
        self.status.target(self.mapping.marker_xyz(self.target))

    # ---- the real-time loop ----------------------------------------------------------------------
    def run(self, max_ticks: int | None = None) -> None:
        period = self.env.scene.control_period
        next_t = self.clock.now()
        ticks = 0
        while not self.quit and (max_ticks is None or ticks < max_ticks):
            if not self.tick():
                break
            ticks += 1
            next_t += period
            now = self.clock.now()
            if now > next_t:
                if self.state == "recording":
                    self.timing.late += 1
                next_t = now
            else:
                self.clock.sleep(next_t - now)


def next_free_seed(path, start: int | None) -> int:
    """`start` if given, else one past the largest seed already in the dataset (0 for a new one)."""
    if start is not None:
        return start
    try:
        ds = Dataset(path)
    except Exception:
        return 0
    return int(ds.seeds().max()) + 1 if ds.n_episodes else 0
