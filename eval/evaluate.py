"""Evaluation runs: many trials over worker processes, recorded as JSON lines, summarised with Wilson intervals.

Output folder:
    trials.jsonl      one record per finished trial, appended as trials finish (shards: trials-I-of-N.jsonl)
    summary.json      the metrics (SPEC §9), per mode, failure reasons
    summary.md        the same as a Markdown table
    videos/           `--videos K`: the first K trials, both cameras side by side (GIF)
    meshcat/          `--meshcat-html K`: Meshcat recordings of the first K trials (open in a browser)
With `--ckpt RUN_DIR` each checkpoint gets a subfolder and `summary.json` holds all of them and the best.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm

from lcdp.eval.metrics import markdown_table, summarize
from lcdp.eval.runner import DEFAULT_TRIAL_SEED, ClosedLoop, Trial, trial_plan

MEMORY_TASKS = ("push-return", "grasp-return")


@dataclass(frozen=True)
class PolicySpec:
    """What runs in the loop: the scripted expert or a checkpoint (and how to run it)."""

    kind: str  # "expert" | "checkpoint"
    ckpt: str | None = None
    device: str = "cpu"
    context: int | None = None
    n_action_steps: int | None = None
    verify: int = 0

    def __post_init__(self):
        if self.kind not in ("expert", "checkpoint"):
            raise ValueError(f"policy kind {self.kind!r} is not 'expert' or 'checkpoint'")
        if self.kind == "checkpoint" and not self.ckpt:
            raise ValueError("a checkpoint policy needs --ckpt")
        if self.verify < 0:
            raise ValueError("--verify takes a number of samples >= 0")

    @property
    def name(self) -> str:
        return "expert" if self.kind == "expert" else Path(self.ckpt).name


@dataclass
class EvalConfig:
    task: str
    policy: PolicySpec
    out: str
    trials: int = 200
    seed: int = DEFAULT_TRIAL_SEED
    workers: int = 1
    videos: int = 0
    meshcat_html: int = 0
    resume: bool = False
    shard: tuple[int, int] = (0, 1)
    progress: bool = True
    time_limit: float | None = None  # shorter than the task's, for quick checks only
    batch: int = 1  # checkpoint policies: trials each worker runs in lockstep, denoiser calls batched
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        import lcdp.envs

        if self.task not in lcdp.envs.TASKS:
            raise ValueError(f"unknown task {self.task!r}; known: {', '.join(lcdp.envs.TASKS)}")
        if self.trials < 1:
            raise ValueError("--trials must be at least 1")
        if self.batch < 1:
            raise ValueError("--batch must be at least 1")
        i, n = self.shard
        if not (n >= 1 and 0 <= i < n):
            raise ValueError(f"--shard {i}/{n}: expected i/n with 0 <= i < n")


# ---- policy systems ----------------------------------------------------------------------------
def policy_needs_cameras(spec: PolicySpec, task: str) -> bool:
    if spec.kind == "expert":
        return False
    from lcdp.policy.checkpoint import read_checkpoint_config

    _, config = read_checkpoint_config(Path(spec.ckpt))
    return config["policy"]["obs"] == "image"


def make_policy_factory(spec: PolicySpec, task: str):
    if spec.kind == "expert":
        from lcdp.datagen.generate import make_expert
        from lcdp.eval.expert_system import ExpertPolicySystem

        def expert_factory(scene):
            return ExpertPolicySystem(lambda: make_expert(task, scene), state_dim=scene.spec.dims["state"],
                                      proprio_dim=scene.spec.dims["proprio"],
                                      action_dim=scene.spec.dims["action"], period=scene.control_period)

        return expert_factory

    from lcdp.policy import load_policy
    from lcdp.policy.system import DiffusionPolicySystem

    policy = load_policy(spec.ckpt, device=spec.device, expect_task=task)

    def checkpoint_factory(scene):
        return DiffusionPolicySystem(policy, period=scene.control_period, context=spec.context,
                                     n_action_steps=spec.n_action_steps, verify=spec.verify)

    return checkpoint_factory


def check_policy(spec: PolicySpec, task: str) -> None:
    """Fail early, in the parent, on a checkpoint that does not load or fit (clear message)."""
    if spec.kind == "checkpoint":
        import lcdp.envs

        scene = lcdp.envs.make_scene(task, cameras=False)
        make_policy_factory(spec, task)(scene)


# ---- workers -------------------------------------------------------------------------------------
_loops: dict = {}


def _loop_for(task: str, spec: PolicySpec, cameras: bool, meshcat: bool = False) -> ClosedLoop:
    key = (task, spec, cameras, meshcat)
    if key not in _loops:
        if len(_loops) > 4:
            _loops.clear()
        viewer = None
        if meshcat:
            from pydrake.geometry import Meshcat, MeshcatParams

            viewer = Meshcat(MeshcatParams(host="localhost"))
        _loops[key] = ClosedLoop(task, make_policy_factory(spec, task), cameras=cameras, meshcat=viewer)
    return _loops[key]


def run_trial(task: str, spec: PolicySpec, trial: Trial, cameras: bool, out: str, video: bool,
              meshcat_html: bool, time_limit: float | None = None) -> dict:
    loop = _loop_for(task, spec, cameras or video)
    record = loop.run(trial, record_frames=video, time_limit=time_limit)
    frames = record.pop("_frames", None)
    if video and frames:
        from lcdp.eval.videos import write_trial_video

        record["video"] = str(write_trial_video(Path(out) / "videos", trial, record, frames))
    if meshcat_html:
        viz_loop = _loop_for(task, spec, cameras, meshcat=True)
        viz_loop.meshcat.StartRecording(frames_per_second=10.0)
        viz_loop.run(trial, time_limit=time_limit)
        viz_loop.meshcat.StopRecording()
        viz_loop.meshcat.PublishRecording()
        path = Path(out) / "meshcat" / f"trial_{trial.index:04d}.html"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(viz_loop.meshcat.StaticHtml())
        viz_loop.meshcat.DeleteRecording()
        record["meshcat_html"] = str(path)
    record["policy"] = spec.name
    return record


_lockstep_loops: dict = {}


def run_trials_lockstep(task: str, spec: PolicySpec, trials: list[Trial], cameras: bool,
                        time_limit: float | None = None) -> list[dict]:
    """Trials side by side on len(trials) closed loops of one policy (see `runner.run_lockstep`)."""
    from lcdp.eval.runner import run_lockstep

    key = (task, spec, cameras)
    if key not in _lockstep_loops:
        _lockstep_loops.clear()
        factory = make_policy_factory(spec, task)
        _lockstep_loops[key] = (factory, [])
    factory, loops = _lockstep_loops[key]
    while len(loops) < len(trials):
        loops.append(ClosedLoop(task, factory, cameras=cameras))
    records = run_lockstep(loops[: len(trials)], trials, time_limit=time_limit)
    for record in records:
        record["policy"] = spec.name
    return sorted(records, key=lambda r: r["trial"])


def _worker_init() -> None:
    os.environ.setdefault("LP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


class InlineExecutor:
    """`--workers 1`: trials run in this process, lazily, in order (no process start-up cost)."""

    class _Lazy:
        def __init__(self, fn, args):
            self._fn, self._args = fn, args

        def result(self):
            return self._fn(*self._args)

        def cancel(self):
            return True

    def submit(self, fn, *args):
        return self._Lazy(fn, args)

    def shutdown(self, cancel_futures: bool = False) -> None:
        pass


def make_pool(workers: int):
    """Worker processes are spawned, never forked: a process forked after rendering can hang."""
    if workers <= 1:
        return InlineExecutor()
    return ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)


# ---- records -------------------------------------------------------------------------------------
def records_path(out: Path, shard: tuple[int, int]) -> Path:
    i, n = shard
    return out / ("trials.jsonl" if n == 1 else f"trials-{i}-of-{n}.jsonl")


def read_records(path: Path) -> list[dict]:
    """Records of a trials file; a line cut off by a crash is ignored (its trial runs again on resume)."""
    records = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return records


def _append(path: Path, record: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def write_summary(out: Path, task: str, records: list[dict], **extra) -> dict:
    records = sorted(records, key=lambda r: r["trial"])
    summary = summarize(task, records, task in MEMORY_TASKS, **extra)
    offsets = [r["contact_offset_mm"] for r in records if r.get("contact_offset_mm") is not None]
    if offsets:
        import numpy as np

        summary["contact_offset_mm"] = {"mean": float(np.mean(offsets)), "median": float(np.median(offsets)),
                                        "n": len(offsets)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "summary.md").write_text(markdown_table(summary))
    return summary


# ---- one evaluation --------------------------------------------------------------------------------
def evaluate(config: EvalConfig, pool: ProcessPoolExecutor | None = None) -> dict:
    import lcdp.envs

    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    path = records_path(out, config.shard)
    done = read_records(path)
    if done and not config.resume:
        raise ValueError(f"{path} already holds {len(done)} trial records; pass --resume to continue it "
                         "or choose another --out")
    spec = lcdp.envs.task_spec(config.task)
    check_policy(config.policy, config.task)
    cameras = policy_needs_cameras(config.policy, config.task)
    i, n = config.shard
    plan = [t for t in trial_plan(spec.modes, config.trials, config.seed) if t.index % n == i]
    finished = {r["trial"] for r in done}
    todo = [t for t in plan if t.index not in finished]
    (out / "eval_config.json").write_text(json.dumps(asdict(config), indent=2, default=str))

    own_pool = pool is None
    pool = pool or make_pool(config.workers)
    records = [r for r in done if r["trial"] in {t.index for t in plan}]
    bar = tqdm(total=len(plan), initial=len(plan) - len(todo), desc=f"eval {config.task} {config.policy.name}",
               unit="trial", disable=not config.progress)
    try:
        futures = []
        batched = config.batch > 1 and config.policy.kind == "checkpoint"
        recorded = max(config.videos, config.meshcat_html)  # trials with videos run one at a time
        alone = [t for t in todo if not batched or t.index < recorded]
        together = [t for t in todo if batched and t.index >= recorded]
        for t in alone:
            futures.append(pool.submit(run_trial, config.task, config.policy, t, cameras, str(out),
                                       t.index < config.videos, t.index < config.meshcat_html, config.time_limit))
        for k in range(0, len(together), config.batch):
            futures.append(pool.submit(run_trials_lockstep, config.task, config.policy,
                                       together[k : k + config.batch], cameras, config.time_limit))
        for future in futures:
            result = future.result()
            for record in result if isinstance(result, list) else [result]:
                _append(path, record)
                records.append(record)
                bar.update(1)
            bar.set_postfix(success=f"{sum(r['task_success'] for r in records)}/{len(records)}")
    finally:
        bar.close()
        if own_pool:
            pool.shutdown(cancel_futures=True)
    return write_summary(out, config.task, records, policy=config.policy.name,
                         policy_info=policy_info(config.policy), time_limit=config.time_limit,
                         shard=f"{i}/{n}" if n > 1 else None, **config.extra)


def policy_info(spec: PolicySpec) -> dict:
    """What a report needs to place a result: architecture, observations, context, history method."""
    if spec.kind == "expert":
        return {"kind": "expert"}
    from lcdp.policy.checkpoint import read_checkpoint_config

    _, config = read_checkpoint_config(Path(spec.ckpt))
    policy, train = config["policy"], config.get("train", {})
    return {"kind": "checkpoint", "ckpt": spec.ckpt, "arch": policy["arch"], "obs": policy["obs"],
            "preset": policy.get("preset"), "context": spec.context or policy["context"],
            "trained_context": policy["context"], "min_context": policy.get("min_context"),
            "past": policy.get("past"), "history": train.get("history"), "step": config.get("step"),
            "data": train.get("data"), "frozen_encoder": bool(train.get("freeze_encoder")),
            "verify": spec.verify}


def merge(out: str | Path, inputs: list[str | Path]) -> dict:
    """Combine the trial records of shards (folders or .jsonl files) into one summary in `out`."""
    records: dict[int, dict] = {}
    task = None
    for item in inputs:
        item = Path(item)
        files = sorted(item.glob("trials*.jsonl")) if item.is_dir() else [item]
        if not files:
            raise FileNotFoundError(f"no trials*.jsonl in {item}")
        for f in files:
            config = f.parent / "eval_config.json"
            if config.exists():
                t = json.loads(config.read_text())["task"]
                if task not in (None, t):
                    raise ValueError(f"{f} holds {t!r} trials, others {task!r}")
                task = t
            for r in read_records(f):
                records[r["trial"]] = r
    if task is None:
        raise ValueError("could not tell the task of the shards (no eval_config.json beside them)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "trials.jsonl", "w") as f:
        for trial in sorted(records):
            f.write(json.dumps(records[trial]) + "\n")
    return write_summary(out, task, list(records.values()), merged_from=[str(p) for p in inputs])


def list_checkpoints(path: str | Path) -> list[Path]:
    """A checkpoint folder itself, or every checkpoint a training run saved (its `checkpoints/`)."""
    path = Path(path)
    if (path / "model.safetensors").exists():
        return [path]
    root = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    found = sorted(p for p in root.iterdir() if p.is_dir() and (p / "model.safetensors").exists()
                   and p.name != "latest") if root.is_dir() else []
    latest = root / "latest"
    if (latest / "model.safetensors").exists():
        steps = {json.loads((p / "config.json").read_text()).get("step") for p in found}
        if json.loads((latest / "config.json").read_text()).get("step") not in steps:
            found.append(latest)
    if not found:
        raise FileNotFoundError(f"no checkpoint (a folder with model.safetensors and config.json) at {path}")
    return found
