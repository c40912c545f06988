"""External policies in `lcdp eval`: a LeRobot-style Python policy (`--policy py:`), policy servers
(`--policy remote:`) that work, die, stall or talk garbage, and the reference expert server."""

from __future__ import annotations

import ast
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("msgpack")

from lcdp.tests.helpers import run_lcdp  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SERVER = ROOT / "examples" / "remote_policy_server.py"

# A policy written the way LeRobot's are: an observation queue of n_obs_steps, a chunk predicted from
# the stacked queue, `select_action` returning one action of it at a time. No lcdp import.
LEROBOT_STYLE = '''
from collections import deque

import numpy as np


class QueuePolicy:
    obs_type = "state"

    def __init__(self, n_obs_steps=2, n_action_steps=4, speed=0.01):
        self.n_obs_steps, self.n_action_steps, self.speed = n_obs_steps, n_action_steps, speed
        self.reset()

    def reset(self):
        self._observations = deque(maxlen=self.n_obs_steps)
        self._actions = deque()

    def _predict_chunk(self, batch):
        """Toward the block from the mean of the queued pusher positions, `speed` further each step."""
        pusher = batch["agent_pos"].mean(axis=0)
        block = batch["environment_state"][-1, :2]
        heading = (block - pusher) / max(float(np.linalg.norm(block - pusher)), 1e-9)
        return np.stack([pusher + self.speed * (k + 1) * heading for k in range(self.n_action_steps)])

    def select_action(self, observation):
        self._observations.append(observation)
        while len(self._observations) < self.n_obs_steps:  # episode start: repeat the first frame
            self._observations.appendleft(observation)
        if not self._actions:
            batch = {key: np.stack([o[key] for o in self._observations]) for key in observation}
            self._actions.extend(self._predict_chunk(batch))
        return self._actions.popleft()

    def act(self, observation):
        return self.select_action(observation)[None]


def make_policy():
    return QueuePolicy()


class NanPolicy(QueuePolicy):
    def act(self, observation):
        return np.full((3, 2), np.nan)


class WideChunk(QueuePolicy):
    def act(self, observation):
        return np.zeros((3, 5))


class PixelsPolicy(QueuePolicy):
    obs_type = "pixels_agent_pos"

    def act(self, observation):
        assert sorted(observation) == ["agent_pos", "pixels"], sorted(observation)
        for image in observation["pixels"].values():
            assert image.shape == (128, 128, 3) and image.dtype == np.uint8 and image.any()
        return np.stack([observation["agent_pos"]] * 2)
'''


