"""Frozen encoder: cached per-frame embeddings give the same loss as computing them on the fly."""

import csv

import numpy as np
import pytest
import torch

from lcdp.datagen.dataset import Dataset
from lcdp.policy.checkpoint import load_encoder_from
from lcdp.policy.config import PolicyConfig
from lcdp.policy.data import WindowSource, cache_path, encoder_hash, load_or_build_cache, lowdim_stats, to_torch
from lcdp.policy.policy import DiffusionPolicy, task_spec_from_attrs
from lcdp.policy.synthetic import make_dataset
from lcdp.policy.train import train_from_argv

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("cache")
    ds_path = make_dataset(root / "ds.zarr", n_episodes=3, length=20, image_size=32)
    src = root / "short"
    train_from_argv(["--data", str(ds_path), "--out", str(src), "--arch", "unet_xattn", "--context", "2",
                     "--steps", "2", "--batch-size", "2", "--warmup-steps", "1", "--val-every", "2",
                     "--val-windows", "2", "--action-val-windows", "1", "--num-inference-steps", "2"])
    return ds_path, src / "checkpoints" / "latest"


def test_cached_loss_equals_on_the_fly(setup):
    ds_path, ckpt = setup
    ds = Dataset(ds_path)
    torch.manual_seed(0)
    policy = DiffusionPolicy(PolicyConfig(arch="dit", context=6), task_spec_from_attrs(ds.attrs))
    eps = list(range(ds.n_episodes))
    policy.normalizer.fit(lowdim_stats(ds, eps, policy.normalizer.keys))
    load_encoder_from(policy, ckpt)
    policy.freeze_encoder()
    assert not any(p.requires_grad for p in policy.encoder.parameters())
    logs = []
    emb, path = load_or_build_cache(policy, ds, torch.device("cpu"), log=logs.append)
    assert path == cache_path(ds_path, encoder_hash(policy)) and path.is_file()
    assert path.parent.parent == ds_path.parent and emb.shape == (ds.n_frames, 128)
    emb2, _ = load_or_build_cache(policy, ds, torch.device("cpu"), log=logs.append)
    assert "using" in logs[-1] and np.array_equal(emb, emb2)
    live = WindowSource(ds, eps, policy.obs_keys(), policy.cfg.past_horizon, policy.crop)
    cached = WindowSource(ds, eps, policy.obs_keys(), policy.cfg.past_horizon, policy.crop, image_emb=emb)
    spec = live.draw(np.random.default_rng(3), 5, 6, random_crop=False)
    b_live, b_cache = to_torch(live.load(spec), "cpu"), to_torch(cached.load(spec), "cpu")
    assert "overhead_image" in b_live and "image_emb" in b_cache and "overhead_image" not in b_cache
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(b_live["action"].shape, generator=g)
    t = torch.randint(0, 100, (5,), generator=g)
    l1 = policy.compute_loss(b_live, noise, t)
    l2 = policy.compute_loss(b_cache, noise, t)
    torch.testing.assert_close(l1, l2, rtol=1e-5, atol=1e-6)


def test_frozen_training_cache_vs_live(setup, tmp_path):
    ds_path, ckpt = setup
    common = ["--data", str(ds_path), "--arch", "unet_xattn", "--context", "4", "--steps", "3", "--batch-size", "3",
              "--warmup-steps", "1", "--log-every", "1", "--val-every", "3", "--val-windows", "3",
              "--action-val-windows", "1", "--num-inference-steps", "2", "--encoder-from", str(ckpt), "--freeze-encoder"]
    train_from_argv(common + ["--out", str(tmp_path / "cached")])
    train_from_argv(common + ["--out", str(tmp_path / "live"), "--no-embedding-cache"])

    def losses(run):
        return [float(r["loss"]) for r in csv.DictReader(open(tmp_path / run / "metrics.csv")) if r["loss"]]

    a, b = losses("cached"), losses("live")
    assert len(a) == 3
    np.testing.assert_allclose(a, b, rtol=1e-4)


def test_runs_that_need_one_cache_at_once_encode_it_once(setup, monkeypatch):
    import threading
    import time

    import lcdp.policy.data as data

    ds_path, ckpt = setup
    ds = Dataset(ds_path)
    policy = DiffusionPolicy(PolicyConfig(context=2), task_spec_from_attrs(ds.attrs))
    load_encoder_from(policy, ckpt)
    policy.freeze_encoder()
    cache_path(ds_path, encoder_hash(policy)).unlink(missing_ok=True)
    encode = data.compute_image_embeddings

    def slow(*args, **kwargs):  # long enough for the second run to ask while the first is encoding
        time.sleep(0.5)
        return encode(*args, **kwargs)

    monkeypatch.setattr(data, "compute_image_embeddings", slow)
    logs, results = [], []
    runs = [threading.Thread(target=lambda: results.append(load_or_build_cache(policy, ds, "cpu", log=logs.append)[0]))
            for _ in range(2)]
    for run in runs:
        run.start()
    for run in runs:
        run.join()
    assert sum("encoding" in line for line in logs) == 1 and sum("using" in line for line in logs) == 1, logs
    assert np.array_equal(results[0], results[1])


def test_resident_images_give_the_windows_the_zarr_arrays_give(setup):
    from lcdp.policy.data import resident_images

    ds = Dataset(setup[0])
    keys = ["overhead_image", "wrist_image"]
    held = resident_images(ds, keys)
    assert all(isinstance(held[k], np.ndarray) for k in keys)
    assert not any(isinstance(a, np.ndarray) for a in resident_images(ds, keys, limit=1000).values())  # too big
    obs = keys + ["proprio"]
    spec = WindowSource(ds, [0, 1, 2], obs, 4, (28, 28)).draw(np.random.default_rng(1), 6, 4, random_crop=True)
    a = WindowSource(ds, [0, 1, 2], obs, 4, (28, 28)).load(spec)
    b = WindowSource(ds, [0, 1, 2], obs, 4, (28, 28), images=held).load(spec)
    assert all(np.array_equal(a[k], b[k]) for k in obs + ["action"])
