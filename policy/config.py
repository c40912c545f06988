"""Typed configuration for lcdp policies and training.

Three views of one definition: the dataclasses below, YAML files (`--config FILE`, sections
`policy:` and `train:`), and the JSON stored inside every checkpoint. Command-line flags override
YAML values, which override the preset, which overrides the dataclass defaults.

Every dataclass validates itself in `validate()`; an unknown key in a YAML file is an error that
names the key.

Horizon rule (paper, appendix "Hyperparameters"; SPEC §5). The denoised chunk holds P past actions
(the last of which is the action taken at the current frame) followed by the future. Its length is
the smallest multiple of 4 that is >= P + 14:

    L(P) = 4 * ceil((P + 14) / 4)

which gives exactly the paper's table for full past prediction (P = T_o): T_o = 1, 2 -> 16; 5 -> 20;
10 -> 24; T_o a multiple of 4 -> T_o + 16. The future part is then 14..17 steps ("about 16"). With
short past prediction (`short:k`) or variable history, P = min(m, T_p^past) and the same rule applies
to P, so the chunk length may change from batch to batch (always a multiple of 4, which both UNets
need for their two down-samplings).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

ARCHS = ("unet_film", "unet_xattn", "dit")
PRESETS = ("paper", "tiny")
OBS_TYPES = ("image", "state")
HISTORIES = ("fixed", "random_sprinkle", "progressive")
PREDICTION_TYPES = ("epsilon", "sample")
MAX_CONTEXT = 128  # the paper goes to 92; leave head room

# Task dimensions for `lcdp train --dry-run` without a dataset. Training always reads the dims from
# the dataset's attributes (which come from the scene registry); this table only lets a dry run count
# parameters. grasp-return's privileged state size is not fixed here: state dry runs for it need --data.
TASK_DIMS: dict[str, dict[str, Any]] = {
    "push-t": {"proprio": 3, "action": 2, "state": 5},
    "push-return": {"proprio": 2, "action": 2, "state": 5},
    "grasp-return": {"proprio": 13, "action": 13, "state": None},
}
DEFAULT_CAMERAS = ("overhead", "wrist")
DEFAULT_IMAGE_SHAPE = (128, 128, 3)


class ConfigError(ValueError):
    """A configuration value (from YAML, the command line or a checkpoint) is invalid."""


def horizon_for(past: int) -> int:
    """Total denoised length for `past` past actions (see module docstring)."""
    if past < 1:
        raise ConfigError(f"past horizon must be >= 1, got {past}")
    return 4 * math.ceil((past + 14) / 4)


def parse_past(spec: str | int, context: int) -> int:
    """`full` -> T_o; `short:K` -> K (1 <= K <= T_o). Returns T_p^past."""
    if isinstance(spec, int):
        k = spec
    elif spec == "full":
        return context
    elif isinstance(spec, str) and spec.startswith("short:"):
        try:
            k = int(spec.split(":", 1)[1])
        except ValueError:
            raise ConfigError(f"--past {spec!r}: expected 'full' or 'short:K' with an integer K") from None
    else:
        raise ConfigError(f"--past {spec!r}: expected 'full' or 'short:K'")
    if not 1 <= k <= context:
        raise ConfigError(f"--past short:{k}: K must be between 1 and the context length {context}")
    return k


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

    arch: str = "unet_xattn"
    preset: str = "tiny"
    obs: str = "image"
    context: int = 2  # T_o
    past: str = "full"  # 'full' or 'short:K'
    # variable-history: the shortest context the policy is trained on (c in Algorithm 1). The
    # training schedule lives in TrainConfig; the policy only needs to know its legal range.
    min_context: int | None = None
    # observation encoder (image policies)
    resnet_width: int | None = None
    keypoints: int = 32  # spatial-softmax keypoints -> 2*keypoints features per camera
    feature_dim: int = 64  # per-camera feature after the keypoint projection
    crop_shape: list[int] | None = None  # None: 7/8 of the image (128 -> 112)
    # denoisers
    down_dims: list[int] | None = None
    kernel_size: int | None = None
    n_groups: int | None = None
    step_embed_dim: int | None = None
    token_dim: int | None = None  # unet_xattn: width of the conditioning tokens
    attn_heads: int | None = None
    ff_mult: int = 4
    dit_dim: int | None = None
    dit_layers: int | None = None
    dit_heads: int | None = None
    # diffusion
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    # what the denoiser predicts: the noise (Diffusion Policy's and the paper's choice) or the clean
    # chunk ("sample"), which a small model on a short training budget learns faster
    prediction_type: str = "epsilon"
    # normalisation: half-range floor (see policy.Normalizer); 0 is plain min-max
    norm_min_half: float = 0.05
    n_action_steps: int = 8

    def resolved(self) -> "PolicyConfig":
        """A copy with preset values filled in and everything validated."""
        if self.preset not in PRESETS:
            raise ConfigError(f"preset {self.preset!r} is not one of {PRESETS}")
        values = dataclasses.asdict(self)
        for key, value in PRESET_VALUES[self.preset].items():
            if values.get(key) is None:
                values[key] = value
        if values["min_context"] is None:
            values["min_context"] = values["context"]
        cfg = PolicyConfig(**values)
        cfg.validate()
        return cfg

    @property
    def past_horizon(self) -> int:
        return parse_past(self.past, self.context)

    @property
    def max_horizon(self) -> int:
        return horizon_for(self.past_horizon)

    def past_for(self, m: int) -> int:
        """T_p^past(m) = min(m, T_p^past)."""
        return min(m, self.past_horizon)

    def validate(self) -> None:
        if self.arch not in ARCHS:
            raise ConfigError(f"arch {self.arch!r} is not one of {ARCHS}")
        if self.obs not in OBS_TYPES:
            raise ConfigError(f"obs {self.obs!r} is not one of {OBS_TYPES}")
        if not isinstance(self.context, int) or not 1 <= self.context <= MAX_CONTEXT:
            raise ConfigError(f"context must be an integer in 1..{MAX_CONTEXT}, got {self.context!r}")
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
        if self.crop_shape is not None and (len(self.crop_shape) != 2 or min(self.crop_shape) < 8):
            raise ConfigError(f"crop_shape must be [H, W] with H, W >= 8, got {self.crop_shape}")
        if self.num_inference_steps < 1 or self.num_train_timesteps < self.num_inference_steps:
            raise ConfigError("need 1 <= num_inference_steps <= num_train_timesteps")
        if self.norm_min_half < 0:
            raise ConfigError(f"norm_min_half must be >= 0, got {self.norm_min_half}")
        if self.prediction_type not in PREDICTION_TYPES:
            raise ConfigError(f"prediction_type {self.prediction_type!r} is not one of {PREDICTION_TYPES}")
        if self.n_action_steps < 1:
            raise ConfigError("n_action_steps must be >= 1")


@dataclass
class TrainConfig:
    """How a policy is trained. Stored in every checkpoint beside the PolicyConfig."""

    task: str | None = None
    data: str | None = None
    steps: int = 1000
    batch_size: int = 64  # global batch; each of N DDP ranks gets batch_size // N
    lr: float = 1e-4
    weight_decay: float = 1e-6
    betas: list[float] = field(default_factory=lambda: [0.95, 0.999])
    warmup_steps: int = 500
    grad_clip: float = 0.0  # 0: off
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    history: str = "fixed"
    sprinkle_p: float = 0.8
    val_ratio: float = 0.1
    val_every: int = 500
    val_windows: int = 256  # windows for the validation (denoising) loss
    action_val_windows: int = 32  # windows sampled with DDIM for the action-matching error
    keep_top: int = 5
    keep_end: int = 3
    log_every: int = 10
    seed: int = 0
    device: str = "auto"
    out: str | None = None
    workers: int = 0  # background threads loading batches
    encoder_from: str | None = None
    freeze_encoder: bool = False
    embedding_cache: bool = True  # with a frozen encoder: precompute embeddings once, beside the data
    resume: bool = False

    def validate(self) -> None:
        if self.history not in HISTORIES:
            raise ConfigError(f"history {self.history!r} is not one of {HISTORIES}")
        for name in ("steps", "batch_size", "val_every", "log_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ConfigError(f"lr must be > 0, got {self.lr}")
        if not 0.0 <= self.sprinkle_p <= 1.0:
            raise ConfigError(f"sprinkle_p must be in [0, 1], got {self.sprinkle_p}")
        if not 0.0 <= self.val_ratio < 1.0:
            raise ConfigError(f"val_ratio must be in [0, 1), got {self.val_ratio}")
        if self.freeze_encoder and not self.encoder_from:
            raise ConfigError("--freeze-encoder needs --encoder-from CKPT (the encoder to freeze)")
        if self.workers < 0 or self.warmup_steps < 0 or self.keep_top < 0 or self.keep_end < 0:
            raise ConfigError("workers, warmup_steps, keep_top and keep_end must be >= 0")


@dataclass
class RunConfig:
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return {"policy": dataclasses.asdict(self.policy), "train": dataclasses.asdict(self.train)}

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> "RunConfig":
        unknown = set(d) - {"policy", "train"}
        if unknown:
            raise ConfigError(f"{source}: unknown section(s) {sorted(unknown)} (expected 'policy' and 'train')")
        return cls(
            policy=_build(PolicyConfig, d.get("policy") or {}, f"{source}: policy"),
            train=_build(TrainConfig, d.get("train") or {}, f"{source}: train"),
        )

    @classmethod
    def from_yaml(cls, path: str | Path) -> "RunConfig":
        import yaml

        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {path} does not exist")
        data = yaml.safe_load(path.read_text()) or {}
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping with sections 'policy' and 'train'")
        return cls.from_dict(data, str(path))

    def write(self, out_dir: Path) -> None:
        import yaml

        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.yaml").write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))
        (out_dir / "config.json").write_text(json.dumps(self.to_dict(), indent=2))


def _build(cls, values: dict, source: str):
    if not isinstance(values, dict):
        raise ConfigError(f"{source}: expected a mapping, got {type(values).__name__}")
    names = {f.name for f in fields(cls)}
    unknown = set(values) - names
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {sorted(unknown)}; known: {sorted(names)}")
    return cls(**values)


def policy_config_from_dict(d: dict, source: str = "checkpoint") -> PolicyConfig:
    """A stored policy config. Checkpoints written before the normaliser had a floor keep plain min-max."""
    return _build(PolicyConfig, {"norm_min_half": 0.0, **d}, source)
