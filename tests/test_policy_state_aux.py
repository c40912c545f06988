"""The auxiliary state target (`state_aux`): what it trains, what it teaches, where it is refused."""

import numpy as np
import pytest
import torch

from lcdp.datagen.dataset import Dataset
from lcdp.policy.checkpoint import load_policy
from lcdp.policy.config import ConfigError, PolicyConfig
from lcdp.policy.data import WindowSource, lowdim_stats, to_torch
from lcdp.policy.policy import DiffusionPolicy, task_spec_from_attrs
from lcdp.policy.synthetic import make_dataset
from lcdp.policy.train import train_from_argv

torch.set_num_threads(1)
CAMERAS = ("overhead_image", "wrist_image")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    # 64 px images, a 56 px crop and the stride-16 trunk: 4 x 4 keypoint maps, as the 112 px crop
    # of the real cameras gives the standard trunk (a 32 px image would leave the softmax one cell)
    return Dataset(make_dataset(tmp_path_factory.mktemp("aux") / "ds.zarr", n_episodes=4, length=30,
                                image_size=64, seed=1))


def _policy(ds, **kw):
    torch.manual_seed(0)
    cfg = PolicyConfig(context=1, crop_shape=[56, 56], trunk_stride=16, **kw)
    policy = DiffusionPolicy(cfg, task_spec_from_attrs(ds.attrs))
    policy.normalizer.fit(lowdim_stats(ds, list(range(ds.n_episodes)), policy.normalizer.keys))
    return policy


def _batch(src, seed, n, crop):
    return to_torch(src.load(src.draw(np.random.default_rng(seed), n, 1, crop)), "cpu")


def test_the_objective_adds_the_weighted_state_loss_whose_gradient_reaches_only_encoder_and_head(dataset):
    policy = _policy(dataset, state_aux=0.5)
    assert policy.training_keys() == [*CAMERAS, "proprio", "state"]
    src = WindowSource(dataset, [0, 1], policy.training_keys(), policy.cfg.past_horizon, policy.crop)
    batch = _batch(src, 0, 6, False)
    noise, t = torch.randn(batch["action"].shape), torch.randint(0, 100, (6,))
    parts = policy.losses(batch, noise, t)
    torch.testing.assert_close(policy.compute_loss(batch, noise, t), parts["diffusion"] + 0.5 * parts["state"])
    parts["state"].backward()
    assert all(p.grad is None for p in policy.denoiser.parameters())
    assert policy.state_head.weight.grad.abs().sum() > 0
    for cam in policy.encoder.nets.values():
        assert cam.trunk.stem[0].weight.grad.abs().sum() > 0
    assert policy.param_counts()["total_params"] == sum(p.numel() for p in policy.parameters())
    assert "state" not in _policy(dataset).losses(batch, noise, t)
    assert _policy(dataset).state_head is None


def test_the_state_loss_teaches_the_encoder_what_the_cameras_show(dataset):
    """The pusher (state dims 0-1) is drawn in both images: 40 steps of the auxiliary loss alone make
    the head read it off held-out frames far better than the mean does."""
    policy = _policy(dataset, state_aux=1.0)
    keys = policy.training_keys()
    train = WindowSource(dataset, [0, 1, 2], keys, policy.cfg.past_horizon, policy.crop)
    held_out = _batch(WindowSource(dataset, [3], keys, policy.cfg.past_horizon, policy.crop), 0, 32, False)

    def pusher_error():
        with torch.no_grad():
            features = policy.image_features({k: held_out[k][:, 0] for k in CAMERAS})
            target = policy.normalizer.normalize("state", held_out["state"][:, 0])[:, :2]
            return float(((policy.state_head(features)[:, :2] - target) ** 2).mean()), float(target.var(0).mean())

    before, variance = pusher_error()
    params = [*policy.encoder.parameters(), *policy.state_head.parameters()]
    opt = torch.optim.Adam(params, lr=1e-3)
    for step in range(40):
        batch = _batch(train, step, 16, True)
        loss = policy.losses(batch, torch.randn(batch["action"].shape), torch.randint(0, 100, (16,)))["state"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    after, _ = pusher_error()
    assert before > variance and after < 0.25 * variance, (before, after, variance)


def test_refused_where_it_would_teach_nothing(dataset):
    with pytest.raises(ConfigError, match="state policy observes the state"):
        PolicyConfig(obs="state", state_aux=1.0).resolved()
    with pytest.raises(ConfigError, match="state_aux must be >= 0"):
        PolicyConfig(state_aux=-1.0).resolved()
    with pytest.raises(ConfigError, match="freeze"):
        train_from_argv(["--data", str(dataset.path), "--out", "/nonexistent", "--state-aux", "1",
                         "--encoder-from", "/nonexistent", "--freeze-encoder"])


def test_an_encoder_trained_with_the_head_is_frozen_into_a_policy_without_it(dataset, tmp_path):
    common = ["--data", str(dataset.path), "--steps", "2", "--batch-size", "2", "--warmup-steps", "1",
              "--val-every", "2", "--val-windows", "2", "--action-val-windows", "1", "--num-inference-steps", "2"]
    small = ["--config", str(_crop_config(tmp_path))]
    summary = train_from_argv([*common, *small, "--out", str(tmp_path / "enc"), "--context", "2", "--state-aux", "1"])
    assert summary["state_mse"] > 0
    ckpt = tmp_path / "enc" / "checkpoints" / "latest"
    assert load_policy(ckpt).state_head is not None  # the checkpoint loads whole, as evaluation reads it
    header = (tmp_path / "enc" / "metrics.csv").read_text().splitlines()[0]
    assert "state_mse" in header.split(",")
    frozen = train_from_argv([*common, *small, "--out", str(tmp_path / "frozen"), "--context", "3",
                              "--encoder-from", str(ckpt), "--freeze-encoder"])
    assert "state_mse" not in frozen
    a, b = load_policy(ckpt), load_policy(tmp_path / "frozen" / "checkpoints" / "latest")
    assert b.state_head is None
    mine, theirs = a.encoder.state_dict(), b.encoder.state_dict()
    assert mine.keys() == theirs.keys()
    for name in mine:
        torch.testing.assert_close(mine[name], theirs[name], msg=name)


def _crop_config(tmp_path):
    path = tmp_path / "crop.yaml"
    path.write_text("policy: {crop_shape: [56, 56], trunk_stride: 16}\n")
    return path
