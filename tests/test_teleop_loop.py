"""The teleop loop without a browser: input sources, mappings, the session's episode handling."""

import dataclasses
import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

import lcdp.envs as envs
from lcdp.datagen.dataset import Dataset, DatasetWriter
from lcdp.datagen.rollout import episode_record
from lcdp.teleop import bindings as B
from lcdp.teleop.cli import open_session
from lcdp.teleop.inputs import InputFrame, MeshcatInput, ScriptedInput, dead_zone, gamepad_motion
from lcdp.teleop.mapping import ArmMapping, PlanarMapping
from lcdp.teleop.mirroring import Mirrorer
from lcdp.teleop.session import FastClock, TeleopSession

PUSH_RETURN = envs.TASKS["push-return"]


@pytest.fixture(scope="module")
def env():
    return envs.make("push-return", cameras=False)


@pytest.fixture
def meshcat():
    from pydrake.geometry import Meshcat, MeshcatParams

    params = MeshcatParams()
    params.port = 0  # any free port
    return Meshcat(params)


def session(env, tmp_path, frames, **kw):
    writer = DatasetWriter(tmp_path / "d.zarr", env.spec.to_meta())
    lines = []
    s = TeleopSession(env, writer, ScriptedInput(frames), PlanarMapping.for_scene(env.scene),
                      seed=kw.pop("seed", 5), mode=kw.pop("mode", "left"), log=lines.append, clock=FastClock(), **kw)
    return s, lines


def as_json(record: dict) -> dict:
    return json.loads(json.dumps(record))


def nudge(motion, n=1, **kw):
    return InputFrame(nudges={motion: n}, **kw)


def cmd(command, **kw):
    return InputFrame(commands={command: 1}, **kw)


# ---- gamepad and mappings ----------------------------------------------------------------------
def test_dead_zone_and_gamepad_axes():
    assert np.all(dead_zone([0.1, -0.1]) == 0)  # |v| = 0.14 < 0.15
    np.testing.assert_allclose(dead_zone([1.0, 0.0]), [1.0, 0.0])
    np.testing.assert_allclose(dead_zone([0.575, 0.0]), [0.5, 0.0])  # rescaled from the zone's edge
    # Browser axes: x right, y down. Full left stick right -> "right"; pushed forward (y = -1) -> "up".
    assert gamepad_motion([1.0, 0.0, 0, 0], [0] * 17, arm=False) == {"right": 1.0}
    assert gamepad_motion([0.0, -1.0, 0, 0], [0] * 17, arm=False) == {"up": 1.0}
    assert gamepad_motion([0.05, 0.05, 0, 0], [0] * 17, arm=False) == {}  # resting noise
    arm = gamepad_motion([0, 0, 0, -1.0], [0, 0, 0, 0, 0, 0, 0.0, 1.0], arm=True)
    assert arm == {"raise": 1.0, "yaw": 1.0}


def test_planar_mapping_steps_clips_and_limits_the_lead(env):
    m = PlanarMapping.for_scene(env.scene)
    obs = {"proprio": np.array([0.0, 0.0], dtype=np.float32)}
    t = m.update(np.zeros(2), nudge(B.RIGHT, 2), obs)
    np.testing.assert_allclose(t, [2 * m.step, 0.0])
    t = m.update(np.zeros(2), nudge(B.UP), obs)
    np.testing.assert_allclose(t, [0.0, m.step])
    t = m.update(np.zeros(2), InputFrame(analog={"right": 1.0}), obs)
    np.testing.assert_allclose(t, [m.speed * m.dt, 0.0])
    t = m.update(np.zeros(2), nudge(B.LEFT, 100), obs)  # a burst of key events: at most max_lead ahead
    np.testing.assert_allclose(t, [-m.max_lead, 0.0])
    corner = np.asarray(env.scene.workspace.hi)
    t = m.update(corner, nudge(B.RIGHT, 3), {"proprio": corner.astype(np.float32)})
    np.testing.assert_allclose(t, corner)  # stays in the workspace


