"""Training's validation: which fixed windows it draws, how many, and what it measures on them.

Every validation of a run uses the same windows (drawn once from the validation episodes, centre
crops) and the same noise, so its numbers compare across steps and across `--resume`. It reports
`val_loss` (the denoising loss, weighted by windows), `state_mse` (the auxiliary state head's error,
with state_aux) and `action_mse`: the chunk the policy samples for a window (`predict_windows`, the
prediction path `predict_action` uses too) against the demo's, in normalised units.
"""

from __future__ import annotations

import numpy as np
import torch

from .data import STREAM_VAL, diffusion_noise, step_rng, to_torch


def end_steps(total: int, keep_end: int) -> set[int]:
    """`keep_end` evenly spaced steps ending at `total`, spaced by 5% of the run."""
    d = max(1, total // 20)
    return {total - i * d for i in range(keep_end) if total - i * d > 0}


def validation_steps(tc) -> set[int]:
    """The steps a run validates at: every val_every, the last, and the end steps it keeps."""
    return set(range(tc.val_every, tc.steps + 1, tc.val_every)) | {tc.steps} | end_steps(tc.steps, tc.keep_end)


def validation_windows(tc, num_inference_steps: int, available: int) -> tuple[int, int]:
    """(loss windows, action-matching windows) per validation: the configured counts, scaled down so that
    the run's validations cost at most `val_share` of its training compute (TrainConfig.val_share), and
    no more windows than the validation episodes hold. A function of the config alone, so the same
    fixed windows are drawn on every validation and on `--resume`."""
    loss, action = min(tc.val_windows, max(1, available)), tc.action_val_windows
    cost = len(validation_steps(tc)) * (loss + action * num_inference_steps)
    budget = tc.val_share * 3 * tc.steps * tc.batch_size
    if tc.val_share > 0 and cost > budget:
        scale = budget / cost
        loss = min(loss, max(16, int(loss * scale)))
        action = min(action, max(1, int(action * scale)))
    return loss, min(action, loss)


def fixed_windows(src, cfg, n_windows: int) -> list[dict]:
    """The run's validation batches: `n_windows` full-context windows, centre-cropped, in batches of at
    most the training batch size."""
    rng = step_rng(cfg.train.seed, 0, STREAM_VAL)
    per_batch = max(1, min(cfg.train.batch_size, n_windows))
    return [src.draw(rng, min(per_batch, n_windows - i), cfg.policy.context, random_crop=False)
            for i in range(0, n_windows, per_batch)]


@torch.no_grad()
def validate(model, src, cfg, device, val_specs: list[dict], n_action: int | None = None) -> dict:
    """Denoising loss on fixed windows/noise, and DDIM action-matching MSE (normalised units)."""
    model.eval()
    losses, state_losses, weights = [], [], []
    for i, spec in enumerate(val_specs):
        batch = to_torch(src.load(spec), device)
        noise, t = diffusion_noise(cfg.train.seed, 10_000_000 + i, 0, tuple(batch["action"].shape),
                                   model.cfg.num_train_timesteps)
        parts = model.losses(batch, noise.to(device), t.to(device))
        losses.append(float(parts["diffusion"]))
        if "state" in parts:
            state_losses.append(float(parts["state"]))
        weights.append(len(spec["idx"]))
    out = {"val_loss": float(np.average(losses, weights=weights))}
    if state_losses:
        out["state_mse"] = float(np.average(state_losses, weights=weights))
    n_act = cfg.train.action_val_windows if n_action is None else n_action
    if n_act > 0:
        out["action_mse"] = action_error(model, src, cfg, device, val_specs, n_act)
    return out


def action_error(model, src, cfg, device, val_specs: list[dict], n_windows: int) -> float:
    """Mean squared error (normalised units) of the chunks the policy samples for the first `n_windows`
    validation windows against the demos' (each batch's sampler seeded by its index)."""
    errs, done = [], 0
    for i, spec in enumerate(val_specs):
        if done >= n_windows:
            break
        batch = to_torch(src.load(dict(spec, idx=spec["idx"][: n_windows - done])), device)
        pred = model.predict_windows(batch, generator=torch.Generator().manual_seed(cfg.train.seed + 7919 * i),
                                     raw=True)
        target = model.normalizer.normalize("action", batch["action"])
        b = len(batch["action"])
        errs.append(float(torch.mean((pred - target) ** 2)) * b)
        done += b
    return sum(errs) / max(1, done)