@pytest.fixture
def policy_module(tmp_path, monkeypatch):
    (tmp_path / "lerobot_style.py").write_text(LEROBOT_STYLE)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def _records(out: Path) -> list[dict]:
    lines = (out / "trials.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]  # every line whole
    return sorted(records, key=lambda r: r["trial"])


def _pythonpath(*extra) -> dict:
    return {"PYTHONPATH": os.pathsep.join([*map(str, extra), os.environ.get("PYTHONPATH", "")])}


def test_the_test_policy_imports_no_lcdp(policy_module):
    tree = ast.parse((policy_module / "lerobot_style.py").read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert imported == {"collections", "numpy"}


@pytest.mark.slow
def test_lerobot_style_policy_through_eval_equals_gym_rollout(policy_module, tmp_path):
    """Spawned workers import the factory themselves; --resume adds to the records; each trial ends where
    the same policy stepped through the Gymnasium env with that seed ends (to 1 mm: an evaluation tick
    and a Gym step may differ by one plant substep, see lcdp.envs.benchmark; a tick late would be ~10 mm).
    1.2 s keeps the pusher, heading for the block at 1 cm a step, short of touching it: a contact made a
    substep earlier in one of the two would leave the block millimetres apart."""
    gymnasium = pytest.importorskip("gymnasium")
    out = tmp_path / "eval"
    args = ["eval", "push-return", "--policy", "py:lerobot_style:make_policy", "--time-limit", "1.2",
            "--out", out, "--quiet"]
    run_lcdp(*args, "--trials", "2", check=True, env=_pythonpath(policy_module))
    proc = run_lcdp(*args, "--trials", "4", "--resume", "--workers", "2", check=True, env=_pythonpath(policy_module))
    records = _records(out)
    assert [r["trial"] for r in records] == [0, 1, 2, 3]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["trials"] == 4 and summary["policy_info"]["kind"] == "py"
    assert all(r["failure_reason"] == "timeout" for r in records)

    import lcdp.envs.gym  # noqa: F401
    from lerobot_style import make_policy

    env = gymnasium.make("lcdp/PushReturn-v0")
    for record in records:
        policy = make_policy()
        policy.reset()
        obs, info = env.reset(seed=record["seed"], options={"mode": record["mode"]})
        for _ in range(12):  # 1.2 s at 10 Hz
            obs, *_ = env.step(policy.act(obs)[0])
        assert np.linalg.norm(np.array(record["final_state"][3:5]) - record["initial_condition"]["robot_xy"]) > 0.02
        np.testing.assert_allclose(record["final_state"], obs["environment_state"], atol=1e-3)
    env.close()


@pytest.mark.parametrize("factory, why", [("NanPolicy", "non-finite"), ("WideChunk", "shape (3, 5)")])
def test_a_bad_chunk_fails_its_trial_and_says_why(policy_module, tmp_path, factory, why):
    from lcdp.eval.config import EvalConfig, PolicySpec
    from lcdp.eval.evaluate import evaluate

    spec = PolicySpec(kind="py", target=f"lerobot_style:{factory}")
    summary = evaluate(EvalConfig(task="push-return", policy=spec, out=str(tmp_path / "e"), trials=2,
                                  time_limit=1.0, progress=False))
    assert summary["metrics"]["task_success"]["k"] == 0
    for record in _records(tmp_path / "e"):
        assert record["failure_reason"] == "invalid_action" and why in record["error"], record


def test_a_pixels_policy_sees_both_cameras_and_gets_videos(policy_module, tmp_path):
    from lcdp.eval.config import EvalConfig, PolicySpec
    from lcdp.eval.evaluate import evaluate

    spec = PolicySpec(kind="py", target="lerobot_style:PixelsPolicy")
    summary = evaluate(EvalConfig(task="push-return", policy=spec, out=str(tmp_path / "e"), trials=1, videos=1,
                                  time_limit=0.5, progress=False))
    (record,) = _records(tmp_path / "e")
    assert record["failure_reason"] == "timeout", record.get("error")  # its asserts held at every tick
    assert Path(record["video"]).is_file() and summary["policy_info"]["obs_type"] == "pixels_agent_pos"


@pytest.mark.parametrize("policy, kind", [("expert", "expert"), ("checkpoint", "checkpoint"),
                                          ("py:mod:make", "py"), ("remote:127.0.0.1:5555", "remote")])
def test_policy_flag_names_every_kind(tiny_push_ckpt, policy, kind):
    import argparse

    from lcdp.eval.cli import policy_specs

    args = argparse.Namespace(policy=policy, ckpt=str(tiny_push_ckpt), policy_timeout=5.0, device="cpu", context=None,
                              n_action_steps=None, verify=0)
    (spec,) = policy_specs(args)
    assert spec.kind == kind and (kind != "remote" or spec.timeout == 5.0)


@pytest.mark.parametrize("policy, message", [("remote:localhost", "is not a HOST:PORT address"),
                                             ("py:just_a_module", "expected py:MODULE:FACTORY"),
                                             ("pickle:x", "expected checkpoint, expert, py:")])
def test_bad_policy_flags_are_one_line(tmp_path, policy, message):
    proc = run_lcdp("eval", "push-return", "--policy", policy, "--out", tmp_path / "e")
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr


def test_unimportable_factory_is_one_clear_line(tmp_path):
    proc = run_lcdp("eval", "push-return", "--policy", "py:no_such_module_here:make", "--trials", "1",
                    "--out", tmp_path / "e")
    assert proc.returncode == 2
    assert "cannot import 'no_such_module_here'" in proc.stderr and "Traceback" not in proc.stderr


# ---- policy servers -------------------------------------------------------------------------------
class FakeServer:
    """A loopback server whose connections `handle(conn)` serves, one thread each."""

    def __init__(self, handle):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.sock.settimeout(0.2)
        self._handle, self._stop = handle, threading.Event()
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def _accept(self):
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            conn.settimeout(30)
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn):
        with conn:
            try:
                self._handle(conn)
            except OSError:
                pass

    def close(self):
        self._stop.set()
        self._thread.join(5)
        self.sock.close()


def _speaks_protocol(action_of):
    """A handler that answers hello and reset properly and each act with `action_of(obs)`."""
    from lcdp.eval.wire import ProtocolError, receive, send

    def handle(conn):
        while True:
            try:
                message = receive(conn)
            except ProtocolError:
                return
            kind = message["type"]
            if kind == "hello":
                send(conn, {"type": "hello", "protocol": 1, "policy": "fake", "obs_type": "state"})
            elif kind == "reset":
                send(conn, {"type": "ready"})
            elif kind == "act":
                send(conn, {"type": "action", "action": action_of(message["obs"])})
            else:
                return

    return handle


def _evaluate_remote(port: int, out: Path, *, timeout: float = 30.0, trials: int = 2):
    from lcdp.eval.config import EvalConfig, PolicySpec
    from lcdp.eval.evaluate import evaluate

    spec = PolicySpec(kind="remote", target=f"127.0.0.1:{port}", timeout=timeout)
    return evaluate(EvalConfig(task="push-return", policy=spec, out=str(out), trials=trials, time_limit=1.0,
                               progress=False))


def _stalls_after_hello(conn):
    from lcdp.eval.wire import receive, send

    receive(conn)
    send(conn, {"type": "hello", "protocol": 1, "policy": "slow", "obs_type": "state"})
    time.sleep(6)


def _garbage_after_reset(conn):
    from lcdp.eval.wire import receive, send

    receive(conn)
    send(conn, {"type": "hello", "protocol": 1, "policy": "garbage", "obs_type": "state"})
    receive(conn)
    conn.sendall(b"\x00\x00\x00\x05\xc1\xc1\xc1\xc1\xc1")  # a frame of bytes msgpack never uses


def _answers_protocol_2(conn):
    from lcdp.eval.wire import receive, send

    receive(conn)
    send(conn, {"type": "hello", "protocol": 2, "policy": "future", "obs_type": "state"})


@pytest.mark.parametrize("handle, timeout, message", [
    (_stalls_after_hello, 1.0, "no answer to 'reset' within 1 s"),
    (_garbage_after_reset, 30.0, "undecodable frame"),
    (_answers_protocol_2, 30.0, "speaks protocol 2"),
])
def test_a_broken_server_stops_the_run_in_bounded_time_without_a_record(tmp_path, handle, timeout, message):
    from lcdp.eval.remote import PolicyUnavailable

    server = FakeServer(handle)
    try:
        started = time.monotonic()
        with pytest.raises(PolicyUnavailable, match=message):
            _evaluate_remote(server.port, tmp_path / "e", timeout=timeout)
        assert time.monotonic() - started < 20
        records = tmp_path / "e" / "trials.jsonl"
        assert not records.exists() or records.read_text() == ""
    finally:
        server.close()


def test_nothing_listening_is_a_clear_error(tmp_path):
    from lcdp.eval.remote import PolicyUnavailable

    with socket.create_server(("127.0.0.1", 0)) as s:
        port = s.getsockname()[1]  # free once closed
    with pytest.raises(PolicyUnavailable, match="cannot connect"):
        _evaluate_remote(port, tmp_path / "e")


def test_a_server_answering_bad_chunks_fails_each_trial_not_the_run(tmp_path):
    server = FakeServer(_speaks_protocol(lambda obs: np.zeros((2, 3), dtype=np.float32)))
    try:
        summary = _evaluate_remote(server.port, tmp_path / "e")
    finally:
        server.close()
    assert summary["trials"] == 2
    for record in _records(tmp_path / "e"):
        assert record["failure_reason"] == "invalid_action" and "shape (2, 3)" in record["error"]


def _start_reference_server(port: int = 0) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, "-u", str(SERVER), "--task", "push-return", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()  # "serving ... on HOST:PORT", once it listens
    assert "serving" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc, int(line.rsplit(":", 1)[1])


def _stop(proc: subprocess.Popen) -> None:
    proc.kill()
    proc.wait(10)


@pytest.mark.slow
def test_remote_reference_expert_scores_like_expert_survives_a_server_kill_and_resumes(tmp_path):
    expert = tmp_path / "expert"
    run_lcdp("eval", "push-return", "--policy", "expert", "--trials", "8", "--out", expert, "--quiet", check=True)
    out = tmp_path / "remote"
    server, port = _start_reference_server()
    try:
        args = ["eval", "push-return", "--policy", f"remote:127.0.0.1:{port}", "--trials", "8", "--out", out]
        from lcdp.tests.helpers import Lcdp

        with Lcdp(*args, "--quiet") as run:
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline and run.proc.poll() is None:
                records = out / "trials.jsonl"
                if records.exists() and len(records.read_text().splitlines()) >= 3:
                    break
                time.sleep(0.2)
            _stop(server)
            assert run.wait(60) == 2
            assert "policy server 127.0.0.1" in run.stderr() and "--resume" in run.stderr()
            assert "Traceback" not in run.stderr()
        kept = _records(out)
        assert 3 <= len(kept) < 8 and len({r["trial"] for r in kept}) == len(kept)
        server, _ = _start_reference_server(port)
        run_lcdp(*args, "--resume", "--quiet", check=True)
    finally:
        _stop(server)
    remote = _records(out)
    assert [r["trial"] for r in remote] == list(range(8))
    assert all(r in remote for r in kept)  # the records from before the kill, unchanged
    for a, b in zip(remote, _records(expert)):
        assert (a["seed"], a["mode"]) == (b["seed"], b["mode"])
        for key in ("task_success", "manipulation_completion", "failure_reason"):
            assert a[key] == b[key], (key, a["trial"])


def _trickles(conn):
    from lcdp.eval.wire import receive

    receive(conn)
    for byte in b"\x00\x00\x00\x40" + b"\x80" * 60:  # a whole frame, one byte every 0.3 s
        conn.sendall(bytes([byte]))
        time.sleep(0.3)


def test_a_server_trickling_bytes_gets_no_longer_than_the_timeout(tmp_path):
    from lcdp.eval.remote import PolicyUnavailable

    server = FakeServer(_trickles)
    try:
        started = time.monotonic()
        with pytest.raises(PolicyUnavailable, match="no answer to 'hello' within 2 s"):
            _evaluate_remote(server.port, tmp_path / "e", timeout=2.0)
        assert time.monotonic() - started < 8
    finally:
        server.close()


@pytest.mark.slow
def test_a_stalled_server_stops_a_ray_evaluation_with_one_line(tmp_path):
    pytest.importorskip("ray")
    server = FakeServer(_stalls_after_hello)
    try:
        proc = run_lcdp("eval", "push-return", "--policy", f"remote:127.0.0.1:{server.port}", "--policy-timeout", "1",
                        "--ray", "--trials", "2", "--time-limit", "1", "--out", tmp_path / "e", "--quiet", timeout=300)
    finally:
        server.close()
    assert proc.returncode == 2, proc.stderr[-2000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("lcdp eval: error:")]
    assert len(errors) == 1 and "no answer to 'reset' within 1 s" in errors[0], proc.stderr[-2000:]
    assert "ray::" not in errors[0]  # the policy's message, not Ray's task traceback
    assert not (tmp_path / "e" / "trials.jsonl").exists() or (tmp_path / "e" / "trials.jsonl").read_text() == ""


def test_a_server_restarted_between_trials_is_picked_up_at_the_next_reset():
    """The connection of the last trial went stale (the server closed it, as a restarted one does): the
    next trial's reset opens a new session instead of stopping the evaluation."""
    from lcdp.envs import get_task
    from lcdp.eval.remote import RemotePolicy
    from lcdp.eval.wire import receive, send

    sessions = []

    def one_trial_per_connection(conn):
        sessions.append(conn)
        while True:
            kind = receive(conn)["type"]
            if kind == "hello":
                send(conn, {"type": "hello", "protocol": 1, "policy": "fake", "obs_type": "state"})
            elif kind == "reset":
                send(conn, {"type": "ready"})
                return  # the server goes away after this trial's reset

    server = FakeServer(one_trial_per_connection)
    try:
        policy = RemotePolicy(f"127.0.0.1:{server.port}", get_task("push-return").spec, timeout=5)
        policy.reset(seed=0, mode="left")
        policy.reset(seed=1, mode="right")  # on a connection the server has closed
        assert len(sessions) == 2
        policy.close()
    finally:
        server.close()
