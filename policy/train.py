"""`lcdp train`: train a diffusion policy on an lcdp dataset.

One plain loop (nanoGPT style, `train`): per step the learning rate, a batch (`BatchLoader`: the
step's context length m, its windows and crops), one AdamW step and the EMA update (`train_step`),
a metrics row (`Progress`), and every `--val-every` steps validation (validation.py) and the
checkpoints (`validate_and_keep`). What the loop needs is built before it: the ranks
(`start_ranks`), the dataset (`open_dataset`), the policy (`build_policy`), the window sources
(`window_sources`) and the optimiser state (`Optimisation`). Runs the same under `torchrun` (DistributedDataParallel; NCCL on GPUs, gloo on CPU): every rank draws its own part
of the global batch from its own random stream, all ranks share m; rank 0 validates and writes.

Config precedence: dataclass defaults < preset < `--config FILE` (YAML, sections `policy:`/`train:`)
< command-line flags (generated from the config fields: policy/flags.py). The config actually used is written to OUT/config.yaml and OUT/config.json.

`--dry-run` builds the model on the meta device (no memory, no dataset needed: the task's observation
schema comes from `--data` when given, else from the task registry, `lcdp.envs.get_task(TASK).spec`) and
prints one JSON line
`{"encoder_params", "denoiser_params", "total_params"}`.

State policies (`--obs state`) condition on [state, proprio] per frame. An image policy with
`--state-aux W` also learns to predict each frame's state from its camera features (loss weight W;
the validation reports that head's error as `state_mse`; `val_loss` stays the diffusion loss alone,
while the training rows' `loss` is the objective optimised: diffusion + W x state).
With `--freeze-encoder`, images are center-cropped (no random crop), so embeddings can be cached: the
cache lives beside the dataset (DATASET.lcdp-emb/<encoder hash>.safetensors) and training reads it
instead of images (`--no-embedding-cache` computes the same frozen embeddings on the fly).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from .. import durable
from .checkpoint import CheckpointError
from .config import ConfigError, RunConfig
from .flags import add_arguments, build_config
from .resume import check_resume, run_state, tidy
from .train_log import MetricsLog
from .validation import end_steps, fixed_windows, validate, validation_windows

__all__ = ["add_arguments", "build_config", "dry_run", "run", "train", "train_from_argv", "MetricsLog",
           "validation_windows"]


def dry_run(cfg: RunConfig) -> dict:
    from .policy import DiffusionPolicy

    if cfg.train.data:
        from ..datagen.dataset import Dataset
        from .policy import task_spec_from_attrs

        task = task_spec_from_attrs(Dataset(cfg.train.data).attrs)
    elif cfg.train.task:
        from .policy import registered_task_spec

        task = registered_task_spec(cfg.train.task)
    else:
        raise ConfigError("--dry-run needs --task (dims from the task registry) or --data")
    with torch.device("meta"):
        policy = DiffusionPolicy(cfg.policy, task)
    return policy.param_counts()


def lr_at(step: int, cfg) -> float:
    """Linear warm-up over warmup_steps, then cosine decay to 0 at `steps` (a pure function of step)."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def _device(name: str, local_rank: int) -> torch.device:
    if name == "auto":
        return torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    if name == "cuda" and torch.cuda.is_available():
        return torch.device(f"cuda:{local_rank}")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {name}: CUDA is not available here")
    return dev


# --------------------------------------------------------------------------- setup
@dataclass(frozen=True)
class Ranks:
    """This process's place in the run: world size, rank, and the device it trains on."""

    world: int
    rank: int
    device: torch.device

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.world > 1:
            import torch.distributed as dist

            dist.barrier()


def start_ranks(device_name: str) -> Ranks:
    """The ranks torchrun started (one without it), the process group joined."""
    import torch.distributed as dist

    world, rank = int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("RANK", "0"))
    device = _device(device_name, int(os.environ.get("LOCAL_RANK", "0")))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if device.type == "cuda":
            torch.cuda.set_device(device)
    return Ranks(world, rank, device)


def open_dataset(tc, world: int):
    """The dataset and its task metadata (schema included), after the flags that must come with it."""
    from ..datagen.dataset import Dataset, NotAnLcdpDataset
    from .policy import task_spec_from_attrs

    if not tc.data:
        raise ConfigError("training needs --data DATASET")
    if not tc.out:
        raise ConfigError("training needs --out DIR")
    if tc.batch_size % world:
        raise ConfigError(f"--batch-size {tc.batch_size} does not split over {world} ranks")
    try:
        ds = Dataset(tc.data)
        return ds, task_spec_from_attrs(ds.attrs)
    except NotAnLcdpDataset as err:
        raise ConfigError(str(err)) from None
    except ValueError as err:  # attributes without a usable schema or dims
        raise ConfigError(f"dataset {tc.data}: {err}") from None


