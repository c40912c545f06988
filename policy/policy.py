"""The policy class: normaliser + observation encoder + a pluggable denoiser + diffusers schedulers.

Per-frame embedding (what `encode_frame` returns, what the LeafSystem's ring buffer holds, and what
the denoisers condition on):

* `obs: image`  [camera features (feature_dim each, cameras in task order), normalised proprio]
                -> 2 x 64 + P numbers for the usual two cameras;
* `obs: state`  [normalised state, normalised proprio] (no learned encoder; S + P numbers).

The action chunk: P = min(m, T_p^past) past actions, the last of which is the action at the newest
observed frame, then the future; length `horizon_for(P)` (see window.py). `action_start(m)` is the
index of the action to execute first (P - 1); `n_action_steps` (8) of them are executed per replan.
All three come from `cfg.window(m)` (window.py), as the training sampler's and the LeafSystem's do.

Words: `task` here is the task metadata (a dict: `TaskSpec.to_meta()` as a dataset's attributes or a
checkpoint's config hold it; "task" inside it is the task's name); `schema` is its `ObsSchema`
(envs/spec.py: every observation key's shape, dtype and kind, and the action width), from which the
policy takes its cameras, image size and vector widths.
"""

from __future__ import annotations

import copy
from typing import Any, Mapping

import numpy as np
import torch
import torch.nn as nn
from diffusers import DDIMScheduler, DDPMScheduler

from ..envs.spec import IMAGE_SHAPE, ObsSchema
from .config import PolicyConfig
from .denoisers import DiT, build_denoiser
from .encoder import ImageEncoder, crop_tensor_center

LOWDIM = ("proprio", "state", "action")


