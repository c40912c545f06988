"""Checkpoints: a directory holding `model.safetensors` (inference weights = EMA, normaliser included)
and `config.json` (format tag, task metadata, observation schema, policy and train config, step,
metrics). No pickle anywhere. Checkpoints written before the schema was stored get it from their task
metadata (`ObsSchema.from_meta`).

The `latest` checkpoint also holds the full training state for `--resume`:
`train_state.safetensors` (raw weights, EMA weights, every AdamW moment, torch RNG states) and
`train_state.json` (step, EMA update count, optimizer hyper-parameters).

Every checkpoint directory is written as a whole (`lcdp.durable.replace_dir`: a new folder, synced,
swapped in by renames), so a kill during a save leaves the previous checkpoint or the new one and
never deletes the only resumable state; `durable.committed(path)` reads the one standing after a
kill, and the next save (or `--resume`) tidies up.

Run layout:
    OUT/config.yaml, OUT/config.json        the run config as used
    OUT/metrics.csv                         training / validation metrics
    OUT/checkpoints/index.json              every validated step, its metrics and why it is kept
    OUT/checkpoints/step_0001000/           kept checkpoints (top-k val loss, top-k action error, end)
    OUT/checkpoints/latest/                 the newest step, resumable
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Mapping

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from .. import durable
from ..envs.spec import ObsSchema
from .config import ConfigError, policy_config_from_dict

FORMAT = "lcdp-policy/1"
WEIGHTS = "model.safetensors"
CONFIG = "config.json"
STATE = "train_state.safetensors"
STATE_JSON = "train_state.json"
DIGESTS = "sha256"  # config.json: {file name: sha256 of its bytes}, checked whenever the file is loaded


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, not in lcdp's format, or does not fit what was asked for."""


def _state_for_save(sd: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous().clone() for k, v in sd.items()}


def _safetensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    durable.write_file(path, lambda tmp: save_file(tensors, str(tmp), metadata={"format": FORMAT}), staged=True)


def save_checkpoint(path: Path, policy, run_config: Mapping[str, Any], step: int,
                    metrics: Mapping[str, Any] | None = None, *, train_state: tuple | None = None) -> None:
    """Write checkpoint directory `path` as a whole: the weights of `policy` (usually the EMA copy) and
    its config and, with `train_state=(model, ema, optimizer)`, the state `--resume` continues from.
    A kill at any point leaves the old checkpoint or the new one, never a mix (`durable.replace_dir`)."""
    weights = _state_for_save(policy.state_dict())
    config = {
        "format": FORMAT,
        "task": policy.task,
        "schema": policy.schema.to_dict(),
        "policy": dataclasses.asdict(policy.cfg),
        "train": dict(run_config.get("train", {})),
        "step": int(step),
        "metrics": dict(metrics or {}),
        "param_counts": policy.param_counts(),
    }
    state = _train_state(*train_state, step) if train_state is not None else None
    for name, tensors in ((WEIGHTS, weights), (STATE, state[0] if state else {})):
        bad = _non_finite(tensors)
        if bad:
            raise CheckpointError(f"refusing to save step {step} to {path}: its {name} would hold NaN or Inf (in "
                                  f"{len(bad)} tensors, e.g. {bad[0]}; non-finite gradients at a finite loss); "
                                  "training stopped and the checkpoints saved before it are kept")

    def write(folder: Path) -> None:
        _safetensors(folder / WEIGHTS, weights)
        if state is not None:
            _safetensors(folder / STATE, state[0])
            durable.write_json(folder / STATE_JSON, state[1], staged=True)
        files = [WEIGHTS] + ([STATE] if state is not None else [])
        durable.write_json(folder / CONFIG, {**config, DIGESTS: {f: _sha256(folder / f) for f in files}},
                           staged=True)

    durable.replace_dir(Path(path), write)


