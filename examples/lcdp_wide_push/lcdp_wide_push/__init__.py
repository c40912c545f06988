"""push-and-return with its three markers on one line (y = 0.05, the layout of lcdp's scene version 1)
and the spawn markers 0.25 m from the center.

Everything but the scenario is lcdp's push-return task: the same scene class, expert, monitor and
mirror. The scenario (push_return_wide.yaml, beside this file) is lcdp's push-and-return scenario
with its own markers model, wide_markers.sdf, found through the package.xml beside it
(`package://lcdp_wide_push/...`). The scene reads the spawn and center places from the markers'
boxes, and the expert and the task monitor read them from the scene, so nothing else changes.
"""

import dataclasses
from pathlib import Path

import lcdp.envs

PUSH_RETURN_WIDE = dataclasses.replace(
    lcdp.envs.TASKS["push-return"],
    name="push-return-wide",
    scenario=str(Path(__file__).with_name("push_return_wide.yaml")),
    description="push-and-return with the markers on one line, the spawn markers 0.25 m from the center",
)
