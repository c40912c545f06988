"""Typed configuration for lcdp policies and training.

Three views of one definition: the dataclasses below, YAML files (`--config FILE`, sections
`policy:` and `train:`), and the JSON stored inside every checkpoint. Command-line flags override
YAML values, which override the preset, which overrides the dataclass defaults.

Every knob is defined once, as a dataclass field whose metadata (`knob(...)`, lcdp/settings.py) holds
its help text, its choices and whether `lcdp train` has a flag for it (policy/flags.py generates the
flags from these fields). YAML is read by the one loader (`lcdp.settings.load`: types from the fields,
an unknown key refused naming it and the file). Every dataclass validates itself in `validate()`.

The context cap: `MAX_CONTEXT` (92) is the longest context anywhere: training refuses more, and the
policy LeafSystem's ring buffer holds that many frames.

The horizon rule (the denoised chunk's length for P past actions) and the window offsets live in
window.py (`horizon_for`, `Window`); `PolicyConfig.window(m)` gives the window of m frames.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..settings import ConfigError, check_choices, knob, load, read_yaml
from .window import Past, Window

ARCHS = ("unet_film", "unet_xattn", "dit")
PRESETS = ("paper", "tiny")
OBS_TYPES = ("image", "state")
HISTORIES = ("fixed", "random_sprinkle", "progressive")
PREDICTION_TYPES = ("epsilon", "sample")
MAX_CONTEXT = 92  # THE context cap (the paper's longest): training refuses more; the LeafSystem's ring holds it


def _task_names() -> list[str]:
    from ..envs import TASKS  # names only: no scene is built

    return TASKS.names()


def parse_past(spec: str | int, context: int) -> int:
    """`full` -> T_o; `short:K` -> K (1 <= K <= T_o). Returns T_p^past (window.py's `Past`)."""
    try:
        return Past.parse(spec).horizon(context)
    except ValueError as err:
        raise ConfigError(str(err)) from None


# Preset values. Fields left None in PolicyConfig are filled from here.
PRESET_VALUES: dict[str, dict[str, Any]] = {
    "paper": {
        "resnet_width": 64,  # ResNet-18: 64/128/256/512 channels, ~11.2M per camera
        "down_dims": [256, 512, 1024],
        "kernel_size": 5,
        "n_groups": 8,
        "step_embed_dim": 128,
        "token_dim": 256,
        "attn_heads": 8,
        "dit_dim": 768,
        "dit_layers": 11,
        "dit_heads": 12,
    },
    "tiny": {
        "resnet_width": 8,
        "down_dims": [32, 64, 128],
        "kernel_size": 5,
        "n_groups": 8,
        "step_embed_dim": 32,
        "token_dim": 32,
        "attn_heads": 4,
        "dit_dim": 64,
        "dit_layers": 2,
        "dit_heads": 4,
    },
}


@dataclass
class PolicyConfig:
    """What the policy network is. Stored in every checkpoint."""

    arch: str = knob("unet_xattn", "denoiser: UNet + FiLM, UNet + cross-attention, or DiT", flag=True, choices=ARCHS)
    preset: str = knob("tiny", "paper: the paper's sizes; tiny: a few M parameters for CPU", flag=True,
                       choices=PRESETS)
    obs: str = knob("image", "image: cameras + proprio; state: privileged state + proprio", flag=True,
                    choices=OBS_TYPES)
    context: int = knob(2, f"observation context T_o (frames, at most {MAX_CONTEXT})", flag=True)
    past: str = knob("full", "past-action prediction: 'full' (T_o) or 'short:K'", flag=True)
    # The training schedule lives in TrainConfig; the policy only needs to know its legal range.
    min_context: int | None = knob(None, "shortest context c for variable history (default 1; fixed history: T_o)",
                                   flag=True)
    # observation encoder (image policies)
    resnet_width: int | None = knob(None, "ResNet-18 width (64 is the standard network; from the preset)")
    keypoints: int = knob(32, "spatial-softmax keypoints per camera (2 x keypoints features)")
    trunk_stride: int = knob(32, "ResNet-18 output stride: 32 (standard: 4x4 keypoint maps from a 112 crop) "
                                 "or 16 (the last stage does not downsample: 7x7 maps, same weights)")
    feature_dim: int = knob(64, "per-camera feature after the keypoint projection")
    state_aux: float = knob(0.0, "image policies trained end to end: weight of an auxiliary loss, the MSE of a linear "
                                 "head predicting each observed frame's normalised privileged state from its camera "
                                 "features (teaches the encoder the object's pose; training only, never used to act); "
                                 "0: off", flag=True)
    crop_shape: list[int] | None = knob(None, "[H, W] of the image crop; None: 7/8 of the image (128 -> 112)")
    # denoisers (None: from the preset)
    down_dims: list[int] | None = knob(None, "the UNets' three widths")
    kernel_size: int | None = knob(None, "the UNets' (odd) convolution kernel")
    n_groups: int | None = knob(None, "GroupNorm groups in the UNets")
    step_embed_dim: int | None = knob(None, "diffusion-step embedding width")
    token_dim: int | None = knob(None, "unet_xattn: width of the conditioning tokens")
    attn_heads: int | None = knob(None, "unet_xattn: attention heads")
    ff_mult: int = knob(4, "feed-forward width multiplier of the attention blocks")
    dit_dim: int | None = knob(None, "DiT: model width")
    dit_layers: int | None = knob(None, "DiT: transformer layers")
    dit_heads: int | None = knob(None, "DiT: attention heads")
    # diffusion
    num_train_timesteps: int = knob(100, "DDPM steps in training")
    num_inference_steps: int = knob(10, "DDIM steps at inference", flag=True)
    beta_schedule: str = knob("squaredcos_cap_v2", "the diffusers noise schedule")
    # The noise is Diffusion Policy's and the paper's target; the clean chunk ("sample") is learnt
    # faster by a small model on a short training budget.
    prediction_type: str = knob("epsilon", "denoiser target: epsilon (the paper's) or sample (the clean chunk)",
                                flag="prediction", choices=PREDICTION_TYPES)
    norm_min_half: float = knob(0.05, "normaliser floor on each dimension's half-range (policy.Normalizer); "
                                      "0: plain min-max")
    n_action_steps: int = knob(8, "actions executed per replan")

    def resolved(self, history: str | None = None) -> "PolicyConfig":
        """A copy with preset values and min_context filled in, validated. `history` is the training
        schedule, when known: fixed history trains at T_o only (min_context = context), a variable one
        defaults to c = 1; without it (a policy on its own) an unset min_context means T_o."""
        if self.preset not in PRESETS:
            raise ConfigError(f"preset {self.preset!r} is not one of {PRESETS}")
        values = dataclasses.asdict(self)
        for key, value in PRESET_VALUES[self.preset].items():
            if values.get(key) is None:
                values[key] = value
        if history == "fixed":
            values["min_context"] = values["context"]
        elif values["min_context"] is None:
            values["min_context"] = values["context"] if history is None else 1
        cfg = PolicyConfig(**values)
        cfg.validate()
        return cfg

    @property
    def past_setting(self) -> Past:
        """`past` parsed ("full" or "short:K" -> Past)."""
        try:
            return Past.parse(self.past)
        except ValueError as err:
            raise ConfigError(str(err)) from None

    @property
    def past_horizon(self) -> int:
        """T_p^past: the most past actions a chunk predicts."""
        return parse_past(self.past_setting, self.context)

    @property
    def max_horizon(self) -> int:
        """The longest chunk: that of the full context."""
        return self.window().chunk_length

    def window(self, m: int | None = None):
        """The `Window` (observation and action offsets, chunk length, action start) of context length m
        (default T_o): what the sampler loads, the policy denoises and the LeafSystem executes."""
        return Window.of(m or self.context, self.past_horizon)

    def validate(self) -> None:
        check_choices(self)
        if not isinstance(self.context, int) or self.context < 1:
            raise ConfigError(f"context must be an integer in 1..{MAX_CONTEXT}, got {self.context!r}")
        if self.context > MAX_CONTEXT:
            raise ConfigError(f"context {self.context} is longer than the {MAX_CONTEXT}-frame limit (MAX_CONTEXT: "
                              f"the policy system's ring buffer holds the last {MAX_CONTEXT} frames)")
        parse_past(self.past, self.context)
        if self.min_context is not None and not 1 <= self.min_context <= self.context:
            raise ConfigError(f"min_context must be in 1..context ({self.context}), got {self.min_context}")
        if self.down_dims is not None and (len(self.down_dims) != 3 or any(d < 1 for d in self.down_dims)):
            raise ConfigError(f"down_dims must be three positive widths, got {self.down_dims}")
        if self.n_groups and self.down_dims and any(d % self.n_groups for d in self.down_dims):
            raise ConfigError(f"every down_dim must divide by n_groups={self.n_groups}: {self.down_dims}")
        if self.kernel_size is not None and self.kernel_size % 2 == 0:
            raise ConfigError(f"kernel_size must be odd, got {self.kernel_size}")
        if self.dit_dim and self.dit_heads and self.dit_dim % self.dit_heads:
            raise ConfigError(f"dit_dim {self.dit_dim} must divide by dit_heads {self.dit_heads}")
        if self.down_dims and self.attn_heads and any(d % self.attn_heads for d in self.down_dims):
            raise ConfigError(f"every down_dim must divide by attn_heads={self.attn_heads}")
        if self.trunk_stride not in (16, 32):
            raise ConfigError(f"trunk_stride must be 16 or 32, got {self.trunk_stride}")
        if self.crop_shape is not None and (len(self.crop_shape) != 2 or min(self.crop_shape) < 8):
            raise ConfigError(f"crop_shape must be [H, W] with H, W >= 8, got {self.crop_shape}")
        if self.num_inference_steps < 1 or self.num_train_timesteps < self.num_inference_steps:
            raise ConfigError("need 1 <= num_inference_steps <= num_train_timesteps")
        if self.norm_min_half < 0:
            raise ConfigError(f"norm_min_half must be >= 0, got {self.norm_min_half}")
        if self.n_action_steps < 1:
            raise ConfigError("n_action_steps must be >= 1")
        if self.state_aux < 0:
            raise ConfigError(f"state_aux must be >= 0, got {self.state_aux}")
        if self.state_aux > 0 and self.obs != "image":
            raise ConfigError("state_aux is an auxiliary target for an image encoder; a state policy observes the "
                              "state already (set state_aux 0)")


@dataclass
class TrainConfig:
    """How a policy is trained. Stored in every checkpoint beside the PolicyConfig."""

    task: str | None = knob(None, "task name; must match the dataset's (optional with --data)", flag=True,
                            choices=_task_names)
    data: str | None = knob(None, "path of the lcdp dataset (zarr)", flag=True)
    steps: int = knob(1000, "optimizer steps", flag=True)
    batch_size: int = knob(64, "global batch size (split across DDP ranks)", flag=True)
    lr: float = knob(1e-4, "peak learning rate (after warm-up; cosine decay to 0)", flag=True)
    weight_decay: float = knob(1e-6, "AdamW weight decay", flag=True)
    betas: list[float] = knob([0.95, 0.999], "AdamW betas")
    warmup_steps: int = knob(500, "linear learning-rate warm-up steps", flag=True)
    grad_clip: float = knob(0.0, "gradient-norm clip; 0: off", flag=True)
    ema_power: float = knob(0.75, "EMA warm-up power")
    ema_max_decay: float = knob(0.9999, "EMA decay cap")
    history: str = knob("fixed", "variable-history schedule (Algorithm 1)", flag=True, choices=HISTORIES)
    sprinkle_p: float = knob(0.8, "random-sprinkle probability of T_o", flag=True)
    val_ratio: float = knob(0.1, "fraction of episodes held out for validation", flag=True)
    val_every: int = knob(500, "validate and checkpoint every K steps", flag=True)
    val_windows: int = knob(256, "windows for the validation (denoising) loss (at most; see --val-share)", flag=True)
    action_val_windows: int = knob(32, "windows sampled with DDIM for the action-matching error (at most; see "
                                       "--val-share)", flag=True)
    val_share: float = knob(0.1, "bound on the validation's cost: val_windows and action_val_windows are scaled down "
                                 "(never up; to at least 16 and 1) so that all validations of the run together cost "
                                 "at most this share of the training compute, counting a training window as 3 "
                                 "forward passes, a validation window as 1 and an action-matching window as "
                                 "num_inference_steps; 0: no bound", flag=True)
    keep_top: int = knob(5, "checkpoints kept for the best validation loss (and as many for action error)")
    keep_end: int = knob(3, "checkpoints kept at the end of the run, 5% of the run apart")
    log_every: int = knob(10, "write a metrics row every K steps", flag=True)
    seed: int = knob(0, "random seed (batches, crops, noise, split)", flag=True)
    device: str = knob("auto", "auto | cpu | cuda | cuda:N", flag=True)
    out: str | None = knob(None, "run directory (checkpoints, metrics, config)", flag=True)
    workers: int = knob(0, "background threads loading batches", flag=True)
    encoder_from: str | None = knob(None, "checkpoint whose observation encoder initialises this policy's", flag=True)
    freeze_encoder: bool = knob(False, "freeze that encoder (cached embeddings)", flag=True)
    embedding_cache: bool = knob(True, "with a frozen encoder, compute its embeddings once and cache them beside "
                                       "the dataset (instead of on the fly)", flag=True)
    resume: bool = knob(False, "continue the run in `out` from its latest checkpoint (set by --resume)")

    def validate(self) -> None:
        check_choices(self)
        for name in ("steps", "batch_size", "val_every", "log_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")
        if not 0.0 <= self.sprinkle_p <= 1.0:
            raise ConfigError(f"sprinkle_p must be in [0, 1], got {self.sprinkle_p}")
        if self.val_share < 0:
            raise ConfigError(f"val_share must be >= 0, got {self.val_share}")
        if not 0.0 <= self.val_ratio < 1.0:
            raise ConfigError(f"val_ratio must be in [0, 1), got {self.val_ratio}")
        if self.freeze_encoder and not self.encoder_from:
            raise ConfigError("--freeze-encoder needs --encoder-from CKPT (the encoder to freeze)")
        for name in ("workers", "warmup_steps", "keep_top", "keep_end"):
            if getattr(self, name) < 0:
                flag = f" (--{name.replace('_', '-')})" if name in ("workers", "warmup_steps") else ""
                raise ConfigError(f"{name}{flag} must be >= 0, got {getattr(self, name)}")


@dataclass
class RunConfig:
    """A training run: the policy and how it is trained. `write_yaml` writes what `lcdp train --config` reads."""

    policy: PolicyConfig = field(default_factory=PolicyConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def resolved(self) -> "RunConfig":
        """A validated copy, the policy resolved for this run's history schedule (see PolicyConfig.resolved)."""
        train = dataclasses.replace(self.train)
        train.validate()
        if train.freeze_encoder and self.policy.state_aux > 0:
            raise ConfigError("state_aux trains the image encoder, and --freeze-encoder freezes it: the auxiliary "
                              "loss would teach it nothing (set state_aux 0 on the frozen stage)")
        return RunConfig(policy=self.policy.resolved(train.history), train=train)

    def to_dict(self) -> dict:
        return {"policy": dataclasses.asdict(self.policy), "train": dataclasses.asdict(self.train)}

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> "RunConfig":
        unknown = set(d) - {"policy", "train"}
        if unknown:
            raise ConfigError(f"{source}: unknown section(s) {sorted(unknown)} (expected 'policy' and 'train')")
        return cls(
            policy=load(PolicyConfig, d.get("policy") or {}, f"{source}: policy"),
            train=load(TrainConfig, d.get("train") or {}, f"{source}: train"),
        )

    @classmethod
    def from_yaml(cls, path: str | Path) -> "RunConfig":
        return cls.from_dict(read_yaml(path), str(path))

    @classmethod
    def from_json(cls, path: str | Path) -> "RunConfig":
        """A run folder's config.json (what `write` wrote)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ConfigError(f"{path} is corrupt (not JSON: {err}); restore it from the run's config.yaml "
                              "(lcdp train --config), or train into another --out") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping with sections 'policy' and 'train'")
        return cls.from_dict(data, str(path))

    def write_yaml(self, path: str | Path) -> Path:
        """Write this config as one YAML file (sections policy: and train:), as `--config FILE` reads it."""
        import yaml

        from .. import durable

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        durable.write_text(path, yaml.safe_dump(self.to_dict(), sort_keys=False))
        return path

    def write(self, out_dir: Path) -> None:
        """OUT/config.yaml and OUT/config.json (a run directory's record of the config it used), each
        replaced whole."""
        from .. import durable

        self.write_yaml(Path(out_dir) / "config.yaml")
        durable.write_json(Path(out_dir) / "config.json", self.to_dict())

def policy_config_from_dict(d: dict, source: str = "checkpoint") -> PolicyConfig:
    """A stored policy config. Checkpoints written before the normaliser had a floor keep plain min-max."""
    return load(PolicyConfig, {"norm_min_half": 0.0, **d}, source)