class Normalizer(nn.Module):
    """Min-max to [-1, 1] per dimension, but no dimension is stretched by more than 1 / min_half.

    The floor matters for nearly constant dimensions, such as the tilt entries of a top-down gripper's
    rotation matrix (a few mrad of wobble in the demos): plain min-max would blow that wobble up to the
    full [-1, 1] range, so the denoiser would spend its capacity on noise and a closed loop that tilts
    a little more than the demos would feed it values far outside anything it was trained on.
    """

    def __init__(self, dims: Mapping[str, int], min_half: float = 0.0):
        super().__init__()
        self.min_half = float(min_half)
        self.keys = [k for k in LOWDIM if dims.get(k)]
        for k in self.keys:
            self.register_buffer(f"{k}_min", torch.zeros(dims[k]))
            self.register_buffer(f"{k}_max", torch.ones(dims[k]))

    def fit(self, stats: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        for k, (lo, hi) in stats.items():
            if k in self.keys:
                getattr(self, f"{k}_min").copy_(torch.as_tensor(lo, dtype=torch.float32))
                getattr(self, f"{k}_max").copy_(torch.as_tensor(hi, dtype=torch.float32))

    def _scale(self, k: str) -> tuple[torch.Tensor, torch.Tensor]:
        lo, hi = getattr(self, f"{k}_min"), getattr(self, f"{k}_max")
        rng = hi - lo
        flat = rng < 1e-6
        if self.min_half > 0:
            half = torch.clamp(rng / 2.0, min=self.min_half)
        else:
            half = torch.where(flat, torch.ones_like(rng), rng / 2.0)
        center = torch.where(flat, lo, (hi + lo) / 2.0)
        return center, half

    def normalize(self, k: str, x: torch.Tensor) -> torch.Tensor:
        center, half = self._scale(k)
        return (x - center) / half

    def unnormalize(self, k: str, x: torch.Tensor) -> torch.Tensor:
        center, half = self._scale(k)
        return x * half + center


def task_spec_from_attrs(attrs: Mapping[str, Any]) -> dict:
    """The part of a dataset's task metadata a policy needs (and stores in its checkpoint), with its
    observation schema (the stored one, or for a dataset written before schemas were stored, the one
    its dims, cameras and image shape give)."""
    for key in ("task", "dims"):
        if key not in attrs:
            raise ValueError(f"dataset attributes lack {key!r}; cannot tell the task's shapes")
    schema = ObsSchema.from_meta(attrs)
    return {
        "task": attrs["task"],
        "dims": {k: (int(v) if v is not None else None) for k, v in dict(attrs["dims"]).items()},
        "cameras": schema.cameras,
        "image_shape": list(schema.image_shape or attrs.get("image_shape", IMAGE_SHAPE)),
        "fps": attrs.get("fps", 10),
        "modes": list(attrs.get("modes", [])),
        "schema": schema.to_dict(),
    }


def registered_task_spec(name: str) -> dict:
    """The task metadata of a registered task, as a dataset of it would hold (for `--dry-run` and
    benchmarks without a dataset; this builds the task's scene once, without cameras)."""
    from ..envs import get_task

    return task_spec_from_attrs(get_task(name).spec.to_meta())


class DiffusionPolicy(nn.Module):
    """task: the task metadata (see the module docstring); its `schema` entry, when there, is the
    observation schema, else the one its dims, cameras and image shape give."""

    def __init__(self, cfg: PolicyConfig, task: Mapping[str, Any]):
        super().__init__()
        self.cfg = cfg.resolved()
        self.schema = ObsSchema.from_meta(task)
        self.task = {k: v for k, v in task.items() if k != "schema"}
        cfg = self.cfg
        self.action_dim = self.schema.action_dim
        self.proprio_dim = self.schema.dim("proprio")
        self.cameras = self.schema.cameras
        norm_dims = {"action": self.action_dim, "proprio": self.proprio_dim}
        if cfg.obs == "state":
            self.state_dim = self._state_dim("obs 'state'")
            norm_dims["state"] = self.state_dim
            self.encoder = None
            self.image_feature_dim = 0
            self.frame_dim = self.state_dim + self.proprio_dim
        else:
            self.encoder = ImageEncoder(self.cameras, cfg.resnet_width, cfg.keypoints, cfg.feature_dim,
                                        cfg.trunk_stride)
            self.image_feature_dim = self.encoder.out_dim
            self.frame_dim = self.image_feature_dim + self.proprio_dim
            h, w = self.schema.image_shape[:2]
            self.crop = tuple(cfg.crop_shape) if cfg.crop_shape else (round(h * 7 / 8), round(w * 7 / 8))
            if self.crop[0] > h or self.crop[1] > w:
                raise ValueError(f"crop {self.crop} is larger than the images {h}x{w}")
        self.state_head = None
        if cfg.state_aux > 0:
            self.state_dim = self._state_dim("state_aux")
            norm_dims["state"] = self.state_dim
            self.state_head = nn.Linear(self.image_feature_dim, self.state_dim)
        self.normalizer = Normalizer(norm_dims, cfg.norm_min_half)
        self.denoiser = build_denoiser(cfg, self.action_dim, self.frame_dim)
        sched = dict(num_train_timesteps=cfg.num_train_timesteps, beta_schedule=cfg.beta_schedule,
                     clip_sample=True, prediction_type=cfg.prediction_type)
        self.train_scheduler = DDPMScheduler(**sched, variance_type="fixed_small")
        self.sample_scheduler = DDIMScheduler(**sched, set_alpha_to_one=True, steps_offset=0)

    def _state_dim(self, needed_by: str) -> int:
        if "state" not in self.schema:
            raise ValueError(f"task {self.task['task']!r}: {needed_by} needs dims['state'] (pass --data)")
        return self.schema.dim("state")

    # ----------------------------------------------------------------- sizes
    def param_counts(self) -> dict[str, int]:
        enc = sum(p.numel() for p in self.encoder.parameters()) if self.encoder is not None else 0
        den = sum(p.numel() for p in self.denoiser.parameters())
        head = sum(p.numel() for p in self.state_head.parameters()) if self.state_head is not None else 0
        counts = {"encoder_params": enc, "denoiser_params": den, "total_params": enc + den + head}
        return {**counts, "state_head_params": head} if head else counts

    def action_start(self, m: int | None = None) -> int:
        """Index in the predicted chunk of the action for the newest observed frame."""
        return self.cfg.window(m).action_start

    def chunk_length(self, m: int | None = None) -> int:
        return self.cfg.window(m).chunk_length

    def executable(self, chunk: torch.Tensor, m: int | None = None, n: int | None = None) -> torch.Tensor:
        """The actions to execute now: n (default n_action_steps) from action_start(m)."""
        s = self.action_start(m)
        return chunk[..., s : s + (n or self.cfg.n_action_steps), :]

    # ----------------------------------------------------------------- frames
    def image_features(self, images: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Cropped uint8 images, N x h x w x 3 per camera -> N x image_feature_dim."""
        return self.encoder(images)

    def frame_embedding(self, obs: Mapping[str, torch.Tensor], image_emb: torch.Tensor | None = None) -> torch.Tensor:
        """Flat batch of frames (N leading) -> N x frame_dim. Images must already be cropped."""
        proprio = self.normalizer.normalize("proprio", obs["proprio"].to(torch.float32))
        if self.cfg.obs == "state":
            state = self.normalizer.normalize("state", obs["state"].to(torch.float32))
            return torch.cat([state, proprio], dim=-1)
        if image_emb is None:
            image_emb = self.image_features({k: obs[k] for k in self.schema.rgb_keys})
        return torch.cat([image_emb.to(proprio.dtype), proprio], dim=-1)

    def embed_windows(self, windows: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Windows of frames, B x m x ... per key (images already cropped, or `image_emb`: their cached
        features) -> the B x m x frame_dim embeddings, and the (B*m) x image_feature_dim image features
        (None for a state policy)."""
        b, m = windows["proprio"].shape[:2]
        flat = {k: windows[k].reshape(b * m, *windows[k].shape[2:]) for k in self.training_keys() if k in windows}
        image_emb = windows.get("image_emb")
        if image_emb is not None:
            image_emb = image_emb.reshape(b * m, -1)
        elif self.encoder is not None:
            image_emb = self.image_features({k: flat[k] for k in self.schema.rgb_keys})
        return self.frame_embedding(flat, image_emb).reshape(b, m, self.frame_dim), image_emb

    def obs_keys(self) -> list[str]:
        """The observation keys this policy reads per frame (of its schema): cameras and proprio, or state
        and proprio."""
        if self.cfg.obs == "state":
            return ["state", "proprio"]
        return self.schema.rgb_keys + ["proprio"]

    def check_fits(self, schema: ObsSchema, where: str) -> None:
        """Refuse a source of observations (`where`, e.g. a task's scene) whose schema differs from this
        policy's in a key it reads or in the action width, naming each difference."""
        wrong = [f"{k}: the policy reads {self.schema.describe(k)}, {where} gives {schema.describe(k)}"
                 for k in self.obs_keys() if schema.obs.get(k) != self.schema.obs.get(k)]
        if schema.action_dim != self.action_dim:
            wrong.append(f"action: the policy outputs ({self.action_dim},), {where} takes ({schema.action_dim},)")
        if wrong:
            raise ValueError(f"the policy of task {self.task.get('task')!r} does not fit {where}: {'; '.join(wrong)}")

    def training_keys(self) -> list[str]:
        """What a training window holds per frame: the observation, and the state the auxiliary head
        predicts (state_aux)."""
        return self.obs_keys() + (["state"] if self.state_head is not None else [])

    def _as_tensors(self, obs: Mapping[str, Any], lead: int) -> tuple[dict[str, torch.Tensor], tuple]:
        """Convert an observation mapping to tensors, folding `lead` leading dims into one."""
        device = self._device()
        out, shape = {}, None
        for k in self.obs_keys():
            if k not in obs:
                raise KeyError(f"observation lacks {k!r} (this policy needs {self.obs_keys()})")
            v = torch.as_tensor(np.asarray(obs[k]) if not isinstance(obs[k], torch.Tensor) else obs[k])
            is_img = self.schema.is_rgb(k)
            nd = 3 if is_img else 1
            if v.dim() < nd:
                raise ValueError(f"observation {k!r} has shape {tuple(v.shape)}")
            if not is_img and v.shape[-1] != self.schema.dim(k):
                raise ValueError(f"observation {k!r} has {v.shape[-1]} entries per frame, the policy's schema says "
                                 f"{self.schema.dim(k)}")
            this = tuple(v.shape[: v.dim() - nd])
            if shape is None:
                shape = this
            elif this != shape:
                raise ValueError(f"observation {k!r} has leading shape {this}, others {shape}")
            v = v.reshape(-1, *v.shape[v.dim() - nd :]).to(device)
            if is_img:
                v = crop_tensor_center(v, *self.crop)
            out[k] = v
        return out, shape

    def _device(self) -> torch.device:
        return next(self.denoiser.parameters()).device

    @torch.no_grad()
    def encode_frame(self, obs: Mapping[str, Any]) -> torch.Tensor:
        """Embed observation frame(s) as at evaluation (center crop).

        obs: `overhead_image`/`wrist_image` uint8 H x W x 3 and `proprio` (P,) for one frame, or any
        number of leading dims (e.g. N x H x W x 3 and N x P). Returns (..., frame_dim) float32.
        """
        flat, lead = self._as_tensors(obs, 0)
        emb = self.frame_embedding(flat)
        return emb.reshape(*lead, self.frame_dim)

    # ----------------------------------------------------------------- training
    def denoise(self, sample: torch.Tensor, timesteps: torch.Tensor, frames: torch.Tensor, past: int) -> torch.Tensor:
        if isinstance(self.denoiser, DiT):
            return self.denoiser(sample, timesteps, frames, past)
        return self.denoiser(sample, timesteps, frames)

    def losses(self, batch: Mapping[str, torch.Tensor], noise: torch.Tensor, timesteps: torch.Tensor) -> dict[str, torch.Tensor]:
        """The training losses of one batch: `diffusion` (the denoiser's MSE against its target, noise or
        the clean chunk), and with state_aux `state` (the auxiliary head's MSE on the normalised state).

        batch: `action` B x L x A (raw units), `past` (int P), and per frame B x m x ...: `proprio`
        plus either cropped images / `state`, or `image_emb` (B x m x image_feature_dim, cached).
        """
        frames, image_emb = self.embed_windows(batch)
        x0 = self.normalizer.normalize("action", batch["action"])
        noisy = self.train_scheduler.add_noise(x0, noise, timesteps)
        pred = self.denoise(noisy, timesteps, frames, int(batch["past"]))
        target = noise if self.cfg.prediction_type == "epsilon" else x0
        out = {"diffusion": torch.mean((pred - target) ** 2)}
        if self.state_head is not None:
            state = self.normalizer.normalize("state", batch["state"].flatten(0, 1).to(torch.float32))
            out["state"] = torch.mean((self.state_head(image_emb.to(torch.float32)) - state) ** 2)
        return out

    def compute_loss(self, batch: Mapping[str, torch.Tensor], noise: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
        """The training objective: the diffusion loss, plus state_aux times the auxiliary state loss."""
        parts = self.losses(batch, noise, timesteps)
        if "state" in parts:
            return parts["diffusion"] + self.cfg.state_aux * parts["state"]
        return parts["diffusion"]

    def forward(self, batch, noise, timesteps):  # DDP wraps forward: training loss
        return self.compute_loss(batch, noise, timesteps)

    # ----------------------------------------------------------------- sampling
    def _fit_context(self, frames: torch.Tensor) -> torch.Tensor:
        m = frames.shape[1]
        if m > self.cfg.context:
            return frames[:, -self.cfg.context :]
        if m < self.cfg.min_context:  # too short a history: padded as training pads episode starts
            rows = self.cfg.window(self.cfg.min_context).obs_rows(m - 1, 0, m - 1)
            frames = frames[:, torch.from_numpy(rows).to(frames.device)]
        return frames

    @torch.no_grad()
    def predict_from_embeddings(self, embeddings: torch.Tensor, *, generator: torch.Generator | None = None,
                                noise: torch.Tensor | None = None, num_inference_steps: int | None = None,
                                raw: bool = False) -> torch.Tensor:
        """DDIM-sample an action chunk from per-frame embeddings.

        embeddings: m x frame_dim (oldest first) or B x m x frame_dim. More than T_o frames: the last
        T_o are used; fewer than the policy's minimum context: the oldest is repeated (as at episode
        starts in training). noise: the initial sample, (B x) L x A with L = chunk_length(m);
        otherwise drawn from `generator`. Returns the chunk in action units, (B x) L x A (normalised
        if raw=True).
        """
        unbatched = embeddings.dim() == 2
        frames = embeddings[None] if unbatched else embeddings
        frames = self._fit_context(frames.to(self._device(), torch.float32))
        b, m = frames.shape[:2]
        window = self.cfg.window(m)
        shape = (b, window.chunk_length, self.action_dim)
        if noise is None:
            x = torch.randn(shape, generator=generator, device=generator.device if generator is not None else "cpu")
        else:
            x = noise[None] if noise.dim() == 2 else noise
            if tuple(x.shape) != shape:
                raise ValueError(f"noise has shape {tuple(x.shape)}, expected {shape}")
        x = x.to(self._device(), torch.float32)
        sched = self.sample_scheduler
        sched.set_timesteps(num_inference_steps or self.cfg.num_inference_steps)
        for t in sched.timesteps:
            eps = self.denoise(x, t.expand(b).to(x.device), frames, window.past)
            x = sched.step(eps, t, x).prev_sample
        out = x if raw else self.normalizer.unnormalize("action", x)
        return out[0] if unbatched else out

    @torch.no_grad()
    def predict_windows(self, windows: Mapping[str, torch.Tensor], *, generator: torch.Generator | None = None,
                        noise: torch.Tensor | None = None, num_inference_steps: int | None = None,
                        raw: bool = False) -> torch.Tensor:
        """Action chunks (B x L x A) of a batch of windows as `embed_windows` takes them (what training's
        validation and `predict_action` both call)."""
        frames, _ = self.embed_windows(windows)
        return self.predict_from_embeddings(frames, generator=generator, noise=noise,
                                            num_inference_steps=num_inference_steps, raw=raw)

    @torch.no_grad()
    def predict_action(self, obs_window: Mapping[str, Any], *, generator: torch.Generator | None = None,
                       noise: torch.Tensor | None = None, num_inference_steps: int | None = None) -> torch.Tensor:
        """Action chunk from an observation window: each key m x ... (oldest first) or B x m x ...

        Equivalent to encode_frame on every frame, then predict_from_embeddings.
        """
        flat, lead = self._as_tensors(obs_window, 0)
        batched = len(lead) == 2
        windows = {k: v.reshape(*(lead if batched else (1, *lead)), *v.shape[1:]) for k, v in flat.items()}
        if noise is not None and not batched and noise.dim() == 2:
            noise = noise[None]
        out = self.predict_windows(windows, generator=generator, noise=noise, num_inference_steps=num_inference_steps)
        return out[0] if not batched else out

    # ----------------------------------------------------------------- encoder freezing
    def freeze_encoder(self) -> None:
        if self.encoder is not None:
            for p in self.encoder.parameters():
                p.requires_grad_(False)


class EMA:
    """Exponential moving average of a model's weights (power-law warm-up, as in Diffusion Policy)."""

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999):
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.power, self.max_decay = power, max_decay
        self.updates = 0

    def decay(self) -> float:
        step = self.updates - 1
        if step <= 0:
            return 0.0
        return min(self.max_decay, 1.0 - (1.0 + step) ** -self.power)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = self.decay()
        src = dict(model.named_parameters())
        for name, p in self.model.named_parameters():
            q = src[name].detach()
            if not src[name].requires_grad:
                p.copy_(q)
            else:
                p.mul_(d).add_(q, alpha=1.0 - d)
        src_b = dict(model.named_buffers())
        for name, b in self.model.named_buffers():
            b.copy_(src_b[name])
