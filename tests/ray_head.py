"""A throwaway Ray cluster for the tests: `ray start --head --block` in a subprocess, on loopback only.

    with RayHead(tmp_path, num_cpus=2) as head:
        run_lcdp("eval", ..., "--ray", head.address, env=head.env)

The head gets free ports (GCS, dashboard agent), its own temp folder, a fresh auth
token (Ray >= 2.5x enables token authentication; the token travels in RAY_AUTH_TOKEN, so nothing is
written under ~/.ray) and Ray's single-machine mode (every service on 127.0.0.1). Processes that join it
(`lcdp ... --ray ADDRESS`) need `head.env`. Stopping it ends every process of its session (the head's
daemons and workers, which `ray start` puts in the head's session), by process id: never `ray stop`,
which would stop every Ray instance on the machine.
"""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session_processes(sid: int) -> list[int]:
    """Ids of the live processes in session `sid`, and their command lines."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            found.append(int(entry.name))
    return found


def command_line(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


class RayHead:
    def __init__(self, folder: Path, *, num_cpus: int = 2, start_timeout: float = 120.0):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
                    "RAY_USAGE_STATS_ENABLED": "0"}
        # Ray's socket paths live under the temp folder and must stay short (AF_UNIX: 107 bytes).
        self.temp_dir = Path("/tmp") / f"lcdp-ray-{self.port}"
        self.log = self.folder / "ray_head.log"
        ray = Path(sys.executable).with_name("ray")
        cmd = [str(ray) if ray.exists() else "ray", "start", "--head", "--block", "--num-cpus", str(num_cpus),
               "--num-gpus", "0", "--port", str(self.port), "--node-ip-address", "127.0.0.1",
               "--include-dashboard", "false", "--dashboard-agent-listen-port", str(free_port()),
               "--temp-dir", str(self.temp_dir),
               "--disable-usage-stats"]
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                         start_new_session=True)
        deadline = time.monotonic() + start_timeout
        while "Ray runtime started" not in self.log.read_text():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"the Ray head did not start; its log:\n{self.log.read_text()[-3000:]}")
            time.sleep(0.2)

    def processes(self, title_prefix: str = "") -> list[int]:
        """The cluster's processes whose command line (a Ray worker's is its title) starts with the prefix."""
        return [pid for pid in session_processes(self.proc.pid) if command_line(pid).startswith(title_prefix)]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # `ray start --block` stops its daemons on SIGTERM
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                pass
        for pid in session_processes(self.proc.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if self.proc.poll() is None:
            self.proc.wait(10)
        subprocess.run(["rm", "-rf", str(self.temp_dir)], check=False)

    def __enter__(self) -> "RayHead":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
