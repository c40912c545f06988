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
        from lcdp.envs.arm_control import ACTION_DIM
        from lcdp.envs.grasping import PROPRIO_DIM, STATE_DIM, GraspScene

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


# ---- hand-made robot messages (in-process tests) --------------------------------------------------
def iiwa_status_message(q, utime: int = 0) -> bytes:
    from drake import lcmt_iiwa_status

    msg = lcmt_iiwa_status()
    msg.utime = int(utime)
    msg.num_joints = 7
    q = [float(v) for v in q]
    msg.joint_position_measured = q
    msg.joint_velocity_estimated = [0.0] * 7
    msg.joint_position_commanded = q
    msg.joint_position_ipo = [0.0] * 7
    msg.joint_torque_measured = [0.0] * 7
    msg.joint_torque_commanded = [0.0] * 7
    msg.joint_torque_external = [0.0] * 7
    return msg.encode()


def wsg_status_message(width: float, utime: int = 0) -> bytes:
    from drake import lcmt_schunk_wsg_status

    msg = lcmt_schunk_wsg_status()
    msg.utime = int(utime)
    msg.actual_position_mm = 1000.0 * float(width)
    msg.actual_force = 0.0
    msg.actual_speed_mm_per_s = 0.0
    return msg.encode()


def image_array_message(rgb: np.ndarray, frame_name: str, utime: int = 0) -> bytes:
    """One uncompressed RGBA8 color image as `lcmt_image_array` (what Drake's cameras publish)."""
    from drake import lcmt_header, lcmt_image, lcmt_image_array

    rgb = np.asarray(rgb, np.uint8)
    h, w = rgb.shape[:2]
    rgba = np.concatenate([rgb, np.full((h, w, 1), 255, np.uint8)], axis=2)
    header = lcmt_header()
    header.seq, header.utime, header.frame_name = 0, int(utime), frame_name
    image = lcmt_image()
    image.header = header
    image.width, image.height, image.row_stride = w, h, 4 * w
    image.pixel_format = lcmt_image.PIXEL_FORMAT_RGBA
    image.channel_type = lcmt_image.CHANNEL_TYPE_UINT8
    image.bigendian = False
    image.compression_method = lcmt_image.COMPRESSION_METHOD_NOT_COMPRESSED
    image.data = rgba.tobytes()
    image.size = len(image.data)
    array = lcmt_image_array()
    array.header = header
    array.num_images = 1
    array.images = [image]
    return array.encode()
