"""LCM channel names and defaults shared by `lcdp deploy` and `lcdp sim-robot`."""

from __future__ import annotations

# Loopback only: ttl=0 keeps multicast packets on this machine. On a robot network use the
# cell's URL (e.g. udpm://239.255.76.67:7667?ttl=1) on both the policy computer and the drivers.
DEFAULT_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"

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
