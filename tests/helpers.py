"""What the tests share: the `lcdp` subprocess harness, tiny checkpoints, and LCM robot messages.

    from lcdp.tests.helpers import run_lcdp, Lcdp, tiny_checkpoint, free_lcm_url

`run_lcdp(*args)` runs one `lcdp` command to its end; `Lcdp(*args)` starts one in the background and
collects its output lines as they arrive (for two-process runs such as sim-robot + deploy).
`tiny_checkpoint` writes an *untrained* tiny policy; for an arm task its normaliser is fitted to a
small box around the neutral end-effector pose, so that its (random) actions stay a few centimetres
from home: enough to exercise a whole path (images over LCM, the ring buffer, diff IK, the safety
filter) without training anything. Shared fixtures built from these live in tests/conftest.py.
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


# ---- the `lcdp` command in a subprocess -----------------------------------------------------------
def _command(args) -> list[str]:
    return [sys.executable, "-u", "-m", "lcdp.cli", *[str(a) for a in args]]


def _environment(env: dict | None) -> dict:
    return {**os.environ, **(env or {})}


def run_lcdp(*args, timeout: float = 600, env: dict | None = None, check: bool = False) -> subprocess.CompletedProcess:
    """`lcdp ARGS` to its end, stdout and stderr captured as text. `env` entries are added to this
    process's environment. `check=True`: a non-zero exit is an AssertionError showing both streams."""
    proc = subprocess.run(_command(args), capture_output=True, text=True, timeout=timeout, env=_environment(env))
    if check and proc.returncode != 0:
        raise AssertionError(f"lcdp {' '.join(map(str, args))} failed ({proc.returncode}):\n"
                             f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


class Lcdp:
    """`lcdp ARGS` in the background, its stdout and stderr lines collected with arrival times.

    Use as a context manager (`with Lcdp(...) as robot:`) to have it killed on the way out.
    """

    def __init__(self, *args, env: dict | None = None):
        self.args = [str(a) for a in args]
        self.proc = subprocess.Popen(_command(self.args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=_environment(env))
        self.out: list[tuple[float, str]] = []
        self.err: list[tuple[float, str]] = []
        self._threads = [threading.Thread(target=self._pump, args=(s, d), daemon=True)
                         for s, d in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for t in self._threads:
            t.start()

    def __enter__(self) -> "Lcdp":
        return self

    def __exit__(self, *exc) -> None:
        self.kill()

    @staticmethod
    def _pump(stream, lines):
        for line in stream:
            lines.append((time.monotonic(), line.rstrip("\n")))

    def _wait_for(self, lines, text: str, timeout: float) -> float | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, line in list(lines):
                if text in line:
                    return t
            if self.proc.poll() is not None and not any(th.is_alive() for th in self._threads):
                return None
            time.sleep(0.02)
        return None

    def wait_for_err(self, text: str, timeout: float) -> float | None:
        """Arrival time of the first stderr line containing `text` (None after `timeout` s or at exit)."""
        return self._wait_for(self.err, text, timeout)

    def wait_for_out(self, text: str, timeout: float) -> float | None:
        """The same for stdout."""
        return self._wait_for(self.out, text, timeout)

    def wait(self, timeout: float) -> int:
        """The exit code; an AssertionError (after killing it) if it runs longer than `timeout` s."""
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"lcdp {' '.join(self.args)} did not end within {timeout} s; "
                                 f"stderr: {self.stderr()[-2000:]}") from None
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

    def stdout(self) -> str:
        return "\n".join(line for _, line in self.out)

    def stderr(self) -> str:
        return "\n".join(line for _, line in self.err)

    def last_json(self) -> dict:
        """The last stdout line that is a JSON object (lcdp's machine-readable summary)."""
        for _, line in reversed(self.out):
            if line.startswith("{"):
                return json.loads(line)
        raise AssertionError(f"lcdp {' '.join(self.args)} printed no JSON line; stderr: {self.stderr()[-2000:]}")


# ---- tiny checkpoints -------------------------------------------------------------------------------
def tiny_checkpoint(path: str | Path, *, task: str = "grasp-return", obs: str = "image", arch: str = "unet_xattn",
                    context: int = 2, seed: int = 0, spread: float = 0.02) -> Path:
    """An untrained tiny-preset checkpoint for `task` at `path` (safetensors + JSON).

    Arm tasks: the action normaliser spans the neutral end-effector pose +- `spread` m (rotation
    entries +- 0.05, opening +- 5 mm), proprio five times that, state [-1, 1]; other tasks keep the
    identity normaliser of the task's synthetic metadata.
    """
    import torch

    import lcdp.envs
    from lcdp.policy.checkpoint import save_checkpoint
    from lcdp.policy.config import PolicyConfig
    from lcdp.policy.policy import DiffusionPolicy, task_spec_from_attrs
    from lcdp.policy.synthetic import task_meta

    torch.manual_seed(seed)
    task_def = lcdp.envs.get_task(task)
    if task_def.robot == lcdp.envs.ARM:
        scene = task_def.make_scene(cameras=False)
        meta = task_spec_from_attrs(scene.spec.to_meta())
        dims = scene.spec.dims
        home = scene.neutral_vector.astype(np.float32)
        box = np.full(dims["action"], spread, np.float32)
        box[3:12] = 0.05
        box[12] = 0.005
        stats = {"action": (home - box, home + box), "proprio": (home - 5 * box, home + 5 * box)}
        if obs == "state":
            stats["state"] = (np.full(dims["state"], -1.0, np.float32), np.full(dims["state"], 1.0, np.float32))
    else:
        meta = task_meta(task)
        stats = {}
    policy = DiffusionPolicy(PolicyConfig(arch=arch, preset="tiny", obs=obs, context=context), meta)
    policy.normalizer.fit(stats)
    path = Path(path)
    save_checkpoint(path, policy.eval(), {"train": {"note": "untrained, for tests"}}, step=0)
    return path


# ---- LCM ----------------------------------------------------------------------------------------------
def free_lcm_url() -> str:
    """A loopback LCM URL (ttl=0) on a port unlikely to be used by a parallel test run."""
    port = 7700 + (os.getpid() * 7 + random.randrange(1000)) % 1900
    return f"udpm://239.255.76.67:{port}?ttl=0"


def iiwa_status_message(q, utime: int = 0) -> bytes:
    """An encoded `lcmt_iiwa_status` measuring (and having commanded) joint positions `q`, at rest."""
    from drake import lcmt_iiwa_status

    n = len(q)
    msg = lcmt_iiwa_status()
    msg.utime = int(utime)
    msg.num_joints = n
    q = [float(v) for v in q]
    msg.joint_position_measured = q
    msg.joint_velocity_estimated = [0.0] * n
    msg.joint_position_commanded = q
    msg.joint_position_ipo = [0.0] * n
    msg.joint_torque_measured = [0.0] * n
    msg.joint_torque_commanded = [0.0] * n
    msg.joint_torque_external = [0.0] * n
    return msg.encode()


def wsg_status_message(width: float, utime: int = 0) -> bytes:
    """An encoded `lcmt_schunk_wsg_status` measuring opening `width` (m), at rest."""
    from drake import lcmt_schunk_wsg_status

    msg = lcmt_schunk_wsg_status()
    msg.utime = int(utime)
    msg.actual_position_mm = 1000.0 * float(width)
    msg.actual_force = 0.0
    msg.actual_speed_mm_per_s = 0.0
    return msg.encode()


def image_array_message(rgb: np.ndarray, frame_name: str, utime: int = 0) -> bytes:
    """One uncompressed RGBA8 color image as an encoded `lcmt_image_array` (what Drake's cameras publish)."""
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
