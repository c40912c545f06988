"""Input sources for the teleop loop: what the operator did since the last policy step.

The loop calls `source.poll()` once per policy step and gets an `InputFrame`: key nudges (counts per
motion), the gamepad's analog motion (dead zone applied), episode commands (counts), how many
browser tabs are connected, and lines the operator should read (a tab connected or closed, a
gamepad appeared). Two sources:

- `MeshcatInput`: Meshcat buttons (one per key, see `bindings`) and `Meshcat.GetGamepad()`;
- `ScriptedInput`: a list of frames, or a function of the observation (tests, replays).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from lcdp.envs import ARM
from lcdp.teleop import bindings as B

DEAD_ZONE = 0.15


@dataclass
class InputFrame:
    nudges: dict[str, int] = field(default_factory=dict)  # motion -> key events since the last poll
    analog: dict[str, float] = field(default_factory=dict)  # motion axis ("x", "y", "z", "yaw") -> [-1, 1]
    commands: dict[str, int] = field(default_factory=dict)  # episode command -> presses since the last poll
    connections: int = 1  # browser tabs connected (a scripted source is always "connected")
    gamepad: bool = False  # a gamepad is reporting
    messages: list[str] = field(default_factory=list)
    # For scripted sources only: an absolute action to send (overrides nudges and analog).
    target: np.ndarray | None = None

    def moved(self) -> bool:
        return (
            self.target is not None
            or any(v > 0 for v in self.nudges.values())
            or any(abs(v) > 0 for v in self.analog.values())
            or self.commands.get(B.GRIPPER, 0) > 0
        )


def dead_zone(v, zone: float = DEAD_ZONE) -> np.ndarray:
    """Radial dead zone, rescaled so the output starts at 0 at the zone's edge and reaches 1 at full tilt."""
    v = np.asarray(v, dtype=float)
    r = float(np.linalg.norm(v))
    if r <= zone:
        return np.zeros_like(v)
    return v / r * min(1.0, (r - zone) / (1.0 - zone))


def gamepad_motion(axes, button_values, arm: bool) -> dict[str, float]:
    """Standard-mapping gamepad axes/buttons -> motion axes in screen terms (right, up, raise, yaw)."""
    axes = list(axes) + [0.0] * max(0, 4 - len(axes))
    stick = dead_zone([axes[B.GAMEPAD_AXES["x"]], -axes[B.GAMEPAD_AXES["y"]]])  # browser y is down
    out = {"right": float(stick[0]), "up": float(stick[1])}
    if arm:
        out["raise"] = float(dead_zone([-axes[B.GAMEPAD_AXES["z"]]])[0])
        buttons = list(button_values) + [0.0] * max(0, 8 - len(button_values))
        out["yaw"] = float(dead_zone([buttons[B.GAMEPAD_YAW[1]] - buttons[B.GAMEPAD_YAW[0]]])[0])
    return {k: v for k, v in out.items() if v != 0.0}


class MeshcatInput:
    """Keyboard (through Meshcat buttons) and gamepad (through Meshcat's gamepad messages), with the
    bindings of one robot kind (`TaskDef.robot`).

    Clicks are counted from the previous poll, so keys only matter once a page is connected and
    has received the buttons (a browser that is not connected has no buttons to click). When the
    number of connected tabs changes, the gamepad state Meshcat last received may be stale (a
    closed tab never sends "released"), so it is ignored until a new, different state arrives.
    """

    def __init__(self, meshcat, robot: str):
        self.meshcat = meshcat
        self.arm = robot == ARM
        self.bindings = B.key_bindings(robot)
        for b in self.bindings:
            meshcat.AddButton(b.label, b.keycode)
        self._clicks = {b.label: 0 for b in self.bindings}
        self._connections = 0
        self._gamepad_present = False
        self._stale_gamepad = None
        self._pressed: dict[str, bool] = {}

    def discard_pending(self) -> int:
        """Forget key events that arrived since the last poll (pressed while the loop was busy); returns how many."""
        dropped = 0
        for b in self.bindings:
            count = self.meshcat.GetButtonClicks(b.label)
            dropped += max(0, count - self._clicks[b.label])
            self._clicks[b.label] = count
        return dropped

    def _gamepad_reading(self):
        gp = self.meshcat.GetGamepad()
        if gp.index is None:
            return None
        return (int(gp.index), tuple(float(a) for a in gp.axes), tuple(float(b) for b in gp.button_values))

    def poll(self) -> InputFrame:
        frame = InputFrame()
        n = self.meshcat.GetNumActiveConnections()
        reading = self._gamepad_reading()
        if n != self._connections:
            if n == 0:
                frame.messages.append("browser: no tab connected (closed?) - the episode is paused; "
                                      f"open {self.meshcat.web_url()} to continue")
            elif self._connections == 0:
                frame.messages.append(f"browser: {n} tab{'s' if n > 1 else ''} connected")
            elif n > self._connections:
                frame.messages.append(f"browser: another tab connected ({n} open); keys and buttons from every "
                                      "tab count")
            else:
                frame.messages.append(f"browser: a tab closed ({n} still open)")
            self._connections = n
            self._stale_gamepad = reading  # whatever Meshcat holds now may be a dead tab's last state
        frame.connections = n

        for b in self.bindings:
            count = self.meshcat.GetButtonClicks(b.label)
            new = count - self._clicks[b.label]
            self._clicks[b.label] = count
            if new <= 0:
                continue
            if b.command in B.MOTIONS:
                frame.nudges[b.command] = frame.nudges.get(b.command, 0) + new
            else:
                frame.commands[b.command] = frame.commands.get(b.command, 0) + new

        stale = reading is not None and reading == self._stale_gamepad
        if not stale:
            self._stale_gamepad = None
        present = reading is not None and not stale
        if present != self._gamepad_present:
            if present:
                frame.messages.append("gamepad: connected (left stick moves)")
            elif stale:
                frame.messages.append("gamepad: ignored until it reports a new state (the browser tabs changed)")
            else:
                frame.messages.append("gamepad: gone (keyboard only)")
            self._gamepad_present = present
        if present:
            _, axes, buttons = reading
            frame.gamepad = True
            frame.analog = gamepad_motion(axes, buttons, self.arm)
            for command, index in B.GAMEPAD_BUTTONS.items():
                if command == B.GRIPPER and not self.arm:
                    continue
                down = index < len(buttons) and buttons[index] > 0.5
                if down and not self._pressed.get(command, False):
                    frame.commands[command] = frame.commands.get(command, 0) + 1
                self._pressed[command] = down
        return frame


class ScriptedInput:
    """Frames from a list (one per poll, then empty frames), or from `fn(step, obs) -> InputFrame`.

    `observe(obs)` is called by the loop after each step so a function can close the loop (an expert).
    """

    def __init__(self, frames: Iterable[InputFrame] | None = None, fn: Callable | None = None):
        self._frames = list(frames or [])
        self._fn = fn
        self._k = 0
        self.obs = None

    def observe(self, obs) -> None:
        self.obs = obs

    def poll(self) -> InputFrame:
        k, self._k = self._k, self._k + 1
        if self._fn is not None:
            return self._fn(k, self.obs)
        return self._frames[k] if k < len(self._frames) else InputFrame()
