"""Issue 7 end to end: `lcdp sim-robot` and `lcdp deploy` as two processes talking LCM on loopback.

Each test uses its own multicast port (ttl=0: nothing leaves the machine), so parallel runs do not
cross-talk. The sim-robot runs in real time, so these tests take as long as the motions do.
"""

import signal
import threading
import time

import numpy as np
import pytest

pytest.importorskip("pydrake")
from drake import lcmt_iiwa_command, lcmt_iiwa_status  # noqa: E402
from pydrake.lcm import DrakeLcm  # noqa: E402

from lcdp.tests.helpers import Lcdp  # noqa: E402


def test_expert_through_lcm_succeeds(loopback_lcm_url):
    """sim-robot (drivers + monitor) and deploy --policy expert: the task succeeds over LCM."""
    url = loopback_lcm_url
    with Lcdp("sim-robot", "grasp-return", "--lcm", url, "--duration", "40", "--seed", "3",
              "--mode", "right", "--no-cameras") as robot:
        assert robot.wait_for_err("listening on", 30) is not None, robot.stderr()
        with Lcdp("deploy", "grasp-return", "--policy", "expert", "--lcm", url, "--duration", "45") as deploy:
            assert robot.wait(60) == 0, robot.stderr()
            outcome = robot.last_json()
            assert outcome["task_success"] is True, outcome
            assert outcome["manipulation_completion"] is True
            assert outcome["done"] is True and outcome["failure_reason"] is None
            assert [e["event"] for e in outcome["events"]] == ["center", "neutral", "returned"]
            assert outcome["ended"] == "task_over"
            assert outcome["commands"]["IIWA_COMMAND"]["count"] > 500
            deploy.signal(signal.SIGINT)
            rc = deploy.wait(20)
            report = deploy.last_json()
            assert rc in (0, 3), deploy.stderr()  # 3: it noticed the robot had gone (HOLD) before the Ctrl-C
            assert "Traceback" not in deploy.stderr()
            assert report["policy"] == "expert" and report["invalid_actions"] == 0
            assert report["safety"]["joint_clamped"] == 0
            print("\nexpert over LCM:", {k: outcome[k] for k in ("sim_time", "wall_time", "realtime_factor")},
                  {k: report[k] for k in ("policy_rate_hz", "receive_rate_hz", "command_round_trip", "behind_real_time_max_s")})


def test_tiny_checkpoint_runs_to_its_time_limit(tiny_ckpt, loopback_lcm_url):
    """An (untrained) image checkpoint in the same DiffusionPolicySystem, fed by LCM camera streams."""
    url = loopback_lcm_url
    with Lcdp("sim-robot", "grasp-return", "--lcm", url, "--duration", "40") as robot:
        assert robot.wait_for_err("listening on", 30) is not None, robot.stderr()
        with Lcdp("deploy", "grasp-return", "--ckpt", tiny_ckpt, "--lcm", url, "--duration", "4") as deploy:
            assert deploy.wait(60) == 0, deploy.stderr()
        report = deploy.last_json()
        assert report["ended"] == "duration" and not report["hold"], report
        assert report["policy_steps"] == 40 and report["invalid_actions"] == 0
        # replans every 8 steps; each encodes the window's new frames (T_o = 2: 1 at the start, then 2) in one call
        assert report["policy_compute"]["predict_from_embeddings"]["n"] == 5
        assert report["policy_compute"]["encode_frame"]["n"] == 5
        assert report["policy_compute"]["encode_frame"]["frames"] == 1 + 4 * 2
        for channel in ("DRAKE_RGBD_CAMERA_IMAGES_overhead", "DRAKE_RGBD_CAMERA_IMAGES_wrist", "IIWA_STATUS"):
            assert report["receive_rate_hz"][channel] > 5, report
        assert "Traceback" not in deploy.stderr()
        robot.signal(signal.SIGTERM)
        assert robot.wait(20) == 0
        outcome = robot.last_json()
        assert outcome["ended"] == "stopped (SIGTERM)"
        assert outcome["commands"]["IIWA_COMMAND"]["count"] > 200
        # The arm stayed near home: the untrained policy's actions are a few cm around it.
        q = np.array(outcome["final_state"][9:16])
        assert np.abs(q - np.array([0.0, -0.1, 0.0, -1.6, 0.0, 1.6415926535897931, 0.0])).max() < 0.3
        print("\ntiny checkpoint over LCM:", {k: report[k] for k in (
            "policy_rate_hz", "receive_rate_hz", "command_round_trip", "policy_compute", "behind_real_time_max_s")})


