"""The live status in Meshcat: text lines in the control panel, a status light and the target marker.

Meshcat's panel has no text widget, so each status line is a button whose label is the text; a line
that changes is rewritten by deleting and re-adding the status buttons (in order, below the key
bindings). Labels are only rewritten when their text changes (about once a second while recording).
The status light (a sphere beside the table) is grey when ready, red while recording, yellow while
paused or busy, green once the task has succeeded and blue when a failed episode is over. The orange
disc is the commanded target. These objects live in Meshcat only; the cameras never see them.
"""

from __future__ import annotations

import numpy as np

COLORS = {
    "ready": (0.6, 0.6, 0.6),
    "recording": (0.9, 0.1, 0.1),
    "paused": (0.95, 0.8, 0.1),
    "busy": (0.95, 0.8, 0.1),
    "success": (0.1, 0.8, 0.2),
    "over": (0.2, 0.4, 0.9),
}
_PREFIXES = ("", "Task: ", "Events: ", "Saved: ", "Last: ")


class NullStatus:
    def show(self, lines: list[str], light: str) -> None:
        pass

    def target(self, xyz: np.ndarray) -> None:
        pass


class MeshcatStatus:
    def __init__(self, meshcat, light_xyz=(0.40, 0.28, 0.03)):
        from pydrake.geometry import Cylinder, Rgba, Sphere
        from pydrake.math import RigidTransform

        self.meshcat = meshcat
        self._labels: list[str] = []
        self._light = None
        meshcat.SetObject("/teleop/status_light", Sphere(0.02), Rgba(*COLORS["ready"], 1.0))
        meshcat.SetTransform("/teleop/status_light", RigidTransform(np.asarray(light_xyz, dtype=float)))
        meshcat.SetObject("/teleop/target", Cylinder(0.012, 0.003), Rgba(1.0, 0.5, 0.0, 0.7))
        self._RigidTransform = RigidTransform

    def show(self, lines: list[str], light: str) -> None:
        labels = [f"{p}{text}" for p, text in zip(_PREFIXES, lines)]
        labels[0] = f"\u25cf {labels[0]}"  # a dot: the line with the recording state
        if labels != self._labels:
            for label in self._labels:
                self.meshcat.DeleteButton(label)
            for label in labels:
                self.meshcat.AddButton(label)
            self._labels = labels
        if light != self._light:
            self.meshcat.SetProperty("/teleop/status_light/<object>", "color", [*COLORS[light], 1.0])
            self._light = light

    def target(self, xyz: np.ndarray) -> None:
        self.meshcat.SetTransform("/teleop/target", self._RigidTransform(np.asarray(xyz, dtype=float)))
