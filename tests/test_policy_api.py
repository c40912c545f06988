"""Policy API for evaluation: predict_action == encode_frame + predict_from_embeddings for the same noise."""

import numpy as np
import pytest
import torch

from lcdp.policy.config import PolicyConfig
from lcdp.policy.policy import DiffusionPolicy
from lcdp.policy.synthetic import task_meta

torch.set_num_threads(1)


def _window(t, size=32, p=2, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "overhead_image": rng.integers(0, 255, (t, size, size, 3), dtype=np.uint8),
        "wrist_image": rng.integers(0, 255, (t, size, size, 3), dtype=np.uint8),
        "proprio": rng.normal(size=(t, p)).astype(np.float32),
    }


@pytest.mark.parametrize("arch", ["unet_film", "unet_xattn", "dit"])
def test_predict_action_matches_embeddings(arch):
    torch.manual_seed(0)
    policy = DiffusionPolicy(PolicyConfig(arch=arch, context=4, min_context=2), task_meta(image_size=32)).eval()
    win = _window(4)
    length = policy.chunk_length(4)
    assert length == 20
    noise = torch.randn(length, 2, generator=torch.Generator().manual_seed(3))
    a = policy.predict_action(win, noise=noise)
    # a caller that caches embeddings: encode each frame once, on its own
    emb = torch.stack([policy.encode_frame({k: v[i] for k, v in win.items()}) for i in range(4)])
    b = policy.predict_from_embeddings(emb, noise=noise)
    assert a.shape == (20, 2)
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    # the same through a generator
    c = policy.predict_action(win, generator=torch.Generator().manual_seed(5))
    d = policy.predict_from_embeddings(emb, generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(c, d, rtol=1e-4, atol=1e-5)
    assert not torch.allclose(a, c)
    # batched windows give the same as one at a time
    batch = {k: np.stack([v, v]) for k, v in win.items()}
    e = policy.predict_action(batch, noise=torch.stack([noise, noise]))
    torch.testing.assert_close(e[1], a, rtol=1e-5, atol=1e-5)
    # a shorter history (variable-history policy, m=2 >= min_context): shorter past, chunk 16
    short = policy.predict_from_embeddings(emb[-2:], generator=torch.Generator().manual_seed(1))
    assert short.shape == (16, 2)
    assert policy.executable(a).shape == (8, 2) and policy.action_start(4) == 3


def test_encode_frame_shapes_and_state_policy():
    policy = DiffusionPolicy(PolicyConfig(arch="unet_xattn", obs="state", context=2), task_meta()).eval()
    obs = {"state": np.zeros(5, np.float32), "proprio": np.zeros(2, np.float32)}
    assert policy.encode_frame(obs).shape == (7,)
    with pytest.raises(KeyError, match="state"):
        policy.encode_frame({"proprio": np.zeros(2, np.float32)})
    out = policy.predict_action({k: np.stack([v, v]) for k, v in obs.items()}, generator=torch.Generator().manual_seed(0))
    assert out.shape == (16, 2) and torch.isfinite(out).all()


def test_normaliser_does_not_blow_up_nearly_constant_dimensions():
    """A rotation entry that wobbles by 4 mrad in the demos must not span [-1, 1]: a closed loop that
    tilts by 2 cm/m more would otherwise hand the denoiser values around +-10."""
    from lcdp.policy.policy import Normalizer

    lo, hi = np.array([0.0, -1.0, 0.3]), np.array([0.5, -0.996, 0.3])  # position, tilt entry, constant
    plain, floored = Normalizer({"action": 3}), Normalizer({"action": 3}, min_half=0.05)
    for n in (plain, floored):
        n.fit({"action": (lo, hi)})
    tilted = torch.tensor([[0.5, -0.976, 0.3]])
    assert abs(float(plain.normalize("action", tilted)[0, 1])) > 5
    out = floored.normalize("action", tilted)[0]
    assert float(out[0]) == pytest.approx(1.0) and abs(float(out[1])) < 0.5 and float(out[2]) == 0.0
    back = floored.unnormalize("action", floored.normalize("action", tilted))
    torch.testing.assert_close(back, tilted.float())
