"""Checkpoints: a directory holding `model.safetensors` (inference weights = EMA, normaliser included)
and `config.json` (format tag, task spec, policy and train config, step, metrics). No pickle anywhere.

The `latest` checkpoint also holds the full training state for `--resume`:
`train_state.safetensors` (raw weights, EMA weights, every AdamW moment, torch RNG states) and
`train_state.json` (step, EMA update count, optimizer hyper-parameters).

Run layout:
    OUT/config.yaml, OUT/config.json        the run config as used
    OUT/metrics.csv                         training / validation metrics
    OUT/checkpoints/index.json              every validated step, its metrics and why it is kept
    OUT/checkpoints/step_0001000/           kept checkpoints (top-k val loss, top-k action error, end)
    OUT/checkpoints/latest/                 the newest step, resumable
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any, Mapping

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from .config import ConfigError, policy_config_from_dict

FORMAT = "lcdp-policy/1"
WEIGHTS = "model.safetensors"
CONFIG = "config.json"
STATE = "train_state.safetensors"
STATE_JSON = "train_state.json"


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, not in lcdp's format, or does not fit what was asked for."""


def _atomic_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def _state_for_save(sd: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous().clone() for k, v in sd.items()}


def save_checkpoint(path: Path, policy, run_config: Mapping[str, Any], step: int,
                    metrics: Mapping[str, Any] | None = None) -> None:
    """Write an inference checkpoint (weights of `policy`, usually the EMA copy) into directory `path`."""
    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    save_file(_state_for_save(policy.state_dict()), str(tmp / WEIGHTS), metadata={"format": FORMAT})
    _atomic_json(tmp / CONFIG, {
        "format": FORMAT,
        "task": policy.task,
        "policy": _asdict(policy.cfg),
        "train": dict(run_config.get("train", {})),
        "step": int(step),
        "metrics": dict(metrics or {}),
        "param_counts": policy.param_counts(),
    })
    if path.exists():
        shutil.rmtree(path)
    os.replace(tmp, path)


def _asdict(cfg) -> dict:
    import dataclasses

    return dataclasses.asdict(cfg)


def save_train_state(path: Path, model, ema, optimizer: torch.optim.Optimizer, step: int) -> None:
    """Add the resume state to checkpoint directory `path` (which save_checkpoint wrote)."""
    tensors: dict[str, torch.Tensor] = {}
    for k, v in model.state_dict().items():
        tensors[f"model/{k}"] = v
    for k, v in ema.model.state_dict().items():
        tensors[f"ema/{k}"] = v
    osd = optimizer.state_dict()
    for pid, st in osd["state"].items():
        for name, v in st.items():
            tensors[f"opt/{pid}/{name}"] = v if torch.is_tensor(v) else torch.tensor(v)
    tensors["rng/torch"] = torch.get_rng_state()
    if torch.cuda.is_available():
        for i, s in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng/cuda{i}"] = s
    groups = [{k: v for k, v in g.items() if k != "params"} | {"params": list(g["params"])} for g in osd["param_groups"]]
    save_file(_state_for_save(tensors), str(Path(path) / STATE), metadata={"format": FORMAT})
    _atomic_json(Path(path) / STATE_JSON, {"format": FORMAT, "step": int(step), "ema_updates": ema.updates,
                                          "param_groups": groups})


def load_train_state(path: Path, model, ema, optimizer: torch.optim.Optimizer, device: torch.device) -> int:
    """Restore what save_train_state wrote; returns the step to continue from."""
    path = Path(path)
    if not (path / STATE).is_file() or not (path / STATE_JSON).is_file():
        raise CheckpointError(f"{path} holds no resumable training state ({STATE} + {STATE_JSON})")
    try:
        tensors = load_file(str(path / STATE))
        meta = json.loads((path / STATE_JSON).read_text())
    except (SafetensorError, OSError, json.JSONDecodeError) as err:
        raise CheckpointError(f"training state in {path} is corrupt: {err}") from None
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model/")})
    ema.model.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("ema/")})
    ema.updates = int(meta["ema_updates"])
    state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("opt/"):
            _, pid, name = k.split("/", 2)
            state.setdefault(int(pid), {})[name] = v.to(device) if name != "step" else v
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    torch.set_rng_state(tensors["rng/torch"])
    if torch.cuda.is_available():
        states = [tensors[k] for k in sorted(t for t in tensors if t.startswith("rng/cuda"))]
        if states:
            torch.cuda.set_rng_state_all(states)
    return int(meta["step"])


