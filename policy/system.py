"""`DiffusionPolicySystem`: a diffusion policy as a Drake LeafSystem, for simulation and hardware alike.

Ports: one input per observation key the policy reads (`policy.obs_keys()`, typed by its
`ObsSchema`: an ImageRgba8U port per camera, `<camera>_image`, and a vector port per low-dim key,
`proprio` and `state`, of the schema's width): the cameras and `proprio` for image policies, or
`state` and `proprio` for state policies; output `action`.

All mutable state lives in the context, updated by one periodic event at the policy rate:
  ring     the last up-to-MAX_CONTEXT (92) per-frame embeddings (discrete state)
  count    frames seen this episode (the ring's write position is count mod 92)
  pending  the frames read since the last replan that the next window may still need, not yet
           encoded (abstract state: at most min(T_o, n_action_steps) - 1 frames)
  queue    the actions of the current chunk still to execute, and how many were taken
  executed the actions actually executed (for past-token verification)
  action   the action being output
  trial    noise seed and replan counter, so sampling is reproducible per trial
Each tick reads the new frame. Every `n_action_steps` ticks the system replans: it encodes, in one
batched `encode_frame` call, the frames inside the window that are not yet in the ring (the pending
ones and the new one: min(T_o, frames since the last replan) of them; older pending frames can never
enter a window again and are dropped unencoded), writes their embeddings into the ring, and gives the
denoiser the last m embeddings (m = the run's context; the frames and the chunk are
`policy.cfg.window(m)`, and at an episode start the oldest frame is repeated by the padding rule
training uses). So every frame a window holds is encoded exactly once, and the window equals a
re-encoding of its frames from scratch (up to float rounding between batch sizes). A 13-wide action
leaves with its rotation projected onto the nearest rotation matrix.

Seams for tests and tools: `on_frame(frame)` (a constructor argument, or the attribute of that name)
is called with every frame dict the system reads from its input ports, once per tick, when it is
read; `choose_chunk(chunks, executed)` is past-token verification's choice among sampled chunks;
`encoded_frames` counts the frames this process encoded.

Batched evaluation (`eval/runner.py`, many closed loops in lockstep) asks each system, before the
tick, for the denoiser input it is about to need (`pending_request`), samples all of them in one
batch, and hands each its chunk back (`supply`); the update then uses the supplied chunk instead of
sampling. The initial noise still comes from each trial's own generator.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from ..envs.geometry import project_rotation
from .config import MAX_CONTEXT


def frames_per_replan(context: int, n_action_steps: int) -> int:
    """Frames the ring encodes at a replanning once an episode is under way: those of the window not
    yet in the ring, min(T_o, frames since the last replanning), in one batched call."""
    return min(int(context), int(n_action_steps))


def project_action_rotation(action: np.ndarray) -> np.ndarray:
    """For 13-wide actions (xyz, row-major rotation, gripper), make the rotation part the nearest rotation."""
    if action.shape[-1] != 13:
        return action
    out = np.array(action, dtype=float, copy=True)
    out[3:12] = project_rotation(out[3:12])[0].reshape(9)
    return out


def replan_generator(seed: int, replan: int) -> torch.Generator:
    """The sampler's random stream for the `replan`-th chunk of a trial seeded `seed`: a trial's actions
    depend on its seed alone, whatever else runs beside it in a batch."""
    return torch.Generator().manual_seed((int(seed) * 1_000_003 + int(replan)) % (2**63))


class DiffusionPolicySystem(LeafSystem):
    """A DiffusionPolicy at the policy rate (see the module docstring).

    context         the frames the denoiser gets (default: the checkpoint's T_o; within its trained range)
    verify          K > 1: past-token verification, K chunks sampled per replan, `choose_chunk` keeps one
    on_frame        optional callable(frame: dict[str, np.ndarray]) -> None, called with every frame
                    read from the input ports (images H x W x 3 uint8, vectors float32), once per tick,
                    as it is read. The attribute `on_frame` may also be set afterwards.
    tick_offset     seconds after each multiple of `period` at which it ticks: the scene's
                    (envs.scene.tick_offset), so that it observes what the scene's demos recorded
    """

    def __init__(self, policy, *, period: float = 0.1, context: int | None = None,
                 n_action_steps: int | None = None, verify: int = 0, num_inference_steps: int | None = None,
                 on_frame: Callable[[dict], None] | None = None, tick_offset: float = 0.0):
        super().__init__()
        cfg = policy.cfg
        self.policy = policy.eval()
        self.context_length = int(context or cfg.context)
        lo, hi = int(cfg.min_context), int(cfg.context)
        if self.context_length > MAX_CONTEXT:
            raise ValueError(f"context {self.context_length} is longer than the policy system's "
                             f"{MAX_CONTEXT}-frame ring buffer")
        if not lo <= self.context_length <= hi:
            raise ValueError(f"context {self.context_length} is outside this checkpoint's trained range "
                             f"{lo}..{hi}" + ("" if lo < hi else " (trained with a fixed history)"))
        self.n_action_steps = int(n_action_steps or cfg.n_action_steps)
        self.window = cfg.window(self.context_length)  # which frames it denoises from, and the chunk's layout
        chunk, start = self.window.chunk_length, self.window.action_start
        if start + self.n_action_steps > chunk:
            raise ValueError(f"n_action_steps {self.n_action_steps} runs past the chunk ({chunk} actions, "
                             f"the current one at index {start})")
        self.verify = int(verify)
        self.num_inference_steps = num_inference_steps
        self.on_frame = on_frame
        self.frame_dim = int(policy.frame_dim)
        self.action_dim = int(policy.action_dim)
        self.obs_keys = list(policy.obs_keys())
        self.schema = policy.schema
        self.encoded_frames = 0  # diagnostics only (frames encoded in this process)
        # frames kept unencoded between replans: the next window holds the newest m, the new one included
        self._keep = frames_per_replan(self.context_length, self.n_action_steps) - 1
        self._supplied = None  # what pending_request prepared for the next tick (batched evaluation)

        self._inputs = {}
        for key in self.obs_keys:
            if self.schema.is_rgb(key):
                self._inputs[key] = self.DeclareAbstractInputPort(key, AbstractValue.Make(ImageRgba8U()))
            else:
                self._inputs[key] = self.DeclareVectorInputPort(key, self.schema.dim(key))
        a = self.action_dim
        self._ring = self.DeclareDiscreteState(MAX_CONTEXT * self.frame_dim)
        self._count = self.DeclareDiscreteState(1)
        self._pending = self.DeclareAbstractState(AbstractValue.Make(()))  # ((index, frame), ...) oldest first
        self._queue = self.DeclareDiscreteState(self.n_action_steps * a + 1)  # actions, then #taken
        self._executed = self.DeclareDiscreteState(MAX_CONTEXT * a)
        self._action = self.DeclareDiscreteState(a)
        self._trial = self.DeclareDiscreteState(3)  # noise seed, replans so far, invalid actions
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, tick_offset, self._update)
        self.DeclareStateOutputPort("action", self._action)

    # ---- per trial ------------------------------------------------------------------------------
    def reset_trial(self, context, *, seed: int, initial_condition=None, initial_action=None) -> None:
        """Fresh episode: empty buffers, noise seeded by `seed`; hold `initial_action` until the first tick."""
        self._supplied = None
        context.get_mutable_discrete_state(self._count).SetFromVector([0.0])
        context.get_mutable_abstract_state(self._pending).set_value(())
        queue = np.zeros(self.n_action_steps * self.action_dim + 1)
        queue[-1] = self.n_action_steps  # empty: replan at the first tick
        context.get_mutable_discrete_state(self._queue).SetFromVector(queue)
        context.get_mutable_discrete_state(self._trial).SetFromVector([float(seed), 0.0, 0.0])
        if initial_action is not None:
            context.get_mutable_discrete_state(self._action).SetFromVector(np.asarray(initial_action, dtype=float))

    def invalid_actions(self, context) -> int:
        return int(context.get_discrete_state(self._trial).get_value()[2])

    def frames_seen(self, context) -> int:
        return int(context.get_discrete_state(self._count).get_value()[0])

    # ---- the periodic update ----------------------------------------------------------------------
    def _read_frame(self, context) -> dict:
        frame = {}
        for key, port in self._inputs.items():
            value = port.Eval(context)
            frame[key] = np.array(value.data[:, :, :3]) if self.schema.is_rgb(key) else np.asarray(value, np.float32)
        if self.on_frame is not None:
            self.on_frame(frame)
        return frame

    def _replans(self, context) -> bool:
        """Whether the next tick samples a new chunk (the queue is used up)."""
        return int(context.get_discrete_state(self._queue).get_value()[-1]) >= self.n_action_steps

    def _to_encode(self, context, frame: dict) -> list[tuple[int, dict]]:
        """(index, frame) of the frames a replan at this tick must encode: those of the window
        (the newest m) among the pending ones and the new `frame`."""
        count = self.frames_seen(context)
        pending = context.get_abstract_state(self._pending).get_value()
        first = max(0, count + 1 - self.context_length)
        return [(i, f) for i, f in (*pending, (count, frame)) if i >= first]

    def _encode(self, frames: list[tuple[int, dict]]) -> tuple[np.ndarray, np.ndarray]:
        """Ring slots and embeddings (k x frame_dim) of `frames`, encoded in one batched call."""
        batch = {key: np.stack([f[key] for _, f in frames]) for key in self.obs_keys}
        self.encoded_frames += len(frames)
        embeddings = self.policy.encode_frame(batch).detach().cpu().numpy().reshape(len(frames), self.frame_dim)
        return np.array([i % MAX_CONTEXT for i, _ in frames]), embeddings

    def _write(self, ring: np.ndarray, slots: np.ndarray, embeddings: np.ndarray) -> None:
        ring.reshape(MAX_CONTEXT, self.frame_dim)[slots] = embeddings

    def pending_request(self, context) -> dict | None:
        """What the next tick will sample, if it replans: window (m x D) and its initial noise. None when
        the next tick only takes a queued action (or samples K chunks to verify)."""
        if self.verify > 1 or not self._replans(context):
            return None
        count = self.frames_seen(context)
        slots, embeddings = self._encode(self._to_encode(context, self._read_frame(context)))
        ring = context.get_discrete_state(self._ring).get_value().copy()
        self._write(ring, slots, embeddings)
        window = self._window_from(ring, count + 1)
        trial = context.get_discrete_state(self._trial).get_value()
        shape = (self.window.chunk_length, self.action_dim)
        noise = torch.randn(shape, generator=replan_generator(int(trial[0]), int(trial[1])))
        self._supplied = {"count": count, "slots": slots, "embeddings": embeddings}
        return {"window": window, "noise": noise}

    def supply(self, chunk: np.ndarray) -> None:
        """The chunk sampled (elsewhere, in a batch) for the request `pending_request` just returned."""
        self._supplied["chunk"] = np.asarray(chunk)

    def _update(self, context, state) -> None:
        a = self.action_dim
        count = self.frames_seen(context)
        supplied = self._supplied
        self._supplied = None
        if supplied is not None and supplied["count"] != count:
            supplied = None
        replan = self._replans(context)
        ring = state.get_mutable_discrete_state(self._ring).get_mutable_value()
        pending = state.get_mutable_abstract_state(self._pending)
        if supplied is not None:
            self._write(ring, supplied["slots"], supplied["embeddings"])
            pending.set_value(())
        else:
            frame = self._read_frame(context)
            if replan:
                self._write(ring, *self._encode(self._to_encode(context, frame)))
                pending.set_value(())
            elif self._keep > 0:
                pending.set_value((*context.get_abstract_state(self._pending).get_value(), (count, frame))[-self._keep:])
        count += 1
        state.get_mutable_discrete_state(self._count).SetFromVector([float(count)])

        queue = state.get_mutable_discrete_state(self._queue).get_mutable_value()
        trial = state.get_mutable_discrete_state(self._trial).get_mutable_value()
        if replan:
            if supplied is not None and "chunk" in supplied:
                chunk = supplied["chunk"]
            else:
                window = torch.from_numpy(self._window_from(ring, count)).float()
                chunk = self._sample(window, context, int(trial[0]), int(trial[1]), count)
            trial[1] += 1
            start = self.window.action_start
            steps = chunk[start : start + self.n_action_steps]
            queue[:-1] = steps.reshape(-1)
            queue[-1] = 0
        action = queue[int(queue[-1]) * a : (int(queue[-1]) + 1) * a].copy()
        queue[-1] += 1
        if not np.all(np.isfinite(action)):
            trial[2] += 1  # hold the previous action; the runner ends the trial
            return
        action = project_action_rotation(action)
        state.get_mutable_discrete_state(self._action).SetFromVector(action)
        executed = state.get_mutable_discrete_state(self._executed).get_mutable_value()
        slot = (count - 1) % MAX_CONTEXT
        executed[slot * a : (slot + 1) * a] = action

    def _window_from(self, ring: np.ndarray, count: int) -> np.ndarray:
        """The m x frame_dim embeddings ending at the newest of `count` frames (oldest first, start padded)."""
        times = self.window.obs_rows(count - 1, 0, count - 1)
        return ring.reshape(MAX_CONTEXT, self.frame_dim)[times % MAX_CONTEXT]

    def _sample(self, window: torch.Tensor, context, seed: int, replan: int, count: int) -> np.ndarray:
        generator = replan_generator(seed, replan)
        if self.verify <= 1:
            chunk = self.policy.predict_from_embeddings(window, generator=generator,
                                                        num_inference_steps=self.num_inference_steps)
            return chunk.detach().cpu().numpy()
        batch = window[None].expand(self.verify, -1, -1)
        chunks = self.policy.predict_from_embeddings(batch, generator=generator,
                                                     num_inference_steps=self.num_inference_steps)
        chunks = chunks.detach().cpu().numpy()
        known = min(self.window.action_start, count - 1)  # actions executed before the newest frame
        ring = context.get_discrete_state(self._executed).get_value().reshape(MAX_CONTEXT, self.action_dim)
        executed = ring[np.arange(count - 1 - known, count - 1) % MAX_CONTEXT]
        return chunks[self.choose_chunk(chunks, executed)]

    def choose_chunk(self, chunks: np.ndarray, executed: np.ndarray) -> int:
        """Past-token verification: of K sampled chunks (K x L x A), the index of the one whose predicted
        past actions best match (least squares) `executed`, the actions executed at the frames before
        the newest one (n x A, oldest first; the last min(n, window.action_start) of them count).
        0 when nothing was executed yet."""
        start = self.window.action_start
        known = min(start, len(executed))
        if known <= 0:
            return 0
        predicted = np.asarray(chunks)[:, start - known : start]
        errors = ((predicted - np.asarray(executed)[None, -known:]) ** 2).sum(axis=(1, 2))
        return int(np.argmin(errors))
