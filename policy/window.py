"""Which frames and actions one sample covers: the window of a context length m, and its padding rule.

Everything is an offset from the newest observed frame k (LeRobot calls these delta indices):

    observations   o[k + d] for d in obs_offsets          = -m+1 .. 0
    past actions   a[k + d] for d in past_action_offsets  = -P+1 .. 0   (P = min(m, T_p^past))
    future actions a[k + d] for d in future_action_offsets =  1 .. L-P  (L = horizon_for(P))

T_p^past is `Past.parse(PolicyConfig.past).horizon(T_o)`: "full" is T_o, "short:K" is K.
The denoised chunk is the past then the future actions (L in all); the action at the newest frame,
the first one executed, sits at index `action_start` = P - 1. The training sampler, the policy and
the LeafSystem all read their windows from here (`PolicyConfig.window(m)`), and all pad the same
way (`edge_pad`): an index before the first frame (or after the last) repeats that frame.

Horizon rule (the paper's appendix "Hyperparameters"). The denoised chunk holds P past actions (the
last of which is the action taken at the current frame) followed by the future. Its length is the
smallest multiple of 4 that is >= P + 14:

    L(P) = 4 * ceil((P + 14) / 4)

which gives the paper's table for full past prediction (P = T_o): T_o = 1, 2 -> 16; 5 -> 20; 10 -> 24;
T_o a multiple of 4 -> T_o + 16. The future part is then 14..17 steps ("about 16"). With short past
prediction (`short:k`) or variable history, P = min(m, T_p^past) and the same rule applies to P, so
the chunk length may change from batch to batch (always a multiple of 4, which both UNets need for
their two down-samplings).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def horizon_for(past: int) -> int:
    """Total denoised length for `past` past actions (see module docstring)."""
    if past < 1:
        raise ValueError(f"past horizon must be >= 1, got {past}")
    return 4 * math.ceil((past + 14) / 4)


def edge_pad(rows, first, last) -> np.ndarray:
    """The padding rule: rows outside [first, last] are clamped to it (the first / last frame repeats)."""
    return np.clip(rows, first, last)


@dataclass(frozen=True)
class Past:
    """The past-action prediction setting, parsed once from its text ("full" or "short:K"; `PolicyConfig.past`):
    a chunk predicts the whole context's past actions (`short` None) or at most K (`short` = K)."""

    short: int | None = None

    @classmethod
    def parse(cls, value: "str | int | Past") -> "Past":
        """`full`, `short:K`, an int K (short:K) or a Past; ValueError otherwise."""
        if isinstance(value, Past):
            return value
        if isinstance(value, int) and not isinstance(value, bool):
            return cls(value)
        if value == "full":
            return cls()
        if isinstance(value, str) and value.startswith("short:"):
            try:
                return cls(int(value.split(":", 1)[1]))
            except ValueError:
                raise ValueError(f"--past {value!r}: expected 'full' or 'short:K' with an integer K") from None
        raise ValueError(f"--past {value!r}: expected 'full' or 'short:K'")

    def horizon(self, context: int) -> int:
        """T_p^past for a context of `context` frames: T_o (full) or K, which must be in 1..T_o."""
        if self.short is None:
            return int(context)
        if not 1 <= self.short <= context:
            raise ValueError(f"--past short:{self.short}: K must be between 1 and the context length {context}")
        return self.short

    def __str__(self) -> str:
        return "full" if self.short is None else f"short:{self.short}"


@dataclass(frozen=True)
class Window:
    """The window of context length `m` for a policy predicting `past` past actions (see module docstring)."""

    m: int
    past: int

    @classmethod
    def of(cls, m: int, past_horizon: int) -> "Window":
        """The window of m frames when the policy predicts up to `past_horizon` (T_p^past) past actions."""
        if m < 1:
            raise ValueError(f"a window needs at least one frame, got m={m}")
        return cls(int(m), min(int(m), int(past_horizon)))

    @property
    def chunk_length(self) -> int:
        return horizon_for(self.past)

    @property
    def action_start(self) -> int:
        """Index in the chunk of the action at the newest frame (the first one executed)."""
        return self.past - 1

    @property
    def obs_offsets(self) -> np.ndarray:
        return np.arange(-self.m + 1, 1)

    @property
    def past_action_offsets(self) -> np.ndarray:
        return np.arange(-self.past + 1, 1)

    @property
    def future_action_offsets(self) -> np.ndarray:
        return np.arange(1, self.chunk_length - self.past + 1)

    @property
    def action_offsets(self) -> np.ndarray:
        """Offsets of the whole chunk: past, then future."""
        return np.arange(-self.past + 1, self.chunk_length - self.past + 1)

    def obs_rows(self, newest, first, last) -> np.ndarray:
        """Frame rows of the window ending at `newest` (scalar or ... array -> ... x m), edge-padded to [first, last]."""
        return edge_pad(np.asarray(newest)[..., None] + self.obs_offsets, np.asarray(first)[..., None],
                        np.asarray(last)[..., None])

    def action_rows(self, newest, first, last) -> np.ndarray:
        """Action rows of the chunk of the window ending at `newest` (... x chunk_length), edge-padded."""
        return edge_pad(np.asarray(newest)[..., None] + self.action_offsets, np.asarray(first)[..., None],
                        np.asarray(last)[..., None])
