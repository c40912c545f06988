"""The diagram of `lcdp deploy`: a policy system against Drake's LCM hardware-interface systems.

    LcmInterfaceSystem(DrakeLcm(url))   pumps every subscription below, once per simulator step

    IIWA_STATUS ─▶ LcmSubscriberSystem ─▶ IiwaStatusReceiver ── position_measured ─┬─▶ ArmProprio ─▶ proprio
    SCHUNK_WSG_STATUS ─▶ LcmSubscriberSystem ─▶ SchunkWsgStatusReceiver ── state ──┤
    DRAKE_RGBD_CAMERA_IMAGES_<cam> ─▶ LcmSubscriberSystem ─▶ LcmImageArrayToImages ─▶ <cam>_image
    LCDP_BRICK_STATE ─▶ LcmSubscriberSystem ─▶ PrivilegedState ─▶ state   (expert / state policies;
                                                                      simulation only)
    policy system (DiffusionPolicySystem | ExpertPolicySystem) ── action ─▶
      EndEffectorController (configured as the scene's own, on the scene's ArmDiffIk) ──
        arm_desired_state[:7] (ramped over the period), wsg_position ─▶
      CommandSafetyFilter (joint limits, step limit, gripper range, lost-status HOLD) ─▶
        CommandPublisher: IIWA_COMMAND (lcmt_iiwa_command, position_only)  200 Hz
                          SCHUNK_WSG_COMMAND (lcmt_schunk_wsg_command)      20 Hz
                          while the filter's `commanding` is 1; after a HOLD, nothing at all

Everything task-specific comes from the task's scene (a GraspScene built without cameras, from the
TaskDef's scenario): the rate, the dims of `proprio` and `state`, the controller's configuration
and its differential IK. Proprio is computed here, from measured joint positions by forward
kinematics of that diff IK's arm model (the scene's own grasp frame) and the measured WSG opening:
the hardware has no other end-effector measurement.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from drake import (
    lcmt_iiwa_command,
    lcmt_iiwa_status,
    lcmt_image_array,
    lcmt_schunk_wsg_command,
    lcmt_schunk_wsg_status,
    lcmt_scope,
)
from pydrake.common.value import AbstractValue
from pydrake.manipulation import IiwaStatusReceiver, SchunkWsgStatusReceiver
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem
from pydrake.systems.primitives import MatrixGain
from pydrake.systems.sensors import LcmImageArrayToImages

from lcdp.envs.arm_control import ArmDiffIk, EndEffectorController
from lcdp.envs.geometry import pose_to_vector
from lcdp.eval.hardware import channels as ch
from lcdp.eval.hardware.safety import CommandSafetyFilter
from lcdp.eval.hardware.watch import LcmWatch


class ArmProprio(LeafSystem):
    """Measured joints and WSG state (opening, speed) -> proprio: FK of the grasp frame + opening."""

    def __init__(self, ik: ArmDiffIk, proprio_dim: int):
        super().__init__()
        self.ik = ik
        self.DeclareVectorInputPort("iiwa_position_measured", ik.plant.num_positions())
        self.DeclareVectorInputPort("wsg_state_measured", 2)
        self.DeclareVectorOutputPort("proprio", proprio_dim, self._calc)

    def proprio(self, q, width) -> np.ndarray:
        return pose_to_vector(self.ik.fk(np.asarray(q, float)), float(width))

    def _calc(self, context, output):
        q = self.get_input_port(0).Eval(context)
        width = self.get_input_port(1).Eval(context)[0]
        output.SetFromVector(self.proprio(q, width))


class PrivilegedState(LeafSystem):
    """The scene's `state` rebuilt from LCM: brick pose (9, from LCDP_BRICK_STATE), measured joints
    and measured opening (1). Only `lcdp sim-robot` publishes the brick pose."""

    def __init__(self, n_joints: int, state_dim: int):
        super().__init__()
        if ch.BRICK_STATE_DIM + n_joints + 1 != state_dim:
            raise ValueError(f"the scene's state has {state_dim} entries, not brick pose ({ch.BRICK_STATE_DIM}) "
                             f"+ {n_joints} joints + opening: {ch.BRICK_STATE} cannot rebuild it")
        self.DeclareAbstractInputPort("brick_scope", AbstractValue.Make(lcmt_scope()))
        self.DeclareVectorInputPort("iiwa_position_measured", n_joints)
        self.DeclareVectorInputPort("wsg_state_measured", 2)
        self.DeclareVectorOutputPort("state", state_dim, self._calc)

    @staticmethod
    def brick(msg) -> np.ndarray:
        value = np.asarray(msg.value, float)
        if value.shape != (ch.BRICK_STATE_DIM,):
            return np.full(ch.BRICK_STATE_DIM, np.nan)
        return value

    def _calc(self, context, output):
        brick = self.brick(self.get_input_port(0).Eval(context))
        q = self.get_input_port(1).Eval(context)
        width = self.get_input_port(2).Eval(context)[0]
        output.SetFromVector(np.concatenate([brick, q, [width]]))


class CommandPublisher(LeafSystem):
    """IIWA_COMMAND and SCHUNK_WSG_COMMAND, each on its own period, while `commanding` is 1.

    The messages are those of Drake's IiwaCommandSender (position_only: positions, no torques) and
    SchunkWsgCommandSender (opening in mm, 40 N). Unlike an LcmPublisherSystem, which publishes on
    every period whatever its input holds, this one sends nothing once the safety filter's HOLD has
    dropped `commanding` to 0: the drivers then hold on their own, and a driver restarted later
    never receives a command from this run. `sent` counts the messages sent per channel.
    """

    def __init__(self, lcm, n_joints: int, iiwa_period: float, wsg_period: float):
        super().__init__()
        self.lcm = lcm
        self.sent = {ch.IIWA_COMMAND: 0, ch.WSG_COMMAND: 0}
        self.DeclareVectorInputPort("iiwa_position", n_joints)
        self.DeclareVectorInputPort("wsg_position", 1)
        self.DeclareVectorInputPort("commanding", 1)
        self.DeclarePeriodicPublishEvent(iiwa_period, 0.0, self._publish_iiwa)
        self.DeclarePeriodicPublishEvent(wsg_period, 0.0, self._publish_wsg)

    def _send(self, context, channel: str, data: bytes):
        if self.GetInputPort("commanding").Eval(context)[0] < 0.5:
            return EventStatus.DidNothing()
        self.lcm.Publish(channel, data, context.get_time())
        self.sent[channel] += 1
        return EventStatus.Succeeded()

    def _publish_iiwa(self, context):
        q = self.GetInputPort("iiwa_position").Eval(context)
        return self._send(context, ch.IIWA_COMMAND, iiwa_command_message(q, _utime(context)))

    def _publish_wsg(self, context):
        width = self.GetInputPort("wsg_position").Eval(context)[0]
        return self._send(context, ch.WSG_COMMAND, wsg_command_message(width, _utime(context)))


def _utime(context) -> int:
    return int(round(context.get_time() * 1e6))


@dataclass
class DeployOptions:
    command_period: float = 0.005  # IIWA_COMMAND (the iiwa driver's 200 Hz)
    wsg_command_period: float = 0.05
    status_timeout: float = 0.5  # s without IIWA_STATUS / SCHUNK_WSG_STATUS -> HOLD
    camera_timeout: float = 1.0  # s without a camera frame (image policies) -> HOLD
    velocity_fraction: float = 1.0  # of the model's joint velocity limits, for the step limit
    joint_limit_margin: float = 0.02  # rad inside the model's joint limits


@dataclass
class DeployDiagram:
    diagram: object
    policy: object
    controller: EndEffectorController
    safety: CommandSafetyFilter
    publisher: CommandPublisher
    proprio: ArmProprio
    iiwa_status: IiwaStatusReceiver
    wsg_status: SchunkWsgStatusReceiver
    watch: LcmWatch
    interface: LcmInterfaceSystem
    required: list[str]  # channels the startup waits for
    inputs: list[str] = field(default_factory=list)  # the policy system's inputs

    @property
    def n_joints(self) -> int:
        return self.controller.ik.plant.num_positions()

    def contexts(self, root):
        return {name: getattr(self, name).GetMyMutableContextFromRoot(root)
                for name in ("policy", "controller", "safety", "proprio")}


def controller_like(controller: EndEffectorController) -> EndEffectorController:
    """A new EndEffectorController configured as `controller` (the scene's), on the same ArmDiffIk.

    A system belongs to one diagram, so the deploy diagram cannot hold the scene's own controller;
    this one has its diff IK (a pure function of its arguments), workspace box, opening range and
    projection tolerance.
    """
    workspace = {axis: (float(lo), float(hi)) for axis, lo, hi in zip("xyz", controller.box_lo, controller.box_hi)}
    return EndEffectorController(controller.ik, (controller.width_lo, controller.width_hi), workspace,
                                 controller.projection_tolerance)


def build_deploy_diagram(policy_system, scene, lcm, options: DeployOptions | None = None) -> DeployDiagram:
    """Wire `policy_system` (any LeafSystem with an `action` output and inputs among
    overhead_image / wrist_image / proprio / state) to the LCM hardware interface on `lcm`, with the
    controller, rate and dims of `scene` (the task's arm scene; its own diagram is not used)."""
    options = options or DeployOptions()
    ik = scene.controller.ik
    n_joints = ik.plant.num_positions()
    builder = DiagramBuilder()
    # One LcmInterfaceSystem of our own pumps the bus (never an object from LcmBuses.Find()).
    interface = builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    subscriber = functools.partial(_subscriber, builder, interface)
    iiwa_status, wsg_status = _add_status_receivers(builder, subscriber, n_joints)
    proprio = builder.AddNamedSystem("proprio", ArmProprio(ik, scene.spec.dims["proprio"]))
    builder.Connect(iiwa_status.GetOutputPort("position_measured"), proprio.get_input_port(0))
    builder.Connect(wsg_status.GetOutputPort("state"), proprio.get_input_port(1))

    policy = builder.AddNamedSystem("policy", policy_system)
    required, timeouts = _feed_policy(builder, subscriber, policy, proprio, iiwa_status, wsg_status,
                                      scene.spec.dims["state"], options)
    controller = builder.AddNamedSystem("ee_controller", controller_like(scene.controller))
    builder.Connect(policy.GetOutputPort("action"), controller.GetInputPort("action"))

    watch = LcmWatch(lcm, sorted(set(required) | {ch.IIWA_STATUS, ch.WSG_STATUS}))
    safety, publisher = _add_safe_commands(builder, lcm, controller, watch, timeouts, options)
    diagram = builder.Build()
    diagram.set_name("lcdp_deploy")
    inputs = [policy.get_input_port(i).get_name() for i in range(policy.num_input_ports())]
    return DeployDiagram(diagram, policy, controller, safety, publisher, proprio, iiwa_status, wsg_status, watch,
                         interface, required, inputs)


def _subscriber(builder, interface, channel, lcm_type, cpp=True):
    return builder.AddNamedSystem(f"sub_{channel}", LcmSubscriberSystem.Make(
        channel, lcm_type, interface, use_cpp_serializer=cpp))


def _add_status_receivers(builder, subscriber, n_joints: int):
    """The arm's and the gripper's status, decoded (IiwaStatusReceiver, SchunkWsgStatusReceiver)."""
    iiwa_sub = subscriber(ch.IIWA_STATUS, lcmt_iiwa_status)
    iiwa_status = builder.AddNamedSystem("iiwa_status", IiwaStatusReceiver(n_joints))
    builder.Connect(iiwa_sub.get_output_port(), iiwa_status.get_input_port())
    wsg_sub = subscriber(ch.WSG_STATUS, lcmt_schunk_wsg_status)
    wsg_status = builder.AddNamedSystem("wsg_status", SchunkWsgStatusReceiver())
    builder.Connect(wsg_sub.get_output_port(), wsg_status.GetInputPort("lcmt_schunk_wsg_status"))
    return iiwa_status, wsg_status


def _feed_policy(builder, subscriber, policy, proprio, iiwa_status, wsg_status, state_dim: int,
                 options: DeployOptions) -> tuple[list[str], dict[str, float]]:
    """Connect each of the policy's inputs to what the bus carries for it; the channels the startup
    waits for and the watchdog's timeout of each."""
    q_measured = iiwa_status.GetOutputPort("position_measured")
    wsg_measured = wsg_status.GetOutputPort("state")
    required = [ch.IIWA_STATUS, ch.WSG_STATUS]
    timeouts = {ch.IIWA_STATUS: options.status_timeout, ch.WSG_STATUS: options.status_timeout}
    for i in range(policy.num_input_ports()):
        port = policy.get_input_port(i)
        name = port.get_name()
        if name == "proprio":
            builder.Connect(proprio.get_output_port(), port)
            continue
        if name.endswith("_image"):
            camera = name[: -len("_image")]
            channel = ch.camera_channel(camera)
            sub = subscriber(channel, lcmt_image_array)
            decode = builder.AddNamedSystem(f"images_{camera}", LcmImageArrayToImages())
            builder.Connect(sub.get_output_port(), decode.image_array_t_input_port())
            builder.Connect(decode.color_image_output_port(), port)
        elif name == "state":
            channel = ch.BRICK_STATE
            sub = subscriber(channel, lcmt_scope, cpp=False)
            state = builder.AddNamedSystem("privileged_state", PrivilegedState(q_measured.size(), state_dim))
            builder.Connect(sub.get_output_port(), state.get_input_port(0))
            builder.Connect(q_measured, state.get_input_port(1))
            builder.Connect(wsg_measured, state.get_input_port(2))
            builder.Connect(state.get_output_port(), port)
        else:
            raise ValueError(f"the policy system has an input {name!r} that the hardware interface "
                             f"cannot feed (it feeds proprio, <camera>_image and, in simulation, state)")
        required.append(channel)
        timeouts[channel] = max(options.camera_timeout, options.status_timeout)
    return required, timeouts


def _add_safe_commands(builder, lcm, controller, watch: LcmWatch, timeouts: dict[str, float],
                       options: DeployOptions):
    """The controller's desired arm position and opening through the safety filter to the command
    publisher (which sends nothing once the filter holds)."""
    plant = controller.ik.plant
    n_joints = plant.num_positions()
    lo = plant.GetPositionLowerLimits() + options.joint_limit_margin
    hi = plant.GetPositionUpperLimits() - options.joint_limit_margin
    safety = builder.AddNamedSystem("safety", CommandSafetyFilter(
        q_lo=lo, q_hi=hi, v_max=options.velocity_fraction * plant.GetVelocityUpperLimits(),
        width_range=(controller.width_lo, controller.width_hi), period=options.command_period, watch=watch,
        timeouts=timeouts))
    take_q = builder.AddNamedSystem("arm_desired_position", MatrixGain(
        np.hstack([np.eye(n_joints), np.zeros((n_joints, n_joints))])))
    builder.Connect(controller.GetOutputPort("arm_desired_state"), take_q.get_input_port())
    builder.Connect(take_q.get_output_port(), safety.GetInputPort("iiwa_position_desired"))
    builder.Connect(controller.GetOutputPort("wsg_position"), safety.GetInputPort("wsg_position_desired"))
    publisher = builder.AddNamedSystem("command_publisher", CommandPublisher(
        lcm, n_joints, options.command_period, options.wsg_command_period))
    for name in ("iiwa_position", "wsg_position"):
        builder.Connect(safety.GetOutputPort(f"{name}_command"), publisher.GetInputPort(name))
    builder.Connect(safety.GetOutputPort("commanding"), publisher.GetInputPort("commanding"))
    return safety, publisher


def decode_initial(watch: LcmWatch, n_joints: int) -> tuple[np.ndarray, float]:
    """(measured joints, measured opening) from the last IIWA_STATUS and SCHUNK_WSG_STATUS seen."""
    iiwa = lcmt_iiwa_status.decode(watch.stats[ch.IIWA_STATUS].payload)
    wsg = lcmt_schunk_wsg_status.decode(watch.stats[ch.WSG_STATUS].payload)
    if iiwa.num_joints != n_joints:
        raise ValueError(f"IIWA_STATUS reports {iiwa.num_joints} joints; this deploy drives a {n_joints}-joint iiwa")
    return np.asarray(iiwa.joint_position_measured, float), float(wsg.actual_position_mm) / 1000.0


def decode_brick(watch: LcmWatch) -> np.ndarray | None:
    stats = watch.stats.get(ch.BRICK_STATE)
    if stats is None or stats.payload is None:
        return None
    return PrivilegedState.brick(lcmt_scope.decode(stats.payload))


def iiwa_command_message(q, utime: int) -> bytes:
    """An encoded position_only `lcmt_iiwa_command` for joint positions `q` (as IiwaCommandSender's)."""
    msg = lcmt_iiwa_command()
    msg.utime = int(utime)
    msg.joint_position = [float(v) for v in q]
    msg.num_joints = len(msg.joint_position)
    msg.num_torques = 0
    msg.joint_torque = []
    return msg.encode()


def wsg_command_message(width, utime: int, force: float = 40.0) -> bytes:
    """An encoded `lcmt_schunk_wsg_command` for opening `width` (m) at `force` N (SchunkWsgCommandSender's 40 N)."""
    msg = lcmt_schunk_wsg_command()
    msg.utime = int(utime)
    msg.target_position_mm = 1000.0 * float(width)
    msg.force = float(force)
    return msg.encode()
