"""The robot-side safety filter of `lcdp deploy`: every joint and gripper command passes through it.

    desired joints (diff IK, ramped) ─┐                       ┌─ iiwa_position_command ──┐
    desired opening (policy target)  ─┴─ CommandSafetyFilter ─┼─ wsg_position_command ───┼─▶ CommandPublisher
                                                              └─ commanding (1; 0: HOLD) ┘

It starts from the measured robot (`initialize`, after the startup wait has seen its status).

Per command period:
  * joint positions are clamped to the arm model's joint limits (minus a margin);
  * each joint moves at most `v_max * dt` from the previous command, where dt is the *wall-clock*
    time since the previous command (capped at two periods): a loop that stalls (a slow policy
    step) and then catches up in a burst cannot make the arm jump, it falls behind and catches up
    at the speed limit;
  * the gripper opening is clamped to the gripper's range;
  * a non-finite desired command, or a watched channel (the iiwa and WSG status, and the camera
    streams an image policy reads) silent for longer than its timeout, latches HOLD (a stall of the
    deploy loop itself is not mistaken for silence: the check waits for the pump after it). HOLD
    means *no command at all* from then on: `commanding` drops to 0 in the same update, so the
    publisher sends nothing, not even the last command again, and the robot's own drivers hold
    (each keeps its last command; a driver restarted later starts from its own measured position
    and never hears this run). One line on stderr says why. The latch only clears by restarting
    the deploy; a status stream that comes back is not followed.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

INFO = ["hold", "step_limited", "joint_clamped", "width_clamped", "last_wall"]


class CommandSafetyFilter(LeafSystem):
    def __init__(self, *, q_lo, q_hi, v_max, width_range, period: float, watch=None,
                 timeouts: dict[str, float] | None = None, clock=time.monotonic, log=None):
        super().__init__()
        self.q_lo, self.q_hi = np.asarray(q_lo, float), np.asarray(q_hi, float)
        self.v_max = np.asarray(v_max, float)
        self.width_lo, self.width_hi = (float(v) for v in width_range)
        self.period = float(period)
        self.watch = watch
        self.timeouts = dict(timeouts or {})
        self.clock = clock
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.armed = False  # the watchdog starts once the startup wait has seen every channel
        self.hold_reason: str | None = None
        self.hold_wall: float | None = None
        self.DeclareVectorInputPort("iiwa_position_desired", 7)
        self.DeclareVectorInputPort("wsg_position_desired", 1)
        self._q = self.DeclareDiscreteState(7)
        self._w = self.DeclareDiscreteState(1)
        self._info = self.DeclareDiscreteState(BasicVector(np.zeros(len(INFO))))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("iiwa_position_command", self._q)
        self.DeclareStateOutputPort("wsg_position_command", self._w)
        self.DeclareVectorOutputPort("commanding", 1, self._calc_commanding,
                                     {self.discrete_state_ticket(self._info)})

    # ---- setup ----------------------------------------------------------------------------------
    def initialize(self, context, q_measured, width_measured) -> None:
        """Start from the measured robot (never from a default posture) and arm the watchdog."""
        context.get_mutable_discrete_state(self._q).SetFromVector(np.asarray(q_measured, float))
        context.get_mutable_discrete_state(self._w).SetFromVector([float(width_measured)])
        info = np.zeros(len(INFO))
        info[INFO.index("last_wall")] = self.clock()
        context.get_mutable_discrete_state(self._info).SetFromVector(info)
        self.armed = True

    def info(self, context) -> dict:
        v = context.get_discrete_state(self._info).get_value()
        return {name: float(v[i]) for i, name in enumerate(INFO) if name != "last_wall"}

    def holding(self, context) -> bool:
        return bool(context.get_discrete_state(self._info).get_value()[0])

    def _calc_commanding(self, context, output) -> None:
        output.SetFromVector([0.0 if self.holding(context) else 1.0])

    # ---- the pure step (also used by tests) ----------------------------------------------------
    def step(self, q_prev, q_desired, wall_dt: float) -> tuple[np.ndarray, bool, bool]:
        """(next joint command, step limited?, clamped to limits?)"""
        q_desired = np.asarray(q_desired, float)
        q_clamped = np.clip(q_desired, self.q_lo, self.q_hi)
        clamped = bool(np.any(q_clamped != q_desired))
        dt = min(max(wall_dt, 0.0), 2 * self.period)
        max_step = self.v_max * dt
        delta = q_clamped - q_prev
        limited_delta = np.clip(delta, -max_step, max_step)
        limited = bool(np.any(np.abs(limited_delta - delta) > 1e-12))
        return np.clip(q_prev + limited_delta, self.q_lo, self.q_hi), limited, clamped

    def _stale(self) -> str | None:
        if self.watch is None or not self.armed:
            return None
        now = time.monotonic()
        for channel, timeout in self.timeouts.items():
            age = self.watch.age(channel, now)
            if age > timeout:
                return f"lost {channel}: no message for {age:.2f} s (timeout {timeout:.2f} s)"
        return None

    def _update(self, context, state) -> None:
        info = state.get_mutable_discrete_state(self._info).get_mutable_value()
        now = self.clock()
        wall_dt = now - info[4]
        info[4] = now
        if info[0]:
            return  # latched: nothing is sent any more (see `commanding`)
        q_des = np.asarray(self.get_input_port(0).Eval(context), float)
        w_des = float(self.get_input_port(1).Eval(context)[0])
        # A watched stream is judged only right after the bus was pumped: when this update comes
        # late (our own loop stalled, e.g. in the same event batch as a slow policy step), the
        # arrival times are as old as the stall; the next update, one pump later, judges them.
        reason = self._stale() if wall_dt <= 2 * self.period else None
        if reason is None and not (np.all(np.isfinite(q_des)) and np.isfinite(w_des)):
            reason = "non-finite desired command"
        if reason is not None:
            # The last command stays in the state, unsent: it is what the drivers are holding.
            info[0] = 1.0
            q_last = context.get_discrete_state(self._q).get_value()
            w_last = float(context.get_discrete_state(self._w).get_value()[0])
            self.hold_reason, self.hold_wall = reason, time.monotonic()
            self.log(f"lcdp deploy: HOLD: {reason}; stopped commanding: the robot's drivers hold their last "
                     f"command (arm q = {np.array2string(q_last, precision=3)}, gripper {w_last:.3f} m); "
                     f"restart the deploy to resume")
            return
        q_prev = context.get_discrete_state(self._q).get_value()
        q_next, limited, clamped = self.step(q_prev, q_des, wall_dt)
        w_next = float(np.clip(w_des, self.width_lo, self.width_hi))
        info[1] += limited
        info[2] += clamped
        info[3] += w_next != w_des
        state.get_mutable_discrete_state(self._q).SetFromVector(q_next)
        state.get_mutable_discrete_state(self._w).SetFromVector([w_next])