def test_arm_mapping_moves_raises_yaws_and_toggles_the_gripper():
    m = ArmMapping(dt=0.1, open_width=0.1, closed_width=0.0)
    target = np.concatenate([[0.5, 0.0, 0.3], np.diag([1.0, -1.0, -1.0]).reshape(-1), [0.1]])
    t = m.update(target, InputFrame(nudges={B.UP: 1, B.LEFT: 2, B.RAISE: 1, B.YAW_PLUS: 10},
                                    commands={B.GRIPPER: 1}), {})
    np.testing.assert_allclose(t[:3], [0.5 - m.step, -2 * m.step, 0.3 + m.step])
    R = t[3:12].reshape(3, 3)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.degrees(np.arctan2(R[1, 0], R[0, 0])) == pytest.approx(30.0)
    assert t[12] == 0.0  # closed
    assert m.update(t, InputFrame(commands={B.GRIPPER: 1}), {})[12] == 0.1  # and open again


# ---- the session ---------------------------------------------------------------------------------
def test_keys_record_an_episode_that_moves_the_pusher_and_save_writes_it(env, tmp_path):
    s, lines = session(env, tmp_path, [InputFrame()] * 3 + [nudge(B.RIGHT, 2)] * 10 + [InputFrame()] * 5
                       + [cmd(B.SAVE)], mirrorer=Mirrorer(PUSH_RETURN, PUSH_RETURN.mirror_for(env.scene)))
    for _ in range(18):
        s.tick()
    record = episode_record(s.info)  # the outcome of the last recorded step
    s.tick()  # Enter
    ds = Dataset(tmp_path / "d.zarr")
    assert ds.n_episodes == 1 and ds.sources() == ["teleop"] and ds.modes() == ["left"]
    ep = ds.episode(0)
    assert len(ep["action"]) == 15  # idle frames before the first move are not recorded
    assert ep["proprio"][-1, 0] - ep["proprio"][0, 0] > 0.05 and abs(ep["proprio"][-1, 1] - ep["proprio"][0, 1]) < 1e-3
    np.testing.assert_allclose(ep["action"][9], [0.1, -0.17], atol=1e-6)  # 20 nudges of 5 mm from (0, -0.17)
    meta = ds.episode_meta(0)
    assert meta.seed == 5 and meta.info["input"]["key_events"] == 20 and not meta.task_success
    assert {k: meta.info[k] for k in record} == as_json(record)  # rollout's one outcome, nothing of its own
    assert (meta.task_success, meta.manipulation_completion) == (record["task_success"],
                                                                 record["manipulation_completion"])
    assert any(line.startswith("saved: episode 0") for line in lines)
    assert any("not a task success, so it is not mirrored" in line for line in lines)
    assert s.seed == 6 and s.state == "ready"  # the next episode waits for a move


def test_discard_reset_quit_and_an_empty_save_write_nothing(env, tmp_path):
    frames = [cmd(B.SAVE), nudge(B.UP), nudge(B.UP), cmd(B.DISCARD), nudge(B.UP), cmd(B.RESET), nudge(B.DOWN),
              cmd(B.QUIT)]
    s, lines = session(env, tmp_path, frames)
    seeds = []
    while s.tick():
        seeds.append(s.seed)
    assert seeds == [5, 5, 5, 5, 5, 6, 6]
    assert Dataset(tmp_path / "d.zarr").n_episodes == 0
    assert "save: nothing recorded yet (move first); nothing written" in lines
    assert lines.count("discarded: 2 steps not saved") == 1 and "discarded: 1 steps not saved" in lines
    assert "quit: the unsaved episode in progress (1 steps) is discarded" in lines


def test_no_browser_connected_pauses_the_episode(env, tmp_path):
    frames = [nudge(B.RIGHT)] * 3 + [nudge(B.RIGHT, connections=0)] * 5 + [nudge(B.RIGHT)] * 2
    s, _ = session(env, tmp_path, frames)
    for _ in range(10):
        s.tick()
    assert s.n_frames == 5 and s.info["step"] == 5