def build_policy(cfg: RunConfig, ds, task: dict, device: torch.device, say):
    """The policy as initialised by the seed (normaliser fitted on the training episodes, encoder copied
    and frozen as asked, on `device`), and the (training, validation) episodes."""
    from . import checkpoint as ck
    from .data import check_dataset, lowdim_stats, split_episodes
    from .policy import DiffusionPolicy

    tc, pc = cfg.train, cfg.policy
    torch.manual_seed(tc.seed)
    policy = DiffusionPolicy(pc, task)
    check_dataset(ds, policy.training_keys() + ["action"], pc.context, tc.task)
    train_eps, val_eps = split_episodes(ds.n_episodes, tc.val_ratio, tc.seed)
    if not val_eps:
        say("warning: no validation episodes (one episode or --val-ratio 0); validating on training episodes")
    policy.normalizer.fit(lowdim_stats(ds, train_eps, policy.normalizer.keys))
    if tc.encoder_from:
        ck.load_encoder_from(policy, tc.encoder_from)
        say(f"encoder initialised from {tc.encoder_from}")
    if tc.freeze_encoder:
        policy.freeze_encoder()
    return policy.to(device), train_eps, val_eps


def window_sources(policy, ds, train_eps: list[int], val_eps: list[int], cfg: RunConfig, ranks: Ranks, say):
    """The training and validation windows, over the frozen encoder's cached embeddings (rank 0 builds
    the cache, the others wait and read it) or over the images (held in memory when they fit)."""
    from .data import WindowSource, load_or_build_cache, resident_images

    image_emb = None
    if cfg.train.freeze_encoder and cfg.train.embedding_cache and policy.encoder is not None:
        if ranks.main:
            image_emb, _ = load_or_build_cache(policy, ds, ranks.device, log=say)
        ranks.barrier()
        if not ranks.main:
            image_emb, _ = load_or_build_cache(policy, ds, ranks.device, log=say, build=False)
    images = None
    if image_emb is None and policy.encoder is not None:
        images = resident_images(ds, policy.schema.rgb_keys)
    keys, crop, past_h = policy.training_keys(), getattr(policy, "crop", None), cfg.policy.past_horizon
    return (WindowSource(ds, train_eps, keys, past_h, crop, image_emb, images),
            WindowSource(ds, val_eps or train_eps, keys, past_h, crop, image_emb, images))


class Optimisation:
    """What a step updates: the policy (wrapped in DistributedDataParallel over several ranks), its EMA
    copy and AdamW over its trainable parameters; restored from `resume_from` when given."""

    def __init__(self, policy, tc, ranks: Ranks, resume_from: Path | None, say):
        from . import checkpoint as ck
        from .policy import EMA

        self.policy, self.frozen = policy, bool(tc.freeze_encoder)
        self.ema = EMA(policy, tc.ema_power, tc.ema_max_decay)
        self.params = [p for p in policy.parameters() if p.requires_grad]
        self.opt = torch.optim.AdamW(self.params, lr=tc.lr, betas=tuple(tc.betas), weight_decay=tc.weight_decay)
        self.start = 0
        if resume_from is not None:
            self.start = ck.load_train_state(resume_from, policy, self.ema, self.opt, ranks.device)
            say(f"resumed from {resume_from} at step {self.start}")
        self.model = policy
        if ranks.world > 1:
            from torch.nn.parallel import DistributedDataParallel as DDP

            self.model = DDP(policy, device_ids=[ranks.device.index] if ranks.device.type == "cuda" else None)

    def set_lr(self, lr: float) -> None:
        for g in self.opt.param_groups:
            g["lr"] = lr


# --------------------------------------------------------------------------- the loop's pieces
def train_step(opt: Optimisation, batch: dict, step: int, tc, ranks: Ranks, latest: Path) -> torch.Tensor:
    """One AdamW step on `batch` (the loss checked finite on every rank first) and the EMA update."""
    from .data import diffusion_noise

    policy, device = opt.policy, ranks.device
    noise, t = diffusion_noise(tc.seed, step, ranks.rank, tuple(batch["action"].shape), policy.cfg.num_train_timesteps)
    opt.model.train()
    if opt.frozen and policy.encoder is not None:
        policy.encoder.eval()
    loss = opt.model(batch, noise.to(device), t.to(device))
    check_finite(loss, step, ranks.world, latest)
    opt.opt.zero_grad(set_to_none=True)
    loss.backward()
    if tc.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(opt.params, tc.grad_clip)
    opt.opt.step()
    opt.ema.update(policy)
    return loss


