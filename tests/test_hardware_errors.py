"""Bad input to `lcdp deploy` / `lcdp sim-robot`, and the safety filter's rules, checked one by one."""

import time
from urllib.parse import urlsplit

import numpy as np
import pytest


from lcdp.eval.hardware import lcm_url  # noqa: E402
from lcdp.eval.hardware.safety import CommandSafetyFilter  # noqa: E402
from lcdp.tests.helpers import run_lcdp  # noqa: E402


def test_pushing_checkpoint_is_refused_for_the_arm(tiny_push_ckpt, loopback_lcm_url):
    r = run_lcdp("deploy", "grasp-return", "--ckpt", tiny_push_ckpt, "--lcm", loopback_lcm_url, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "push-return" in r.stderr and "refused" in r.stderr and "Traceback" not in r.stderr
    # and a pushing task has no hardware at all
    r = run_lcdp("deploy", "push-return", "--ckpt", tiny_push_ckpt, timeout=60)
    assert r.returncode == 2 and "no hardware counterpart" in r.stderr, r.stderr
    assert "deployable tasks: grasp-return" in r.stderr
    r = run_lcdp("sim-robot", "push-t", timeout=60)
    assert r.returncode == 2 and "no hardware counterpart" in r.stderr, r.stderr
    r = run_lcdp("sim-robot", "no-such-task", timeout=60)
    assert r.returncode == 2 and "unknown task 'no-such-task'" in r.stderr and "Traceback" not in r.stderr


def test_help_lists_the_deployable_tasks_of_the_registry():
    for command in ("deploy", "sim-robot"):
        r = run_lcdp(command, "--help", timeout=60)
        assert r.returncode == 0 and "{grasp-return}" in r.stdout, r.stdout


def test_sim_robot_refuses_a_mode_the_task_does_not_have(loopback_lcm_url):
    r = run_lcdp("sim-robot", "grasp-return", "--mode", "middle", "--lcm", loopback_lcm_url, timeout=60)
    assert r.returncode == 2 and "has modes left, right" in r.stderr, r.stderr


@pytest.mark.parametrize("url, words", [
    ("udpm://10.1.2.3:7667?ttl=0", "not an IPv4 multicast address"),
    ("udpm://239.255.76.67:notaport?ttl=0", "port"),
    ("udpm://239.255.76.67:7667?ttl=0&color=red", "unknown option"),
    ("tcp://localhost:7667", "expected udpm://"),
])
def test_bad_lcm_url_is_a_clear_error(url, words):
    with pytest.raises(lcm_url.LcmUrlError, match=words):
        lcm_url.open_lcm(url)


def test_bad_lcm_url_on_the_command_line():
    r = run_lcdp("deploy", "grasp-return", "--policy", "expert", "--lcm", "udpm://10.1.2.3:7667?ttl=0", timeout=60)
    assert r.returncode == 2 and "not an IPv4 multicast address" in r.stderr, r.stderr
    r = run_lcdp("sim-robot", "grasp-return", "--lcm", "udpm://239.255.76.67:99999?ttl=0", timeout=60)
    assert r.returncode == 2 and "port" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_lcm_url_that_delivers_nothing_is_refused(monkeypatch):
    """A well-formed URL whose socket never delivers (what DrakeLcm gives when it cannot join the group)."""

    class DeadLcm:
        def __init__(self, url):
            pass

        def Subscribe(self, channel, handler):
            pass

        def Publish(self, channel, data):
            pass

        def HandleSubscriptions(self, timeout_ms):
            time.sleep(timeout_ms / 1000)
            return 0

    monkeypatch.setattr(lcm_url, "DrakeLcm", DeadLcm)
    with pytest.raises(lcm_url.LcmUrlError, match="did not come back"):
        lcm_url.open_lcm("udpm://239.255.76.67:7667?ttl=0", self_test_timeout=0.3)


def test_real_loopback_url_opens_and_delivers(loopback_lcm_url):
    """The bus `open_lcm` gives carries messages: one published on it is received, unchanged."""
    bus = lcm_url.open_lcm(loopback_lcm_url)
    got = []
    bus.Subscribe("LCDP_TEST_LOOPBACK", got.append)
    deadline = time.monotonic() + 2.0
    while not got and time.monotonic() < deadline:
        bus.Publish("LCDP_TEST_LOOPBACK", b"\x00lcdp\xff")
        bus.HandleSubscriptions(50)
    assert got and got[0] == b"\x00lcdp\xff"
    # ...and only on its own port: a bus on the next port hears nothing of it.
    port = urlsplit(loopback_lcm_url).port
    other = lcm_url.open_lcm(loopback_lcm_url.replace(f":{port}?", f":{port + 1}?"))
    heard = []
    other.Subscribe("LCDP_TEST_LOOPBACK", heard.append)
    bus.Publish("LCDP_TEST_LOOPBACK", b"elsewhere")
    other.HandleSubscriptions(200)
    assert not heard


def test_startup_without_a_robot_times_out_clearly(loopback_lcm_url):
    started = time.monotonic()
    r = run_lcdp("deploy", "grasp-return", "--policy", "expert", "--lcm", loopback_lcm_url, "--startup-timeout", "1",
                 timeout=60)
    assert r.returncode == 2, r.stderr
    assert "no message on IIWA_STATUS" in r.stderr and "sim-robot" in r.stderr and "Nothing was commanded" in r.stderr
    assert time.monotonic() - started < 30


# ---- the safety filter ----------------------------------------------------------------------------
class _Watch:
    def __init__(self):
        self.ages = {"IIWA_STATUS": 0.0}

    def age(self, channel, now=None):
        return self.ages[channel]


def _filter(watch=None, clock=None):
    lo, hi = -np.ones(7), np.ones(7)
    lines = []
    f = CommandSafetyFilter(q_lo=lo, q_hi=hi, v_max=np.full(7, 2.0), width_range=(0.0, 0.11), period=0.005,
                            watch=watch, timeouts={"IIWA_STATUS": 0.5}, clock=clock or (lambda: 0.0),
                            log=lines.append)
    return f, lines


class _Loop:
    """The filter advanced by a Simulator, as the deploy diagram runs it: each `step` fixes the desired
    command and advances one period, so the periodic update runs once (the one at the period's start)."""

    def __init__(self, f):
        from pydrake.systems.analysis import Simulator

        self.f, self.simulator = f, Simulator(f)
        self.context = self.simulator.get_mutable_context()
        self.ticks = 0

    def step(self, q_des, w_des):
        self.f.get_input_port(0).FixValue(self.context, np.asarray(q_des, float))
        self.f.get_input_port(1).FixValue(self.context, [w_des])
        self.ticks += 1
        self.simulator.AdvanceTo(self.ticks * self.f.period)
        return (np.array(self.f.GetOutputPort("iiwa_position_command").Eval(self.context)),
                float(self.f.GetOutputPort("wsg_position_command").Eval(self.context)[0]))


def test_safety_filter_limits_steps_joints_and_gripper():
    t = [0.0]
    f, lines = _filter(clock=lambda: t[0])
    loop = _Loop(f)
    ctx = loop.context
    f.initialize(ctx, np.zeros(7), 0.05)
    t[0] = 0.005
    q, w = loop.step(np.full(7, 0.5), 0.5)  # a 0.5 rad jump and an impossible opening
    np.testing.assert_allclose(q, np.full(7, 2.0 * 0.005))  # v_max * wall dt
    assert w == pytest.approx(0.11)
    t[0] = 0.010 + 0.0001  # a burst after a stall is capped at two periods
    q2, _ = loop.step(np.full(7, 0.5), -0.2)
    np.testing.assert_allclose(q2 - q, np.full(7, 2.0 * 0.0051))
    t[0] = 10.0  # a long stall does not allow a long jump
    q3, w3 = loop.step(np.full(7, 0.5), -0.2)
    np.testing.assert_allclose(q3 - q2, np.full(7, 2.0 * 0.01))
    assert w3 == 0.0
    for _ in range(400):  # beyond the joint limits: stops at the limit
        t[0] += 0.005
        q, _ = loop.step(np.full(7, 5.0), 0.05)
    np.testing.assert_allclose(q, np.ones(7))
    info = f.info(ctx)
    assert info["step_limited"] > 0 and info["joint_clamped"] > 0 and info["width_clamped"] == 3
    assert not f.holding(ctx) and not lines


def _commanding(f, ctx) -> bool:
    return bool(f.GetOutputPort("commanding").Eval(ctx)[0])


def test_safety_filter_stops_commanding_on_lost_status_and_on_nan():
    watch = _Watch()
    t = [0.0]
    f, lines = _filter(watch, clock=lambda: t[0])
    loop = _Loop(f)
    ctx = loop.context
    f.initialize(ctx, np.zeros(7), 0.05)
    assert _commanding(f, ctx)
    t[0] = 0.005
    q_sent, w_sent = loop.step(np.full(7, 0.5), 0.07)
    watch.ages["IIWA_STATUS"] = 0.6
    t[0] = 0.010
    q, w = loop.step(np.full(7, 0.9), 0.1)
    assert f.holding(ctx) and not _commanding(f, ctx)  # nothing more is published
    np.testing.assert_allclose(q, q_sent)  # (the last command, which the drivers hold, unsent again)
    assert w == pytest.approx(w_sent)
    assert len(lines) == 1 and "lost IIWA_STATUS" in lines[0] and "0.60 s" in lines[0]
    assert "stopped commanding" in lines[0]
    watch.ages["IIWA_STATUS"] = 0.0  # latched: a returning status does not resume anything
    t[0] = 0.015
    q, _ = loop.step(np.full(7, 0.9), 0.1)
    np.testing.assert_allclose(q, q_sent)
    assert not _commanding(f, ctx) and len(lines) == 1

    # A stall of the deploy loop itself (the update comes late) is judged after the next pump.
    watch = _Watch()
    t = [0.0]
    f, lines = _filter(watch, clock=lambda: t[0])
    loop = _Loop(f)
    ctx = loop.context
    f.initialize(ctx, np.zeros(7), 0.05)
    watch.ages["IIWA_STATUS"] = 0.8
    t[0] = 0.8
    loop.step(np.zeros(7), 0.05)
    assert not f.holding(ctx) and not lines
    watch.ages["IIWA_STATUS"] = 0.001  # the pump after the stall found fresh status
    t[0] = 0.801
    loop.step(np.zeros(7), 0.05)
    assert not f.holding(ctx)
    watch.ages["IIWA_STATUS"] = 0.8  # ...or found none: now it holds
    t[0] = 0.802
    loop.step(np.zeros(7), 0.05)
    assert f.holding(ctx) and len(lines) == 1

    f, lines = _filter(_Watch(), clock=lambda: 0.0)
    loop = _Loop(f)
    ctx = loop.context
    f.initialize(ctx, np.full(7, 0.1), 0.05)
    q, _ = loop.step(np.full(7, np.nan), 0.05)
    np.testing.assert_allclose(q, np.full(7, 0.1))
    assert f.holding(ctx) and not _commanding(f, ctx) and "non-finite" in lines[0]


def test_command_publisher_sends_nothing_once_commanding_drops():
    """The publisher of the deploy diagram, simulated: 200 Hz / 20 Hz while commanding, then silence."""
    from drake import lcmt_iiwa_command, lcmt_schunk_wsg_command
    from pydrake.lcm import DrakeLcm
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from lcdp.eval.hardware.deploy_diagram import CommandPublisher

    lcm = DrakeLcm("memq://lcdp_command_publisher_test")
    heard = {"IIWA_COMMAND": [], "SCHUNK_WSG_COMMAND": []}
    lcm.Subscribe("IIWA_COMMAND", lambda d: heard["IIWA_COMMAND"].append(lcmt_iiwa_command.decode(d)))
    lcm.Subscribe("SCHUNK_WSG_COMMAND", lambda d: heard["SCHUNK_WSG_COMMAND"].append(lcmt_schunk_wsg_command.decode(d)))
    builder = DiagramBuilder()
    publisher = builder.AddSystem(CommandPublisher(lcm, 7, 0.005, 0.05))
    sources = {name: builder.AddSystem(ConstantVectorSource(value)) for name, value in (
        ("iiwa_position", np.linspace(-0.3, 0.3, 7)), ("wsg_position", [0.042]), ("commanding", [1.0]))}
    for name, source in sources.items():
        builder.Connect(source.get_output_port(), publisher.GetInputPort(name))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.1)
    lcm.HandleSubscriptions(0)
    n_iiwa, n_wsg = len(heard["IIWA_COMMAND"]), len(heard["SCHUNK_WSG_COMMAND"])
    assert n_iiwa == 21 and n_wsg == 3, (n_iiwa, n_wsg)  # t = 0, 0.005, ..., 0.1 and 0, 0.05, 0.1
    msg = heard["IIWA_COMMAND"][-1]
    np.testing.assert_allclose(msg.joint_position, np.linspace(-0.3, 0.3, 7))
    assert msg.num_joints == 7 and msg.num_torques == 0 and msg.utime == 100000
    assert heard["SCHUNK_WSG_COMMAND"][-1].target_position_mm == pytest.approx(42.0)
    assert publisher.sent == {"IIWA_COMMAND": n_iiwa, "SCHUNK_WSG_COMMAND": n_wsg}
    source = sources["commanding"]
    source.get_mutable_source_value(source.GetMyMutableContextFromRoot(simulator.get_mutable_context())).SetFromVector([0.0])
    simulator.AdvanceTo(1.0)
    lcm.HandleSubscriptions(0)
    assert (len(heard["IIWA_COMMAND"]), len(heard["SCHUNK_WSG_COMMAND"])) == (n_iiwa, n_wsg)
