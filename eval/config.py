"""What one evaluation is: the policy under test (`PolicySpec`) and the run around it (`EvalConfig`).

Both are frozen and built by keyword only, and check their values when built, so a bad setting fails
with one clear line before any scene or policy is loaded. A field named like an `EvalSettings` field
(eval/settings.py) is that setting: its default comes from there, and `lcdp eval` fills it from its
option. Importing this module needs neither Drake nor torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lcdp.eval.settings import DEFAULT_TRIAL_SEED, EvalSettings  # noqa: F401 (the default first seed, re-exported)

_DEFAULT = EvalSettings()  # the defaults of the settings both classes share (eval/settings.py documents them)

POLICY_KINDS = ("checkpoint", "expert", "py", "remote")
EXTERNAL_KINDS = ("py", "remote")  # policies written outside lcdp (eval/external.py)


@dataclass(frozen=True, kw_only=True)
class PolicySpec:
    """What runs in the loop: the scripted expert, a checkpoint (and how to run it), or an external policy."""

    kind: str  # "expert" | "checkpoint" | "py" | "remote"
    ckpt: str | None = None
    target: str | None = None  # py: "MODULE:FACTORY"; remote: "HOST:PORT"
    timeout: float = _DEFAULT.policy_timeout  # remote: seconds the server may take to connect or answer
    device: str = _DEFAULT.device
    context: int | None = _DEFAULT.context  # variable-history checkpoints: the context to run
    n_action_steps: int | None = _DEFAULT.n_action_steps  # None: the checkpoint's own
    verify: int = _DEFAULT.verify  # past-token verification: samples per replanning, the best match kept

    def __post_init__(self):
        if self.kind not in POLICY_KINDS:
            raise ValueError(f"policy kind {self.kind!r} is not one of {', '.join(POLICY_KINDS)}")
        if self.kind == "checkpoint" and not self.ckpt:
            raise ValueError("a checkpoint policy needs --ckpt")
        if self.kind == "py" and len(str(self.target or "").split(":")) != 2:
            raise ValueError(f"--policy py:{self.target or ''}: expected py:MODULE:FACTORY")
        if self.kind == "remote":
            from lcdp.eval.wire import parse_address

            try:
                parse_address(self.target or "")
            except ValueError as err:
                raise ValueError(f"--policy remote:{self.target or ''}: {err}") from None
        if not self.timeout > 0:
            raise ValueError(f"--policy-timeout must be > 0 seconds, got {self.timeout}")
        if self.verify < 0:
            raise ValueError(f"--verify takes a number of samples >= 0, got {self.verify}")
        for name in ("context", "n_action_steps"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be at least 1, got {value}")

    @property
    def name(self) -> str:
        if self.kind in EXTERNAL_KINDS:
            return f"{self.kind}-" + self.target.replace(":", "-")
        return "expert" if self.kind == "expert" else Path(self.ckpt).name

    @classmethod
    def parse(cls, text: str, **kwargs) -> "PolicySpec":
        """`--policy TEXT`: checkpoint, expert, py:MODULE:FACTORY or remote:HOST:PORT."""
        kind, _, target = str(text).partition(":")
        if kind in EXTERNAL_KINDS:
            return cls(kind=kind, target=target, **kwargs)
        if target or kind not in POLICY_KINDS:
            raise ValueError(f"--policy {text!r}: expected checkpoint, expert, py:MODULE:FACTORY or remote:HOST:PORT")
        return cls(kind=kind, **kwargs)


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    """One evaluation: `trials` trials of `policy` on `task`, recorded in `out` (see `evaluate`)."""

    task: str
    policy: PolicySpec
    out: str
    trials: int = _DEFAULT.trials
    seed: int = _DEFAULT.seed
    workers: int = _DEFAULT.workers
    videos: int = _DEFAULT.videos  # trials (the first K) written as videos
    meshcat_html: int = _DEFAULT.meshcat_html  # trials (the first K) written as Meshcat recordings
    resume: bool = False
    shard: tuple[int, int] = (0, 1)  # run the trials with index % n == i
    progress: bool = True
    time_limit: float | None = _DEFAULT.time_limit  # shorter than the task's, for quick checks only
    batch: int = _DEFAULT.batch  # checkpoint policies: trials each worker runs in lockstep, denoiser calls batched
    log_steps: bool = _DEFAULT.log_steps  # write each trial's per-step log under out/steps/ (lcdp.eval.steps)

    def __post_init__(self):
        from lcdp.envs import get_task

        get_task(self.task)  # an unknown task raises, listing the known ones
        if not isinstance(self.policy, PolicySpec):
            raise ValueError(f"EvalConfig.policy must be a PolicySpec, got {type(self.policy).__name__}")
        if not self.out:
            raise ValueError("an evaluation needs an output folder (--out)")
        for name, least in (("trials", 1), ("workers", 1), ("batch", 1), ("videos", 0), ("meshcat_html", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or value < least:
                raise ValueError(f"--{name.replace('_', '-')} must be an integer >= {least}, got {value!r}")
        if self.time_limit is not None and not self.time_limit > 0:
            raise ValueError(f"--time-limit must be > 0 seconds, got {self.time_limit}")
        limit = get_task(self.task).spec.time_limit
        if self.time_limit is not None and self.time_limit > limit:
            raise ValueError(f"--time-limit {self.time_limit:g} s is above {self.task}'s own limit of {limit:g} s; it "
                             "can only shorten trials (for quick checks)")
        from lcdp.datagen.dataset import MAX_SEED

        if not isinstance(self.seed, int) or not 0 <= self.seed <= MAX_SEED - self.trials:
            raise ValueError(f"--seed must be an integer in 0..{MAX_SEED - self.trials} (trial seeds are stored as "
                             f"64-bit integers), got {self.seed!r}")
        i, n = self.shard
        if not (n >= 1 and 0 <= i < n):
            raise ValueError(f"--shard {i}/{n}: expected i/n with 0 <= i < n")