class Progress:
    """The progress bar over steps start..last, and the metrics rows (rank 0): training rows every
    log_every steps with the throughput since the last one, and the validation rows."""

    def __init__(self, tc, ranks: Ranks, start: int, last: int, show: bool):
        from tqdm import tqdm

        self.bar = tqdm(range(start, last), initial=start, total=tc.steps, disable=not (ranks.main and show),
                        dynamic_ncols=True, mininterval=0.1 if sys.stderr.isatty() else 30.0)  # logs: a line / 30 s
        self.metrics = MetricsLog(Path(tc.out) / "metrics.csv", tc.resume, start) if ranks.main else None
        self.world, self.log_every = ranks.world, tc.log_every
        self.t0 = self.tick = time.time()
        self.cpu_tick = time.process_time()
        self.seen = 0

    def step(self, done: int, last: int, loss: float, lr: float, batch: dict) -> None:
        self.seen += len(batch["action"]) * self.world
        m = batch["proprio"].shape[1]
        if self.metrics is not None and (done % self.log_every == 0 or done == last):
            now, cpu = time.time(), time.process_time()
            self.metrics.write({"step": done, "loss": loss, "lr": lr, "m": m,
                                "samples_per_s": self.seen / max(now - self.tick, 1e-9), "elapsed_s": now - self.t0,
                                "samples_per_cpu_s": self.seen / max(cpu - self.cpu_tick, 1e-9)})
            self.bar.set_postfix(loss=f"{loss:.4f}", m=m, lr=f"{lr:.2e}")
            self.tick, self.cpu_tick, self.seen = now, cpu, 0

    def elapsed(self) -> float:
        return time.time() - self.t0

    def close(self) -> None:
        self.bar.close()
        if self.metrics is not None:
            self.metrics.close()


def validate_and_keep(opt: Optimisation, val_src, cfg: RunConfig, ranks: Ranks, val: tuple, keeper, progress: Progress,
                      done: int, loss: float, say) -> tuple[dict, float]:
    """Validate the EMA weights at step `done`, write the row, save the checkpoint if the keeper keeps it;
    returns the metrics and the seconds the validation itself took."""
    from . import checkpoint as ck

    val_specs, n_action = val
    began = time.time()
    vm = validate(opt.ema.model, val_src, cfg, ranks.device, val_specs, n_action)
    seconds = time.time() - began
    progress.metrics.write({"step": done, **vm, "elapsed_s": progress.elapsed()})
    kept = keeper.consider(done, vm, lambda p: ck.save_checkpoint(p, opt.ema.model, cfg.to_dict(), done, vm))
    state = f" state_mse {vm['state_mse']:.4f}" if "state_mse" in vm else ""
    say(f"step {done}: loss {loss:.4f} val_loss {vm['val_loss']:.4f} action_mse {vm.get('action_mse', float('nan')):.4f}"
        f"{state}{' kept: ' + ','.join(kept) if kept else ''}")
    return vm, seconds


def validation_plan(val_src, cfg: RunConfig, say) -> tuple[list[dict], int]:
    """The fixed validation batches and the action-matching window count (bounded by --val-share)."""
    tc = cfg.train
    n_val, n_action = validation_windows(tc, cfg.policy.num_inference_steps, len(val_src))
    if (n_val, n_action) != (min(tc.val_windows, max(1, len(val_src))), tc.action_val_windows):
        say(f"validation: {n_val} windows for the loss and {n_action} for the action error (bounded to "
            f"{tc.val_share:g} of the training compute by --val-share)")
    return fixed_windows(val_src, cfg, n_val), n_action


def claim_out(out: Path, cfg: RunConfig, task: dict, ranks: Ranks, say) -> Path | None:
    """Tidy the run folder (rank 0) and decide whether to resume: the checkpoint to continue from, or
    None; a run folder without --resume, or a resume with another configuration, is refused."""
    if ranks.main:
        tidy(out)
    ranks.barrier()
    resume_from = run_state(out, cfg.train.resume, say)
    if resume_from is not None:
        check_resume(resume_from, cfg, task, out)
    ranks.barrier()  # every rank has looked at OUT before rank 0 writes into it
    return resume_from


