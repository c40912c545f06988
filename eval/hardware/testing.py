"""Small checkpoints and helpers for the hardware tests and for trying `lcdp deploy` without a trained policy.

`tiny_checkpoint` writes an *untrained* tiny policy whose normaliser is fitted to a small box around
the neutral end-effector pose, so that its (random) actions stay a few centimetres from home: enough
to exercise the whole deploy path (images over LCM, the ring buffer, diff IK, the safety filter)
without training anything.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np


def tiny_checkpoint(path: str | Path, *, task: str = "grasp-return", obs: str = "image", arch: str = "unet_xattn",
                    context: int = 2, seed: int = 0, spread: float = 0.02) -> Path:
    import torch

    from lcdp.policy.checkpoint import save_checkpoint
    from lcdp.policy.config import PolicyConfig
    from lcdp.policy.policy import DiffusionPolicy, task_spec_from_attrs
    from lcdp.policy.synthetic import task_meta

    torch.manual_seed(seed)
    if task == "grasp-return":
        from lcdp.envs.grasping import ACTION_DIM, PROPRIO_DIM, STATE_DIM, GraspScene

        scene = GraspScene(cameras=False)
        meta = task_spec_from_attrs(scene.spec.to_meta())
        home = scene.neutral_vector.astype(np.float32)
        box = np.full(ACTION_DIM, spread, np.float32)
        box[3:12] = 0.05
        box[12] = 0.005
        stats = {"action": (home - box, home + box), "proprio": (home - 5 * box, home + 5 * box)}
        if obs == "state":
            stats["state"] = (np.full(STATE_DIM, -1.0, np.float32), np.full(STATE_DIM, 1.0, np.float32))
        assert meta["dims"] == {"proprio": PROPRIO_DIM, "action": ACTION_DIM, "state": STATE_DIM}
    else:
        meta = task_meta(task)
        stats = {}
    policy = DiffusionPolicy(PolicyConfig(arch=arch, preset="tiny", obs=obs, context=context), meta)
    policy.normalizer.fit(stats)
    path = Path(path)
    save_checkpoint(path, policy.eval(), {"train": {"note": "untrained, for tests"}}, step=0)
    return path


# ---- two-process runs -------------------------------------------------------------------------


def free_lcm_url() -> str:
    """A loopback LCM URL on a port unlikely to be used by a parallel test run."""
    port = 7700 + (os.getpid() * 7 + random.randrange(1000)) % 1900
    return f"udpm://239.255.76.67:{port}?ttl=0"


class Lcdp:
    """`python -m lcdp.cli ARGS` in a subprocess, its stdout and stderr lines collected with arrival times."""

    def __init__(self, *args: str, env: dict | None = None):
        self.args = list(args)
        self.proc = subprocess.Popen([sys.executable, "-u", "-m", "lcdp.cli", *self.args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env={**os.environ, **(env or {})})
        self.out: list[tuple[float, str]] = []
        self.err: list[tuple[float, str]] = []
        self._threads = [threading.Thread(target=self._pump, args=(s, d), daemon=True)
                         for s, d in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream, lines):
        for line in stream:
            lines.append((time.monotonic(), line.rstrip("\n")))

    def wait_for_err(self, text: str, timeout: float) -> float | None:
        """Arrival time of the first stderr line containing `text` (None after `timeout` s)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, line in list(self.err):
                if text in line:
                    return t
            if self.proc.poll() is not None and not any(th.is_alive() for th in self._threads):
                return None
            time.sleep(0.02)
        return None

    def wait(self, timeout: float) -> int:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"lcdp {' '.join(self.args)} did not end within {timeout} s; "
                                 f"stderr: {self.stderr()[-2000:]}")
        for t in self._threads:
            t.join(5)
        return rc

    def signal(self, signum) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signum)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def stderr(self) -> str:
        return "\n".join(line for _, line in self.err)

    def last_json(self) -> dict:
        for _, line in reversed(self.out):
            if line.startswith("{"):
                return json.loads(line)
        raise AssertionError(f"lcdp {' '.join(self.args)} printed no JSON line; stderr: {self.stderr()[-2000:]}")
