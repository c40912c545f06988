"""Shared fixtures (helpers they are built from: tests/helpers.py, imported as `lcdp.tests.helpers`)."""

import os

import pytest

# Rendering through EGL on the CPU uses one llvmpipe thread per core by default; keep tests frugal.
os.environ.setdefault("LP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def tiny_ckpt(tmp_path_factory):
    """An untrained grasp-return image checkpoint (unet_xattn, tiny preset, context 2), written once."""
    from lcdp.tests.helpers import tiny_checkpoint

    return tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "grasp_image", obs="image", context=2)


@pytest.fixture(scope="session")
def tiny_push_ckpt(tmp_path_factory):
    """An untrained push-return state checkpoint (unet_xattn, tiny preset, context 2), written once."""
    from lcdp.tests.helpers import tiny_checkpoint

    return tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "push_state", task="push-return", obs="state")


@pytest.fixture
def loopback_lcm_url():
    """A fresh loopback LCM URL (ttl=0) for one test."""
    from lcdp.tests.helpers import free_lcm_url

    return free_lcm_url()