# --------------------------------------------------------------------------- the loop
def train(cfg: RunConfig, *, stop_after: int | None = None, log=None, progress: bool = True) -> dict:
    """Run training as configured; returns a summary dict. Works alone or under torchrun."""
    from . import checkpoint as ck
    from .data import BatchLoader, to_torch

    ranks = start_ranks(cfg.train.device)
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    say = log if ranks.main else (lambda msg: None)
    tc, pc = cfg.train, cfg.policy
    ds, task = open_dataset(tc, ranks.world)
    out = Path(tc.out)
    latest = out / "checkpoints" / "latest"
    lock = durable.lock_folder(out, "training run") if ranks.main else None  # one writer per run folder
    try:
        resume_from = claim_out(out, cfg, task, ranks, say)
        policy, train_eps, val_eps = build_policy(cfg, ds, task, ranks.device, say)
        train_src, val_src = window_sources(policy, ds, train_eps, val_eps, cfg, ranks, say)
        opt = Optimisation(policy, tc, ranks, resume_from, say)
        start = opt.start
        if ranks.main:
            cfg.write(out)
        val = validation_plan(val_src, cfg, say)
        keeper = ck.CheckpointKeeper.resumed(out / "checkpoints", tc.keep_top, end_steps(tc.steps, tc.keep_end),
                                             start) if ranks.main else None
        loader = BatchLoader(train_src, cfg, ranks.rank, ranks.world)
        last = min(stop_after if stop_after is not None else tc.steps, tc.steps)
        say(f"training {pc.arch} ({pc.preset}, obs {pc.obs}, T_o={pc.context}, past {pc.past}, history {tc.history}) "
            f"on {ds.path} [{len(train_eps)} train / {len(val_eps)} val episodes] for steps {start}..{last} on "
            f"{ranks.device}{f' x{ranks.world} ranks' if ranks.world > 1 else ''}; params {policy.param_counts()}")
        shown = Progress(tc, ranks, start, last, progress)
        loss_val, summary, val_seconds = float("nan"), {}, 0.0
        for step in shown.bar:
            lr = lr_at(step, tc)
            opt.set_lr(lr)
            batch = to_torch(loader.batch(step), ranks.device)
            loss_val = float(train_step(opt, batch, step, tc, ranks, latest).detach())
            done = step + 1
            if not ranks.main:
                continue
            shown.step(done, last, loss_val, lr, batch)
            validating = done % tc.val_every == 0 or done == tc.steps or done in keeper.end_steps
            if validating:
                vm, seconds = validate_and_keep(opt, val_src, cfg, ranks, val, keeper, shown, done, loss_val, say)
                summary.update(vm)
                val_seconds += seconds
            if validating or done == last:
                ck.save_checkpoint(latest, opt.ema.model, cfg.to_dict(), done, summary, train_state=(policy, opt.ema, opt.opt))
        shown.close()
        loader.close()
        ranks.barrier()
        summary.update({"step": last, "start": start, "loss": loss_val, "out": str(out), "seconds": shown.elapsed(),
                        "validation_seconds": round(val_seconds, 2), **policy.param_counts()})
        if ranks.main:
            summary["kept"] = keeper.kept()
        return summary
    finally:
        if lock is not None:
            lock.release()


class TrainingDiverged(ValueError):
    """The loss became NaN or infinite; the weights were not updated with it."""


def check_finite(loss: torch.Tensor, step: int, world: int, latest: Path) -> None:
    """Stop at the first non-finite loss (on any rank), before it reaches the weights: the checkpoints
    saved so far are all finite and stay as they are."""
    bad = torch.logical_not(torch.isfinite(loss.detach())).float().reshape(1)
    if world > 1:
        import torch.distributed as dist

        dist.all_reduce(bad, op=dist.ReduceOp.MAX)
    if bad.item():
        saved = durable.committed(latest)
        kept = (f"the last finite checkpoint, {saved} at step {json.loads((saved / 'config.json').read_text())['step']}, "
                "is kept" if saved is not None else "no checkpoint had been saved yet")
        raise TrainingDiverged(f"the training loss is {float(loss.detach())} at step {step + 1}; training stopped and "
                               f"{kept} (a smaller --lr or --grad-clip may help)")


def run(args: argparse.Namespace) -> int:
    if getattr(args, "threads", None):
        torch.set_num_threads(args.threads)
    try:
        cfg = build_config(args)
        if args.dry_run:
            print(json.dumps(dry_run(cfg)))
            return 0
        summary = train(cfg, stop_after=getattr(args, "stop_after", None))
    except (ConfigError, CheckpointError, TrainingDiverged) as err:
        print(f"lcdp train: error: {err}", file=sys.stderr)
        return 2
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(summary))
    return 0


def train_from_argv(argv: list[str], progress: bool = False) -> dict:
    """Parse `lcdp train` flags and train (raising ConfigError / CheckpointError); for tests and scripts."""
    parser = argparse.ArgumentParser(prog="lcdp train")
    add_arguments(parser)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    return train(build_config(args), stop_after=args.stop_after, progress=progress)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lcdp train", description="train a diffusion policy")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
