"""`lcdp serve --ckpt CKPT`: an lcdp policy behind the remote-policy protocol, for robot stacks outside Drake.

The protocol is `lcdp.eval.wire`'s with lcdp on the server side: a client (the robot stack) says hello
(its TASK is optional; when sent, its name and dims must be the checkpoint's), resets at each episode
start (the seed seeds the sampler, the mode is ignored) and sends one observation per policy tick, at
the policy rate; each is answered with a chunk of one action, the action the in-process
`DiffusionPolicySystem` outputs at that tick for the same frames and seed. So the client must send every
frame, not one per chunk: the policy's history is built from them.

Each connection is a session with its own `DiffusionPolicySystem` and context: its own ring buffer of
frame embeddings, action queue and replan count; sessions share the loaded weights (one denoiser call at
a time). The server binds 127.0.0.1 unless `--host` says otherwise (with a warning: the protocol has no
authentication). A session silent for `--idle-timeout` seconds is closed.
"""

from __future__ import annotations

import argparse
import socket
import socketserver
import sys
import threading
from pathlib import Path

import numpy as np

from lcdp.envs.spec import camera_of
from lcdp.eval.wire import PROTOCOL_VERSION, ProtocolError, receive, send

LOCALHOST = ("127.0.0.1", "localhost", "::1")


class PolicySession:
    """One client's episode state: a `DiffusionPolicySystem` in a simulator of its own, its inputs fixed
    from the frames the client sends, advanced one policy period per frame."""

    def __init__(self, policy, *, period: float, context: int | None, n_action_steps: int | None, lock):
        from pydrake.systems.analysis import Simulator

        from lcdp.policy.system import DiffusionPolicySystem

        self.system = DiffusionPolicySystem(policy, period=period, context=context, n_action_steps=n_action_steps)
        self.period = period
        self.simulator = Simulator(self.system)
        self.context = self.simulator.get_mutable_context()
        self.obs_type = "pixels_agent_pos" if any(self.system.schema.is_rgb(k) for k in self.system.obs_keys) else "state"
        self._lock = lock
        self._ticks = None

    def reset(self, seed: int) -> None:
        self.context.SetTime(0.0)
        self.system.reset_trial(self.context, seed=int(seed))
        self.simulator.Initialize()
        self._ticks = 0

    def _fix_inputs(self, obs: dict) -> None:
        from pydrake.systems.sensors import ImageRgba8U

        for key in self.system.obs_keys:
            port = self.system.GetInputPort(key)
            if self.system.schema.is_rgb(key):
                pixels = np.asarray(obs["pixels"][camera_of(key)], dtype=np.uint8)
                image = ImageRgba8U(pixels.shape[1], pixels.shape[0])
                image.mutable_data[:, :, :3] = pixels
                image.mutable_data[:, :, 3] = 255
                port.FixValue(self.context, image)
            else:
                value = obs["agent_pos"] if key == "proprio" else obs["environment_state"]
                port.FixValue(self.context, np.asarray(value, dtype=float).reshape(-1))

    def act(self, obs: dict) -> np.ndarray:
        if self._ticks is None:
            raise ValueError("send reset before the first observation")
        self._fix_inputs(obs)
        with self._lock:  # the tick at t = ticks * period reads these frames
            self._ticks += 1
            self.simulator.AdvanceTo(self._ticks * self.period)
        return np.asarray(self.system.GetOutputPort("action").Eval(self.context), dtype=np.float64)[None]


def _task_of(policy) -> dict:
    meta = dict((getattr(policy, "checkpoint_meta", None) or {}).get("task") or {})
    meta["name"] = meta.pop("task", None)
    return meta


class _Handler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        server: PolicyServer = self.server
        conn: socket.socket = self.request
        conn.settimeout(server.idle_timeout)
        session = None
        try:
            while True:
                message = receive(conn)
                kind = message["type"]
                if kind == "bye":
                    return
                try:
                    reply, session = server.answer(kind, message, session)
                except (KeyError, TypeError, ValueError, IndexError, RuntimeError) as err:  # a bad request
                    reply = {"type": "error", "message": f"{kind}: {type(err).__name__}: {err}"}
                send(conn, reply)
        except socket.timeout:
            server.log(f"session {self.client_address[0]}:{self.client_address[1]}: idle for "
                       f"{server.idle_timeout:g} s, closed")
        except (OSError, ProtocolError) as err:
            if "connection closed" not in str(err):
                server.log(f"session {self.client_address[0]}:{self.client_address[1]}: {err}")