def _train_state(model, ema, optimizer: torch.optim.Optimizer, step: int) -> tuple[dict, dict]:
    """The tensors (raw weights, EMA weights, AdamW moments, RNG states) and JSON of the resume state."""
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
    return _state_for_save(tensors), {"format": FORMAT, "step": int(step), "ema_updates": ema.updates,
                                      "param_groups": groups}


def _sha256(path: Path) -> str:
    """The file's sha256, read in blocks (a checkpoint's training state can be gigabytes)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _non_finite(tensors: Mapping[str, torch.Tensor], block: int = 1 << 20) -> list[str]:
    """The floating-point tensors holding NaN or Inf, checked a block at a time (no full-size temporaries)."""
    def finite(v: torch.Tensor) -> bool:
        flat = v.reshape(-1)
        return all(bool(torch.isfinite(flat[i:i + block]).all()) for i in range(0, flat.numel(), block))

    return [k for k, v in tensors.items() if v.is_floating_point() and not finite(v)]


def load_verified(d: Path, name: str) -> dict[str, torch.Tensor]:
    """The tensors of `d/name`, after checking the file against the digest its config.json records
    (checkpoints written before digests were recorded are loaded unchecked), and all finite. The file
    is hashed in blocks and then loaded by safetensors' memory map, so it is never held twice."""
    path = d / name
    try:
        recorded = (json.loads((d / CONFIG).read_text()).get(DIGESTS) or {}).get(name)
        actual = _sha256(path) if recorded is not None else None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, AttributeError) as err:
        raise CheckpointError(f"{path} cannot be read or its {CONFIG} is corrupt: {err}") from None
    if actual != recorded:
        raise CheckpointError(f"{path} is corrupt or does not match its config: its sha256 is not the digest "
                              f"{d / CONFIG} records ({recorded[:12]}...), so it was changed or damaged after it was "
                              "saved (or the config is another checkpoint's)")
    try:
        tensors = load_file(str(path))
    except (SafetensorError, ValueError, OSError) as err:
        raise CheckpointError(f"{path} is corrupt or not safetensors: {err}") from None
    bad = _non_finite(tensors)
    if bad:
        raise CheckpointError(f"{path} holds non-finite weights or state (NaN or Inf in {len(bad)} tensors, e.g. {bad[0]}): a "
                              "diverged training; use an earlier checkpoint")
    return tensors


def load_train_state(path: Path, model, ema, optimizer: torch.optim.Optimizer, device: torch.device) -> int:
    """Restore the training state save_checkpoint(..., train_state=...) wrote; returns the step to continue from."""
    path = Path(path)
    if not (path / STATE).is_file() or not (path / STATE_JSON).is_file():
        raise CheckpointError(f"{path} holds no resumable training state ({STATE} + {STATE_JSON})")
    tensors = load_verified(path, STATE)
    try:
        meta = json.loads((path / STATE_JSON).read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"training state in {path} is corrupt: {err}") from None
    try:
        model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model/")})
        ema.model.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("ema/")})
    except RuntimeError as err:
        first = str(err).strip().splitlines()[-1].strip()
        raise CheckpointError(f"the training state in {path} does not fit this policy ({first}); resume with the "
                              "run's own configuration, or train into another --out") from None
    ema.updates = int(meta["ema_updates"])
    state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("opt/"):
            _, pid, name = k.split("/", 2)
            state.setdefault(int(pid), {})[name] = v.to(device) if name != "step" else v
    try:
        optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    except (ValueError, KeyError) as err:
        raise CheckpointError(f"the optimizer state in {path} does not fit this policy's parameters ({err}); resume "
                              "with the run's own configuration, or train into another --out") from None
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
        path = durable.committed(path) or path  # a checkpoint a killed save was replacing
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
    latest = durable.committed(path / "checkpoints" / "latest")
    if latest is not None and not (path / WEIGHTS).exists():
        return latest  # a run directory: take its latest checkpoint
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