# ---- Meshcat input logic, with a stand-in for Meshcat --------------------------------------------
class FakeMeshcat:
    def __init__(self):
        self.clicks, self.connections = {}, 0
        self.pad = SimpleNamespace(index=None, axes=[], button_values=[])

    def AddButton(self, name, keycode=""):
        self.clicks[name] = 0

    def GetButtonClicks(self, name):
        return self.clicks[name]

    def GetNumActiveConnections(self):
        return self.connections

    def GetGamepad(self):
        return self.pad

    def web_url(self):
        return "http://localhost:1"

    def press(self, keycode, n=1):
        label = next(b.label for b in B.key_bindings(envs.PUSHER) if b.keycode == keycode)
        self.clicks[label] += n


def test_meshcat_input_counts_clicks_since_the_last_poll_and_reports_tabs():
    mc = FakeMeshcat()
    src = MeshcatInput(mc, envs.PUSHER)
    f = src.poll()
    assert f.connections == 0 and not f.moved() and f.messages == []
    mc.connections = 1
    mc.press("ArrowLeft", 3)
    mc.press("KeyA", 2)
    mc.press("Enter")
    f = src.poll()
    assert f.nudges == {B.LEFT: 5} and f.commands == {B.SAVE: 1} and f.messages == ["browser: 1 tab connected"]
    assert src.poll().nudges == {}
    mc.press("ArrowUp", 4)  # pressed while the loop was busy (mirroring): dropped, not applied later
    assert src.discard_pending() == 4 and src.poll().nudges == {}
    mc.connections = 2
    assert "another tab connected (2 open)" in src.poll().messages[0]
    mc.connections = 0
    assert "no tab connected" in src.poll().messages[0]


def test_gamepad_appearing_mid_session_moves_and_a_stale_one_is_ignored():
    mc = FakeMeshcat()
    mc.connections = 1
    src = MeshcatInput(mc, envs.PUSHER)
    assert not src.poll().gamepad  # keyboard only
    mc.pad = SimpleNamespace(index=0, axes=[0.8, 0.0, 0.0, 0.0], button_values=[0.0] * 17)
    f = src.poll()
    assert f.gamepad and f.analog["right"] > 0.7 and f.messages == ["gamepad: connected (left stick moves)"]
    buttons = [0.0] * 17
    buttons[B.GAMEPAD_BUTTONS[B.SAVE]] = 1.0
    mc.pad = SimpleNamespace(index=0, axes=[0.8, 0.0, 0.0, 0.0], button_values=buttons)
    assert src.poll().commands == {B.SAVE: 1}
    assert src.poll().commands == {}  # held, not pressed again
    # The tab closes with the stick held: Meshcat keeps the last state, which must not keep moving.
    mc.connections = 0
    src.poll()
    mc.connections = 1
    f = src.poll()
    assert not f.analog and not f.commands
    mc.pad = SimpleNamespace(index=0, axes=[0.0, 0.0, 0.0, 0.0], button_values=[0.0] * 17)
    f = src.poll()
    assert f.gamepad and f.analog == {} and "gamepad: connected (left stick moves)" in f.messages


# ---- the command line and the registry ---------------------------------------------------------
def test_help_lists_the_bindings_per_robot_kind_with_the_registered_tasks():
    out = subprocess.run([sys.executable, "-m", "lcdp.cli", "teleop", "--help"], capture_output=True, text=True,
                         timeout=60).stdout
    for text in ("ArrowUp/W", "Enter save", "Backspace discard", "R discard and reset", "Esc quit", "left stick"):
        assert text in out
    pushers = ", ".join(envs.TASKS.names(where=lambda t: t.robot == envs.PUSHER))
    arms = ", ".join(envs.TASKS.names(where=lambda t: t.robot == envs.ARM))
    assert f"planar pusher ({pushers}): right = +x" in out
    assert f"arm ({arms}): the view faces the arm" in out and f"arm ({arms}) also: right stick" in out


