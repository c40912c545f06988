"""LCM channel names and defaults shared by `lcdp deploy` and `lcdp sim-robot`."""

from __future__ import annotations

# LCM's usual group on a port of lcdp's own (LCM's default 7667 is every other LCM program's bus).
# ttl=0 keeps what this machine *sends* on this machine; what it *receives* depends on the interface
# the group is joined on (the route for 239.255.76.67): see lcm_url.exposure_warning and README
# "Safety". On a robot network use the cell's URL (e.g. udpm://239.255.76.67:7670?ttl=1) on both
# the policy computer and the drivers.
LCDP_LCM_PORT = 7670
DEFAULT_LCM_URL = f"udpm://239.255.76.67:{LCDP_LCM_PORT}?ttl=0"

IIWA_COMMAND = "IIWA_COMMAND"
IIWA_STATUS = "IIWA_STATUS"
WSG_COMMAND = "SCHUNK_WSG_COMMAND"
WSG_STATUS = "SCHUNK_WSG_STATUS"
CAMERA_PREFIX = "DRAKE_RGBD_CAMERA_IMAGES_"  # + camera name (Drake's ApplyCameraConfig spelling)
# Privileged object pose, published only by `lcdp sim-robot` (a real cell has no such feed unless
# it has motion capture): brick position (3) and the first two columns of its rotation (6), as
# lcmt_scope. Used by `--policy expert` and by state policies, never by image policies.
BRICK_STATE = "LCDP_BRICK_STATE"
BRICK_STATE_DIM = 9


def camera_channel(name: str) -> str:
    return CAMERA_PREFIX + name
