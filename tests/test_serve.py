"""`lcdp serve`: a client replaying an episode's frames gets exactly the in-process policy system's
actions, sessions keep separate histories, and `lcdp eval --policy remote:` runs against it."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pytest

pytest.importorskip("msgpack")

from lcdp.tests.helpers import Lcdp, run_lcdp, tiny_checkpoint  # noqa: E402

TASK = "push-return"


@pytest.fixture(scope="module", params=[("state", 12), ("image", 4)], ids=["state", "image"])
def checkpoint(request, tmp_path_factory):
    obs, context = request.param
    return obs, tiny_checkpoint(tmp_path_factory.mktemp("serve") / f"push_{obs}", task=TASK, obs=obs,
                                context=context)


def _in_process_episode(ckpt, seed: int, ticks: int) -> tuple[list[dict], list[np.ndarray]]:
    """The frames the policy system read at each tick of a closed-loop trial, and the action it output."""
    from lcdp.eval.config import PolicySpec
    from lcdp.eval.policy_systems import make_policy_factory, policy_needs_cameras
    from lcdp.eval.runner import ClosedLoop, Trial

    spec = PolicySpec(kind="checkpoint", ckpt=str(ckpt))
    loop = ClosedLoop(TASK, make_policy_factory(spec, TASK), cameras=policy_needs_cameras(spec))
    frames: list[dict] = []
    loop.policy.on_frame = frames.append
    actions = []
    episode = loop.episode(Trial(0, seed, "left"), time_limit=ticks * loop.scene.control_period)
    port, context = loop.policy.GetOutputPort("action"), loop.policy.GetMyContextFromRoot(loop.context)
    try:
        next(episode)
        while True:
            next(episode)
            actions.append(np.array(port.Eval(context)))
    except StopIteration:
        actions.append(np.array(port.Eval(context)))
    assert len(frames) == len(actions) == ticks
    return frames, actions


class Client:
    """A foreign client: raw protocol messages, no lcdp policy code."""

    def __init__(self, port: int):
        from lcdp.eval.wire import receive, send

        self._send, self._receive = send, receive
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=30)
        self.sock.settimeout(30)

    def ask(self, message: dict) -> dict:
        self._send(self.sock, message)
        return self._receive(self.sock)

    def replay(self, seed: int, frames) -> list[np.ndarray]:
        assert self.ask({"type": "reset", "seed": seed, "mode": "left"})["type"] == "ready"
        return [self.act(frame) for frame in frames]

    def act(self, frame: dict) -> np.ndarray:
        obs = {"agent_pos": frame["proprio"]}
        if "state" in frame:
            obs["environment_state"] = frame["state"]
        else:
            obs["pixels"] = {"overhead": frame["overhead_image"], "wrist": frame["wrist_image"]}
        reply = self.ask({"type": "act", "step": 0, "obs": obs})
        assert reply["type"] == "action", reply
        assert reply["action"].shape == (1, 2)
        return reply["action"][0]


@pytest.fixture
def server(checkpoint):
    from lcdp.eval.serve import PolicyServer
    from lcdp.policy import load_policy

    obs, ckpt = checkpoint
    srv = PolicyServer(load_policy(ckpt), name=ckpt.name, host="127.0.0.1", port=0, quiet=True)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()


def test_replayed_frames_give_the_in_process_actions_per_session(checkpoint, server):
    obs, ckpt = checkpoint
    frames, actions = _in_process_episode(ckpt, seed=11, ticks=20)
    port = server.server_address[1]
    a, b = Client(port), Client(port)
    hello = a.ask({"type": "hello", "protocol": 1, "task": {"name": TASK, "dims": server.task["dims"]}})
    assert hello["obs_type"] == ("state" if obs == "state" else "pixels_agent_pos")
    assert b.ask({"type": "hello", "protocol": 1})["type"] == "hello"  # TASK is optional
    assert a.ask({"type": "reset", "seed": 11, "mode": "left"})["type"] == "ready"
    assert b.ask({"type": "reset", "seed": 12, "mode": "left"})["type"] == "ready"
    served, other = [], []
    for frame in frames:  # two sessions interleaved, tick by tick
        served.append(a.act(frame))
        other.append(b.act(frame))
    for tick, (got, want) in enumerate(zip(served, actions)):
        assert np.array_equal(got, want), (tick, got, want)
    assert not np.array_equal(np.stack(other), np.stack(served))  # another seed, another sample
    alone = Client(port)
    alone.ask({"type": "hello", "protocol": 1})
    assert np.array_equal(np.stack(alone.replay(12, frames)), np.stack(other))  # b's history was b's own
    assert np.array_equal(np.stack(a.replay(11, frames)), np.stack(actions))  # reset empties the ring


def test_bad_requests_get_errors_and_the_session_goes_on(checkpoint, server):
    c = Client(server.server_address[1])
    assert "hello first" in c.ask({"type": "reset", "seed": 0, "mode": "left"})["message"]
    assert "protocol 1" in c.ask({"type": "hello", "protocol": 7})["message"]
    assert "grasp-return" in c.ask({"type": "hello", "protocol": 1, "task": {"name": "grasp-return", "dims": {}}})["message"]
    assert c.ask({"type": "hello", "protocol": 1})["type"] == "hello"
    assert "reset before" in c.ask({"type": "act", "step": 0, "obs": {}})["message"]
    c.ask({"type": "reset", "seed": 0, "mode": "left"})
    assert c.ask({"type": "act", "step": 0, "obs": {"agent_pos": np.zeros(2, np.float32)}})["type"] == "error"


@pytest.mark.slow
def test_lcdp_eval_against_lcdp_serve(tiny_push_ckpt, tmp_path):
    ckpt = tiny_push_ckpt
    with Lcdp("serve", "--ckpt", ckpt, "--port", "0") as serve:
        assert serve.wait_for_out(" on 127.0.0.1:", 120) is not None, serve.stderr()
        port = next(line for _, line in serve.out if " on 127.0.0.1:" in line).rsplit(":", 1)[1]
        proc = run_lcdp("eval", TASK, "--policy", f"remote:127.0.0.1:{port}", "--trials", "2", "--time-limit", "2",
                        "--out", tmp_path / "e", "--quiet", check=True)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["trials"] == 2 and summary["policy_info"]["policy_name"] == ckpt.name