def test_an_unknown_task_is_refused_listing_the_registered_ones(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "lcdp.cli", "teleop", "push-sideways", "--out",
                           str(tmp_path / "x.zarr")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "push-sideways" in proc.stderr
    assert all(name in proc.stderr for name in envs.TASKS), proc.stderr
    assert not (tmp_path / "x.zarr").exists()


def test_push_t_demo_records_its_outcome_and_says_it_is_not_mirrored(meshcat, tmp_path):
    task = envs.TASKS["push-t"]
    writer = DatasetWriter(tmp_path / "t.zarr", task.spec.to_meta())
    lines = []
    s = open_session(task, meshcat, writer, seed=0, cameras=False, log=lines.append,
                     source=ScriptedInput([nudge(B.DOWN, 2)] * 5 + [cmd(B.SAVE)]))
    assert s.mirrorer is None and isinstance(s.mapping, PlanarMapping)
    for _ in range(5):
        s.tick()
    record = episode_record(s.info)
    s.tick()
    ds = Dataset(tmp_path / "t.zarr")
    assert ds.n_episodes == 1 and ds.episode(0)["proprio"].shape == (5, 3)
    action = ds.episode(0)["action"]
    assert action[-1, 1] < action[0, 1] - 0.02 and action[-1, 0] == pytest.approx(action[0, 0])  # down = -y
    meta = ds.episode_meta(0)
    assert "coverage" in record and {k: meta.info[k] for k in record} == as_json(record)
    assert "mirror: none (push-t has no mirror (its TaskDef's mirror is None): demos are not mirrored)" in lines


def test_arm_bindings_and_mapping_drive_an_arm_task_registered_under_another_name(meshcat, tmp_path):
    task = dataclasses.replace(envs.TASKS["grasp-return"], name="lift-and-carry")  # a plugin's arm task
    writer = DatasetWriter(tmp_path / "g.zarr", task.spec.to_meta())
    operator = open_session(task, meshcat, writer, seed=0, mode="left", cameras=False, log=lambda line: None)
    # (it keeps grasp-return's mirror: tests/test_teleop_mirror.py mirrors an arm demo)
    assert isinstance(operator.mapping, ArmMapping) and operator.mirrorer is not None
    for binding in B.key_bindings(envs.ARM):  # the arm's keys are the Meshcat buttons
        assert meshcat.GetButtonClicks(binding.label) == 0
    plan = ([nudge(B.DOWN, 2)] * 10 + [nudge(B.LOWER, 2)] * 10 + [nudge(B.YAW_PLUS, 2)] * 5 + [cmd(B.GRIPPER)]
            + [InputFrame()] * 10 + [cmd(B.SAVE)])
    lines = []
    s = TeleopSession(operator.env, writer, ScriptedInput(plan), operator.mapping, seed=0, mode="left",
                      mirrorer=operator.mirrorer, log=lines.append, clock=FastClock())
    for _ in plan:
        s.tick()
    assert "mirror: episode 0 is not a task success, so it is not mirrored" in lines  # only successes are
    ds = Dataset(tmp_path / "g.zarr")
    assert ds.attrs["task"] == "lift-and-carry"
    p = ds.episode(0)["proprio"]
    # down = +x (away from the base; the view faces the arm): 20 nudges of 5 mm, from neutral toward the center
    assert p[-1, 0] - p[0, 0] == pytest.approx(0.10, abs=0.01)
    assert p[-1, 2] - p[0, 2] == pytest.approx(-0.10, abs=0.01)  # Q lowers
    R = p[-1, 3:12].reshape(3, 3) @ p[0, 3:12].reshape(3, 3).T
    assert np.degrees(np.arctan2(R[1, 0], R[0, 0])) == pytest.approx(30.0, abs=2.0)  # 10 presses of 3 degrees
    assert p[0, 12] > 0.05 and p[-1, 12] < 0.01  # the gripper toggled closed
