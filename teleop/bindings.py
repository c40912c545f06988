"""What each key and gamepad control does, per robot kind. One table feeds the Meshcat panel, `--help` and the README.

A task's bindings follow its `TaskDef.robot`: `lcdp.envs.PUSHER` (planar moves) or `lcdp.envs.ARM`
(planar moves, up/down, yaw and the gripper), whatever the task is called.

Keys are Meshcat buttons: `Meshcat.AddButton(label, keycode)` turns every keydown of `keycode` in a
connected browser (a held key autorepeats) into one click of the button, and the teleop loop turns
each new click into one fixed nudge of the commanded target. A button takes one keycode, so a motion
bound to both an arrow and a letter is two buttons.

Gamepad (the W3C "standard" mapping, as Meshcat reports it): the left stick moves in the horizontal
plane; for the arm the right stick's vertical axis moves up/down and the triggers yaw. Buttons act on
their press (edge), not while held.
"""

from __future__ import annotations

from dataclasses import dataclass

from lcdp.envs import ARM, PUSHER, TASKS


@dataclass(frozen=True)
class KeyBinding:
    command: str  # a motion (MOTIONS) or an episode command (COMMANDS)
    keycode: str  # a KeyboardEvent.code
    label: str  # the Meshcat button's label (unique)


# Episode commands, the same for every task.
SAVE, DISCARD, RESET, QUIT, GRIPPER = "save", "discard", "reset", "quit", "gripper"
COMMANDS = (SAVE, DISCARD, RESET, QUIT, GRIPPER)

# Motions are screen directions; each robot kind's mapping says which world axis they move along
# (push tasks: the view looks down the table with +x right and +y up the screen).
UP, DOWN, LEFT, RIGHT = "up", "down", "left", "right"
RAISE, LOWER, YAW_PLUS, YAW_MINUS = "raise", "lower", "yaw+", "yaw-"
MOTIONS = (UP, DOWN, LEFT, RIGHT, RAISE, LOWER, YAW_PLUS, YAW_MINUS)

# World direction of each screen direction, per robot kind.
PLANAR_AXES = {UP: "+y", DOWN: "-y", LEFT: "-x", RIGHT: "+x"}
ARM_AXES = {UP: "-x", DOWN: "+x", LEFT: "-y", RIGHT: "+y"}  # the view faces the arm (looks along -x)

_MOVE_KEYS = ((UP, "ArrowUp"), (DOWN, "ArrowDown"), (LEFT, "ArrowLeft"), (RIGHT, "ArrowRight"),
              (UP, "KeyW"), (DOWN, "KeyS"), (LEFT, "KeyA"), (RIGHT, "KeyD"))
_ARM_EXTRA = (
    KeyBinding(RAISE, "KeyE", "Move up (+z)  [E]"),
    KeyBinding(LOWER, "KeyQ", "Move down (-z)  [Q]"),
    KeyBinding(YAW_PLUS, "KeyZ", "Yaw +  [Z]"),
    KeyBinding(YAW_MINUS, "KeyX", "Yaw -  [X]"),
    KeyBinding(GRIPPER, "Space", "Gripper open/close  [Space]"),
)
_EPISODE = (
    KeyBinding(SAVE, "Enter", "Save episode  [Enter]"),
    KeyBinding(DISCARD, "Backspace", "Discard, same seed  [Backspace]"),
    KeyBinding(RESET, "KeyR", "Discard, new seed  [R]"),
    KeyBinding(QUIT, "Escape", "Quit  [Esc]"),
)

# Gamepad button indices in the standard mapping.
GAMEPAD_BUTTONS = {
    SAVE: 9,  # Start / Options / Menu
    DISCARD: 8,  # Back / Select / View
    RESET: 3,  # Y / triangle
    GRIPPER: 0,  # A / cross (arm only)
}
GAMEPAD_YAW = (6, 7)  # left trigger: yaw -, right trigger: yaw + (arm only)
GAMEPAD_AXES = {"x": 0, "y": 1, "z": 3}  # left stick x, left stick y (down is +), right stick y (arm)


def axes(robot: str) -> dict[str, str]:
    return ARM_AXES if robot == ARM else PLANAR_AXES


def key_bindings(robot: str) -> tuple[KeyBinding, ...]:
    world = axes(robot)
    moves = tuple(
        KeyBinding(motion, code, f"Move {world[motion]}  [{code.removeprefix('Key')}]") for motion, code in _MOVE_KEYS
    )
    return moves + (_ARM_EXTRA if robot == ARM else ()) + _EPISODE


# What differs per robot kind, for the help text: its name, the keyboard lines, the gamepad line.
_KIND_HELP = {
    PUSHER: ("planar pusher", ["right = +x, up = +y (the view looks down the table)"], None),
    ARM: ("arm", ["the view faces the arm: up = -x (toward its base), right = +y;",
                  "E raise, Q lower, Z yaw +, X yaw - (3 degrees a press), Space gripper open/close"],
          "right stick up/down, LT/RT yaw, A gripper open/close"),
}


def _kind(robot: str) -> str:
    tasks = ", ".join(TASKS.names(where=lambda task: task.robot == robot)) or "no task registered"
    return f"{_KIND_HELP[robot][0]} ({tasks})"


def help_text(robot: str | None = None) -> str:
    """The bindings as plain text (for `--help`, stdout and the README): of one robot kind, or of every kind."""
    robots = [robot] if robot else list(_KIND_HELP)
    lines = ["keyboard (in the Meshcat browser tab; a held key repeats, each key event is one 5 mm nudge):",
             "  ArrowUp/W up   ArrowDown/S down   ArrowLeft/A left   ArrowRight/D right   (screen directions)"]
    for kind in robots:
        first, *more = _KIND_HELP[kind][1]
        lines += [f"  {_kind(kind)}: {first}", *(f"    {line}" for line in more)]
    lines += [
        "  Enter save episode (then mirror it, for a task with a mirror)   Backspace discard (retry same seed)",
        "  R discard and reset to a new seed   Esc quit (an unsaved episode is discarded)",
        "gamepad (press a button in the tab once so the browser exposes it; may be plugged in any time):",
        "  left stick moves (dead zone 0.15)   Start save   Back discard   Y new seed",
    ]
    lines += [f"  {_kind(kind)} also: {_KIND_HELP[kind][2]}" for kind in robots if _KIND_HELP[kind][2]]
    lines.append("recording starts with the first move; the episode stops at the task's end or time limit")
    return "\n".join(lines)