# --------------------------------------------------------------------------- loading for inference
def _resolve_dir(path: Path) -> Path:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if path.is_file():
        if path.name in (WEIGHTS, CONFIG):
            return path.parent
        head = path.read_bytes()[:4]
        if head[:1] == b"\x80" or head[:2] == b"PK" or path.suffix in (".pt", ".pth", ".ckpt", ".pkl"):
            raise CheckpointError(
                f"{path} looks like a pickle / torch.save file; lcdp checkpoints are a directory with "
                f"{WEIGHTS} and {CONFIG} and are never unpickled"
            )
        raise CheckpointError(f"{path} is not an lcdp checkpoint (expected a directory with {WEIGHTS} and {CONFIG})")
    if (path / "checkpoints" / "latest").is_dir() and not (path / WEIGHTS).exists():
        return path / "checkpoints" / "latest"  # a run directory: take its latest checkpoint
    return path


def read_checkpoint_config(path: Path) -> tuple[Path, dict]:
    d = _resolve_dir(path)
    for name in (WEIGHTS, CONFIG):
        if not (d / name).is_file():
            raise CheckpointError(f"{d} is not an lcdp checkpoint: {name} is missing")
    try:
        meta = json.loads((d / CONFIG).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{d / CONFIG} is corrupt (not JSON: {err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{d / CONFIG} is not an lcdp policy config (format {meta.get('format') if isinstance(meta, dict) else None!r}, expected {FORMAT!r})")
    return d, meta


def load_state_dict_checked(d: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(d / WEIGHTS))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"{d / WEIGHTS} is corrupt or not safetensors: {err}") from None


def load_policy(ckpt_path: str | Path, *, device: str | torch.device = "cpu", expect_task: str | None = None,
                expect_arch: str | None = None, expect_obs: str | None = None):
    """Load a checkpoint (directory, its config.json / model.safetensors, or a run directory -> latest)
    as a DiffusionPolicy in eval mode with its EMA weights. Raises CheckpointError with a clear message
    when the files are not an lcdp checkpoint, are corrupt, or hold another task / arch / obs type."""
    from .policy import DiffusionPolicy

    d, meta = read_checkpoint_config(Path(ckpt_path))
    task, pcfg = meta.get("task") or {}, meta.get("policy") or {}
    for what, expected, got in (("task", expect_task, task.get("task")), ("arch", expect_arch, pcfg.get("arch")),
                                ("obs", expect_obs, pcfg.get("obs"))):
        if expected is not None and expected != got:
            raise CheckpointError(f"checkpoint {d} is a {what} {got!r} policy, but {what} {expected!r} was asked for")
    try:
        cfg = policy_config_from_dict(pcfg, f"{d / CONFIG}: policy")
        policy = DiffusionPolicy(cfg, task)
    except (ConfigError, KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{d / CONFIG} does not describe a buildable policy: {err}") from None
    sd = load_state_dict_checked(d)
    missing, unexpected = _key_diff(policy.state_dict(), sd)
    if missing or unexpected:
        raise CheckpointError(
            f"{d / WEIGHTS} does not match its config ({cfg.arch}, {cfg.preset}, context {cfg.context}): "
            f"{len(missing)} missing tensors (e.g. {missing[:3]}), {len(unexpected)} unexpected (e.g. {unexpected[:3]})"
        )
    try:
        policy.load_state_dict(sd)
    except RuntimeError as err:
        raise CheckpointError(f"{d / WEIGHTS} has tensors of the wrong shape for its config: {err}") from None
    policy.checkpoint_meta = meta
    return policy.to(device).eval()


def _key_diff(expected: Mapping[str, Any], got: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    return sorted(set(expected) - set(got)), sorted(set(got) - set(expected))


def load_encoder_from(policy, ckpt_path: str | Path) -> dict:
    """Copy the observation encoder of another checkpoint into `policy` (after checking it fits)."""
    d, meta = read_checkpoint_config(Path(ckpt_path))
    src_cfg, src_task = meta.get("policy", {}), meta.get("task", {})
    if policy.encoder is None:
        raise CheckpointError("--encoder-from needs an image policy (obs: image); state policies have no encoder")
    if src_cfg.get("obs") != "image":
        raise CheckpointError(f"--encoder-from {d}: that checkpoint is an obs {src_cfg.get('obs')!r} policy without an image encoder")
    checks = {
        "cameras": (list(src_task.get("cameras", [])), policy.cameras),
        "image_shape": (list(src_task.get("image_shape", [])), list(policy.task["image_shape"])),
    }
    for name, (a, b) in checks.items():
        if a != b:
            raise CheckpointError(f"--encoder-from {d}: its {name} {a} differ from this run's {b}")
    if src_task.get("task") != policy.task["task"]:
        raise CheckpointError(f"--encoder-from {d}: it was trained on task {src_task.get('task')!r}, this run is {policy.task['task']!r}")
    sd = load_state_dict_checked(d)
    enc = {k[len("encoder."):]: v for k, v in sd.items() if k.startswith("encoder.")}
    missing, unexpected = _key_diff(policy.encoder.state_dict(), enc)
    if missing or unexpected:
        raise CheckpointError(f"--encoder-from {d}: its encoder does not fit this policy's (preset/width differ): "
                              f"missing {missing[:3]}, unexpected {unexpected[:3]}")
    try:
        policy.encoder.load_state_dict(enc)
    except RuntimeError as err:
        raise CheckpointError(f"--encoder-from {d}: encoder tensor shapes differ: {err}") from None
    return meta


def list_checkpoints(path: str | Path) -> list[Path]:
    """A checkpoint folder itself, or every checkpoint a training run saved (its `checkpoints/`, or a
    folder of checkpoints), by name; `latest` only when its step is not among the others'. Raises
    FileNotFoundError when there is none, CheckpointError when one of them is not a readable checkpoint."""
    path = Path(path)
    if (path / WEIGHTS).exists():
        return [read_checkpoint_config(path)[0]]
    root = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    folders = sorted(p for p in root.iterdir() if (p / WEIGHTS).exists()) if root.is_dir() else []
    steps = {p.name: read_checkpoint_config(p)[1].get("step") for p in folders}
    found = [p for p in folders if p.name != "latest"]
    if "latest" in steps and steps["latest"] not in {steps[p.name] for p in found}:
        found.append(root / "latest")
    if not found:
        raise FileNotFoundError(f"no checkpoint (a folder with {WEIGHTS} and {CONFIG}) at {path}")
    return found


# --------------------------------------------------------------------------- which checkpoints to keep
class CheckpointKeeper:
    """Keeps top-k by validation loss, top-k by action-matching error, the `end_steps`, and latest."""

    def __init__(self, root: Path, keep_top: int, end_steps: set[int]):
        self.root = Path(root)
        self.keep_top = keep_top
        self.end_steps = set(end_steps)
        self.index_path = self.root / "index.json"
        self.entries: dict[str, dict] = {}
        if self.index_path.is_file():
            self.entries = json.loads(self.index_path.read_text()).get("entries", {})

    @staticmethod
    def name(step: int) -> str:
        return f"step_{step:07d}"

    def _reasons(self) -> dict[str, list[str]]:
        reasons: dict[str, list[str]] = {n: [] for n in self.entries}
        for metric, tag in (("val_loss", "top_val_loss"), ("action_mse", "top_action_mse")):
            scored = [(e[metric], e["step"], n) for n, e in self.entries.items() if e.get(metric) is not None]
            for _, _, n in sorted(scored)[: self.keep_top]:
                reasons[n].append(tag)
        for n, e in self.entries.items():
            if e["step"] in self.end_steps:
                reasons[n].append("end")
        return reasons

    def consider(self, step: int, metrics: Mapping[str, Any], save) -> list[str]:
        """Record a validated step; call save(path) if it is kept; drop checkpoints no longer kept."""
        n = self.name(step)
        self.entries[n] = {"step": step, **{k: metrics.get(k) for k in ("val_loss", "action_mse")}}
        reasons = self._reasons()
        if reasons[n]:
            save(self.root / n)
        for other, why in reasons.items():
            self.entries[other]["kept_for"] = why
            if not why and (self.root / other).exists():
                shutil.rmtree(self.root / other)
        self.root.mkdir(parents=True, exist_ok=True)
        _atomic_json(self.index_path, {"entries": self.entries})
        return reasons[n]

    def kept(self) -> list[str]:
        return sorted(n for n, e in self.entries.items() if e.get("kept_for") and (self.root / n).exists())