class PolicyServer(socketserver.ThreadingTCPServer):
    """The policy behind `lcdp serve`: one thread and one `PolicySession` per connection."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, policy, *, name: str, host: str = "127.0.0.1", port: int = 0, period: float | None = None,
                 context: int | None = None, n_action_steps: int | None = None, idle_timeout: float = 600.0,
                 quiet: bool = False):
        self.policy, self.name = policy, name
        self.task = _task_of(policy)
        self.period = float(period or 1.0 / float(self.task.get("fps") or 10.0))
        self.context, self.n_action_steps = context, n_action_steps
        self.idle_timeout, self.quiet = float(idle_timeout), quiet
        self._lock = threading.Lock()
        self._new_session()  # a context or n_action_steps the checkpoint cannot run fails here, not per client
        super().__init__((host, port), _Handler)

    def _new_session(self) -> PolicySession:
        return PolicySession(self.policy, period=self.period, context=self.context,
                             n_action_steps=self.n_action_steps, lock=self._lock)

    def log(self, line: str) -> None:
        if not self.quiet:
            print(f"lcdp serve: {line}", file=sys.stderr, flush=True)

    def answer(self, kind: str, message: dict, session):
        """(reply, the session afterwards) for one request."""
        if kind == "hello":
            if message.get("protocol") != PROTOCOL_VERSION:
                raise ValueError(f"this server speaks protocol {PROTOCOL_VERSION}, not {message.get('protocol')!r}")
            self._check_task(message.get("task"))
            session = self._new_session()
            return {"type": "hello", "protocol": PROTOCOL_VERSION, "policy": self.name, "obs_type": session.obs_type,
                    "task": self.task}, session
        if session is None:
            raise ValueError("send hello first")
        if kind == "reset":
            session.reset(int(message["seed"]))
            return {"type": "ready"}, session
        if kind == "act":
            return {"type": "action", "action": session.act(message["obs"])}, session
        raise ValueError(f"unknown message type {kind!r}")

    def _check_task(self, task) -> None:
        if not task:
            return
        ours = (self.task.get("name"), self.task.get("dims"))
        theirs = (task.get("name"), task.get("dims"))
        if theirs != ours:
            raise ValueError(f"this checkpoint is a {ours[0]!r} policy with dims {ours[1]}, "
                             f"the client runs {theirs[0]!r} with dims {theirs[1]}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[1].replace("\n", " ")
    a = parser.add_argument
    a("--ckpt", required=True, help="a checkpoint folder")
    a("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    a("--port", type=int, default=5555, help="TCP port (0: any free one; the chosen one is printed)")
    a("--device", default="cpu", help="torch device of the policy")
    a("--context", type=int, default=None, help="context length to run (variable-history checkpoints)")
    a("--n-action-steps", type=int, default=None, help="actions executed per replanning (default: the checkpoint's)")
    a("--idle-timeout", type=float, default=600.0, help="seconds a silent session is kept (default 600)")
    a("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    from lcdp.policy import load_policy

    if not 0 <= args.port < 65536:
        raise ValueError(f"--port {args.port}: expected 0..65535")
    if args.host not in LOCALHOST:
        print(f"lcdp serve: warning: binding {args.host}: the protocol has no authentication, anyone who "
              "can reach this port can drive the policy", file=sys.stderr)
    policy = load_policy(args.ckpt, device=args.device)
    try:
        server = PolicyServer(policy, name=Path(args.ckpt).resolve().name, host=args.host, port=args.port,
                              context=args.context, n_action_steps=args.n_action_steps,
                              idle_timeout=args.idle_timeout, quiet=args.quiet)
    except OSError as err:
        raise ValueError(f"cannot listen on {args.host}:{args.port}: {err.strerror or err}") from None
    host, port = server.server_address[:2]
    print(f"lcdp serve: {server.name} ({server.task.get('name')}) on {host}:{port}", flush=True)
    with server:  # Ctrl-C ends it (the console script reports the interrupt)
        server.serve_forever()
    return 0