class _Listener:
    """IIWA_COMMAND and IIWA_STATUS as this test process hears them."""

    def __init__(self, url):
        self.lcm = DrakeLcm(url)
        self.commands: list[tuple[float, np.ndarray]] = []
        self.status: list[tuple[float, np.ndarray]] = []
        self.lcm.Subscribe("IIWA_COMMAND", lambda d: self.commands.append(
            (time.monotonic(), np.array(lcmt_iiwa_command.decode(d).joint_position))))
        self.lcm.Subscribe("IIWA_STATUS", lambda d: self.status.append(
            (time.monotonic(), np.array(lcmt_iiwa_status.decode(d).joint_position_measured))))
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while self.running:
            self.lcm.HandleSubscriptions(5)

    def stop(self):
        self.running = False
        self.thread.join(2)


def test_lost_status_holds_last_measured_position(loopback_lcm_url):
    """Kill the robot side mid-motion: deploy says so within the timeout and holds the measured position."""
    url = loopback_lcm_url
    timeout = 0.5
    robot = Lcdp("sim-robot", "grasp-return", "--lcm", url, "--duration", "40", "--no-cameras")
    deploy = None
    listener = _Listener(url)
    try:
        assert robot.wait_for_err("listening on", 30) is not None, robot.stderr()
        deploy = Lcdp("deploy", "grasp-return", "--policy", "expert", "--lcm", url, "--duration", "30",
                      "--status-timeout", timeout)
        assert deploy.wait_for_err("started from the measured robot", 30) is not None, deploy.stderr()
        time.sleep(3.0)  # the expert is moving toward its first grasp
        robot.proc.kill()  # SIGKILL: the cable is pulled, no goodbye
        killed = time.monotonic()
        robot.proc.wait()
        held_at = deploy.wait_for_err("HOLD", 5)
        assert held_at is not None, deploy.stderr()
        delay = held_at - killed
        line = next(line for _, line in deploy.err if "HOLD" in line)
        assert "lost IIWA_STATUS" in line or "lost SCHUNK_WSG_STATUS" in line, line
        assert "holding the last measured position" in line
        assert timeout - 0.06 <= delay <= timeout + 0.5, delay  # (0.06: WSG status is 20 Hz)
        time.sleep(0.5)
        assert listener.status[-1][0] < killed + 0.1  # (the robot's last words may land just after the kill)
        after = [q for t, q in listener.commands if t > held_at + 0.05]
        assert len(after) > 20  # deploy keeps commanding...
        for q in after:  # ...one position, unchanged...
            np.testing.assert_allclose(q, after[0], atol=1e-9)
        # ...and that position is one the robot reported just before it died, not the policy's. (Not
        # necessarily the very last status this test heard: on a loaded machine the deploy process can
        # miss the final UDP datagram or two, and holds the last one it did get.)
        final = [q for t, q in listener.status if t > killed - 0.1]
        assert final and min(np.abs(after[0] - q).max() for q in final) < 1e-9
        moving = [q for t, q in listener.commands if killed - 2.0 < t < killed]
        assert np.abs(moving[-1] - moving[0]).max() > 0.01  # it was moving when the status stopped
        deploy.signal(signal.SIGINT)
        assert deploy.wait(15) == 3
        report = deploy.last_json()
        assert report["hold"] is True and report["ended"] == "hold" and "lost" in report["hold_reason"]
        print(f"\nHOLD reported {delay:.3f} s after the robot died (timeout {timeout} s)")
    finally:
        listener.stop()
        for proc in (robot, deploy):
            if proc is not None:
                proc.kill()
