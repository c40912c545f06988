"""A tiny model overfits a handful of windows: its DDIM samples reproduce the training actions.

Uses the synthetic dataset (smooth trajectories, action = next proprio); point LCDP_TEST_DATASET at a
real generated dataset to run the same check on it.
"""

import os

import numpy as np
import pytest
import torch

from lcdp.datagen.dataset import Dataset
from lcdp.policy.config import PolicyConfig
from lcdp.policy.data import WindowSource, lowdim_stats, to_torch
from lcdp.policy.policy import DiffusionPolicy, task_spec_from_attrs
from lcdp.policy.synthetic import make_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    real = os.environ.get("LCDP_TEST_DATASET")
    if real:
        return Dataset(real)
    return Dataset(make_dataset(tmp_path_factory.mktemp("ovf") / "ds.zarr", n_episodes=2, length=30, image_size=64))


def _sample_mse(policy, batch, seed=0):
    policy.eval()
    b, m = batch["proprio"].shape[:2]
    flat = {k: v.reshape(b * m, *v.shape[2:]) for k, v in batch.items() if k in ("proprio", "overhead_image", "wrist_image", "state")}
    with torch.no_grad():
        frames = policy.frame_embedding(flat).reshape(b, m, -1)
        pred = policy.predict_from_embeddings(frames, generator=torch.Generator().manual_seed(seed), raw=True)
        target = policy.normalizer.normalize("action", batch["action"])
    return float(torch.mean((pred - target) ** 2))


CASES = [("dit", "state", 300, "epsilon"), ("unet_film", "state", 250, "epsilon"),
         ("unet_xattn", "state", 250, "sample")]
if os.environ.get("LCDP_SLOW_TESTS"):  # image policies need more steps to learn their encoder
    CASES += [("dit", "image", 1500, "epsilon")]


@pytest.mark.parametrize("arch,obs,steps,prediction", CASES)
def test_tiny_model_overfits_a_few_windows(dataset, arch, obs, steps, prediction):
    torch.manual_seed(0)
    policy = DiffusionPolicy(PolicyConfig(arch=arch, obs=obs, context=2, prediction_type=prediction),
                             task_spec_from_attrs(dataset.attrs))
    eps = list(range(dataset.n_episodes))
    policy.normalizer.fit(lowdim_stats(dataset, eps, policy.normalizer.keys))
    src = WindowSource(dataset, eps, policy.obs_keys(), policy.cfg.past_horizon, getattr(policy, "crop", None))
    spec = src.draw(np.random.default_rng(0), 4, 2, random_crop=False)
    batch = to_torch(src.load(spec), torch.device("cpu"))
    untrained = _sample_mse(policy, batch)
    # the 4 windows repeated, so each step sees several noise levels per window
    big = {k: (v.repeat(8, *([1] * (v.dim() - 1))) if torch.is_tensor(v) else v) for k, v in batch.items()}
    lr = 2e-3
    opt = torch.optim.AdamW(policy.parameters(), lr=lr, weight_decay=0.0)
    g = torch.Generator().manual_seed(1)
    for step in range(steps):
        policy.train()
        for group in opt.param_groups:
            group["lr"] = lr * 0.5 * (1 + np.cos(np.pi * step / steps))
        noise = torch.randn(big["action"].shape, generator=g)
        t = torch.randint(0, 100, (len(noise),), generator=g)
        loss = policy.compute_loss(big, noise, t)
        opt.zero_grad()
        loss.backward()
        opt.step()
    trained = _sample_mse(policy, batch)
    assert trained < 0.15 * untrained, (untrained, trained)