def checkpoint_digest(path: str | Path) -> str:
    """sha256 of a checkpoint's content: its weights file and the policy and task of its config (not
    its step or metrics), so a copy elsewhere has the same digest and a retrained one another."""
    d, meta = read_checkpoint_config(Path(path))
    digest = hashlib.sha256(json.dumps({"policy": meta.get("policy"), "task": meta.get("task")},
                                       sort_keys=True).encode())
    with open(d / WEIGHTS, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def load_state_dict_checked(d: Path) -> dict[str, torch.Tensor]:
    """The inference weights of checkpoint `d`, digest-checked and all finite."""
    return load_verified(d, WEIGHTS)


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
        policy = DiffusionPolicy(cfg, task_metadata(meta))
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


def task_metadata(meta: Mapping[str, Any]) -> dict:
    """A checkpoint's task metadata with its observation schema (when it stores one), as a policy takes it."""
    task = dict(meta.get("task") or {})
    return {**task, "schema": meta["schema"]} if meta.get("schema") is not None else task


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
    try:
        src_schema = ObsSchema.from_meta(task_metadata(meta))
    except ValueError as err:
        raise CheckpointError(f"--encoder-from {d}: {d / CONFIG} holds no usable observation schema: {err}") from None
    checks = {
        "cameras": (src_schema.cameras, policy.cameras),
        "image_shape": (list(src_schema.image_shape or []), list(policy.schema.image_shape)),
        "trunk_stride": (src_cfg.get("trunk_stride", 32), policy.cfg.trunk_stride),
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


def list_checkpoints(path: str | Path, errors: list[str] | None = None) -> list[Path]:
    """A checkpoint folder itself, or every checkpoint a training run saved (its `checkpoints/`, or a
    folder of checkpoints), by name; `latest` only when its step is not among the others'. Raises
    FileNotFoundError when there is none. A checkpoint that is not readable raises CheckpointError,
    or, when an `errors` list is given, is left out and its message appended to `errors`."""
    path = Path(path)
    if (path / WEIGHTS).exists():
        return [read_checkpoint_config(path)[0]]
    root = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    folders = sorted(p for p in root.iterdir() if (p / WEIGHTS).exists() and not durable.is_leftover(p)
                     and p.name != "latest") if root.is_dir() else []
    latest = durable.committed(root / "latest")
    steps: dict[Path, Any] = {}
    for p in folders + ([latest] if latest is not None and (latest / WEIGHTS).exists() else []):
        try:
            steps[p] = read_checkpoint_config(p)[1].get("step")
        except CheckpointError as err:
            if errors is None:
                raise
            errors.append(str(err))
    found = [p for p in folders if p in steps]
    if latest in steps and steps[latest] not in {steps[p] for p in found}:
        found.append(latest)
    if not found and not errors:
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
            try:
                self.entries = dict(json.loads(self.index_path.read_text()).get("entries", {}))
            except (json.JSONDecodeError, UnicodeDecodeError, AttributeError, TypeError, ValueError) as err:
                raise CheckpointError(f"{self.index_path} is corrupt ({type(err).__name__}: {err}); it lists the "
                                      "kept checkpoints: restore it, or train into another --out") from None

    @classmethod
    def resumed(cls, root: Path, keep_top: int, end_steps: set[int], step: int) -> "CheckpointKeeper":
        """The keeper of a run continuing at `step` (0: a new run): entries past it are dropped."""
        keeper = cls(root, keep_top, end_steps)
        keeper.forget_after(step)
        return keeper

    def forget_after(self, step: int) -> None:
        """Drop the entries of steps after `step` (a resumed run validates them again)."""
        self.entries = {n: e for n, e in self.entries.items() if e["step"] <= step}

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
            if not why:
                durable.delete_dir(self.root / other)
        self.root.mkdir(parents=True, exist_ok=True)
        durable.write_json(self.index_path, {"entries": self.entries})
        return reasons[n]

    def kept(self) -> list[str]:
        return sorted(n for n, e in self.entries.items() if e.get("kept_for") and (self.root / n).exists())
