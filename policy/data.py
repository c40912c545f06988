"""Training windows, the variable-history schedule and the frozen-encoder embedding cache.

A window ends at an observation frame k of an episode [s, e) (every k in the episode is a window):
observations o[k-m+1 .. k] and actions a[k-P+1 .. k+F], P = min(m, T_p^past), P + F = horizon_for(P),
as `Window` (window.py) gives them. Indices outside the episode are clamped to its first / last frame
(`edge_pad`, the padding rule the policy and the LeafSystem use too).
Low-dim arrays (proprio, state, action: a few MB) are read into memory once. Images are too when they
fit in `RESIDENT_IMAGE_BYTES` decompressed (`resident_images`: 24 grasp-and-return demos are 0.33 GB,
read in about 2 s, where decompressing the zarr chunks each window touches costs about a quarter of
an end-to-end tiny training step); larger datasets are read from the zarr arrays per window, only
the frames the window needs.

`BatchLoader` gives step i's batch (threads may load the next ones ahead).
Randomness is a pure function of (seed, step, stream): `step_rng(seed, step, stream)`. The batch a
step trains on, its random crops, its context length m and its diffusion noise therefore do not
depend on what ran before, which makes `--resume` exact and lets loader threads work ahead.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..datagen.dataset import Dataset
from ..envs.spec import ObsSchema
from .config import ConfigError
from .encoder import center_crop_offsets
from .window import Window

# stream ids for step_rng
STREAM_HISTORY = 1  # the context length m (shared by every DDP rank)
STREAM_BATCH = 2  # windows and crops (+ rank)
STREAM_NOISE = 3  # diffusion noise and timesteps (+ rank)
STREAM_VAL = 4


def step_rng(seed: int, step: int, stream: int, rank: int = 0) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(step), int(stream), int(rank)])


def torch_generator(seed: int, step: int, stream: int, rank: int = 0) -> torch.Generator:
    s = int(step_rng(seed, step, stream, rank).integers(0, 2**62))
    g = torch.Generator()
    g.manual_seed(s)
    return g


def diffusion_noise(seed: int, step: int, rank: int, shape: tuple, n_timesteps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The noise (shape) and the diffusion timesteps (one per window) of a step's batch on a rank."""
    g = torch_generator(seed, step, STREAM_NOISE, rank)
    noise = torch.randn(shape, generator=g)
    t = torch.randint(0, n_timesteps, (shape[0],), generator=g)
    return noise, t


# --------------------------------------------------------------------------- variable history
class HistorySchedule:
    """rho_i of Algorithm 1 over C = {c, ..., T_o}.

    fixed            m = T_o always.
    random_sprinkle  m = T_o with probability p, else uniform on {c, ..., T_o - 1} (T_o when c = T_o).
    progressive      for steps i < S/2 the allowed set is {c, ..., c + j - 1} with
                     j = 1 + floor(i * |C| / (S/2)) (capped at |C|): the |C| lengths enter one at a time
                     in ascending order, each stage lasting S / (2|C|) steps; rho_i is uniform on the
                     allowed set. From step S/2 on: random sprinkle.
    """

    def __init__(self, kind: str, context: int, min_context: int, total_steps: int, p: float = 0.8):
        if kind not in ("fixed", "random_sprinkle", "progressive"):
            raise ConfigError(f"unknown history schedule {kind!r}")
        if not 1 <= min_context <= context:
            raise ConfigError(f"min context {min_context} must be in 1..{context}")
        self.kind, self.context, self.c, self.total, self.p = kind, context, min_context, total_steps, p

    def distribution(self, step: int) -> dict[int, float]:
        t, c = self.context, self.c
        if self.kind == "fixed" or c == t:
            return {t: 1.0}
        half = self.total / 2.0
        if self.kind == "progressive" and step < half:
            n = t - c + 1
            j = min(n, 1 + int(step * n // half)) if half > 0 else n
            return {v: 1.0 / j for v in range(c, c + j)}
        rest = (1.0 - self.p) / (t - c)
        dist = {v: rest for v in range(c, t)}
        dist[t] = self.p
        return dist

    def sample(self, rng: np.random.Generator, step: int) -> int:
        dist = self.distribution(step)
        values = np.fromiter(dist.keys(), dtype=np.int64)
        probs = np.fromiter(dist.values(), dtype=np.float64)
        return int(rng.choice(values, p=probs / probs.sum()))


# --------------------------------------------------------------------------- splits and stats
def split_episodes(n: int, val_ratio: float, seed: int) -> tuple[list[int], list[int]]:
    """Episode-level split. At least one validation episode when n >= 2 and val_ratio > 0."""
    if n == 0:
        raise ConfigError("the dataset holds no episodes")
    n_val = int(round(n * val_ratio))
    if val_ratio > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    else:
        n_val = 0
    perm = np.random.default_rng([int(seed), 12345]).permutation(n)
    return sorted(perm[n_val:].tolist()), sorted(perm[:n_val].tolist())


def dataset_schema(ds: Dataset) -> ObsSchema:
    """The observation schema `ds` stores (or, written before schemas were stored, the one its dims give)."""
    try:
        return ObsSchema.from_meta(ds.attrs)
    except ValueError as err:
        raise ConfigError(f"dataset {ds.path}: {err}") from None


def check_schema(ds: Dataset, keys: list[str]) -> ObsSchema:
    """The dataset's observation schema, after checking that its arrays `keys` have the per-frame shapes
    (and its cameras the dtype) the schema states."""
    schema = dataset_schema(ds)
    for key in keys:
        if key != "action" and key not in schema:
            raise ConfigError(f"dataset {ds.path}: its observation schema has no key {key!r} (it has "
                              f"{', '.join(schema.obs)})")
        want = schema.shape_of(key)
        dtype = schema[key].dtype if key != "action" and schema.is_rgb(key) else None
        arr = ds.array(key)
        if tuple(arr.shape[1:]) != tuple(want) or (dtype and str(arr.dtype) != dtype):
            raise ConfigError(f"dataset {ds.path} does not match its observation schema: data/{key} frames are "
                              f"{tuple(arr.shape[1:])} {arr.dtype}, the schema says {tuple(want)}"
                              f"{' ' + dtype if dtype else ''}")
    return schema


def check_dataset(ds: Dataset, needed: list[str], context: int, task: str | None) -> None:
    """Refuse a dataset that lacks a key the policy needs, whose arrays do not have the shapes and dtypes
    its observation schema states, of another task than `task`, or without an episode of `context` frames."""
    missing = [k for k in needed if k not in ds.keys]
    if missing:
        raise ConfigError(
            f"dataset {ds.path} lacks data/{', data/'.join(missing)}, which this policy needs "
            f"(it needs {', '.join(needed)}; the dataset has {', '.join(ds.keys) or 'nothing'})"
        )
    check_schema(ds, needed)
    if task is not None and ds.attrs.get("task") != task:
        raise ConfigError(f"--task {task} but dataset {ds.path} holds task {ds.attrs.get('task')!r}")
    longest = int(ds.episode_lengths().max()) if ds.n_episodes else 0
    if context > longest:
        raise ConfigError(
            f"context {context} is longer than every episode of {ds.path} (the longest has {longest} frames)"
        )


def lowdim_stats(ds: Dataset, episodes: list[int], keys: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for k in keys:
        arr = np.asarray(ds.array(k)[:], dtype=np.float32)
        rows = np.concatenate([np.arange(*ds.episode_range(i)) for i in episodes])
        vals = arr[rows]
        out[k] = (vals.min(axis=0), vals.max(axis=0))
    return out


# --------------------------------------------------------------------------- windows
RESIDENT_IMAGE_BYTES = 4 << 30  # image arrays up to this size (decompressed, all cameras) are held in memory


def resident_images(ds: Dataset, keys: list[str], limit: int = RESIDENT_IMAGE_BYTES) -> dict:
    """The image arrays `keys` of `ds`: read into memory once when together they fit in `limit` bytes,
    else the zarr arrays themselves (read per window)."""
    arrays = {k: ds.array(k) for k in keys}
    size = sum(int(np.prod(a.shape)) * a.dtype.itemsize for a in arrays.values())
    return {k: np.asarray(a[:]) for k, a in arrays.items()} if size <= limit else arrays


class WindowSource:
    """Windows over a set of episodes; `load` builds a numpy batch. `past_horizon` is the policy's
    T_p^past (`PolicyConfig.past_horizon`): a window of m frames is `Window.of(m, past_horizon)`, which
    is `PolicyConfig.window(m)`. `images`: the image arrays to read (`resident_images`; default the
    dataset's zarr arrays). Which keys are camera frames, and their size, is the dataset's observation
    schema (`check_schema`: a dataset whose arrays disagree with it is refused)."""

    def __init__(self, ds: Dataset, episodes: list[int], obs_keys: list[str], past_horizon: int,
                 crop: tuple[int, int] | None = None, image_emb: np.ndarray | None = None,
                 images: dict | None = None):
        self.ds = ds
        self.obs_keys = list(obs_keys)
        schema = check_schema(ds, self.obs_keys + ["action"])
        self.image_keys = [k for k in obs_keys if schema.is_rgb(k)]
        self.past_horizon = past_horizon
        self.crop = crop
        self.image_emb = image_emb  # all frames' cached image features, or None
        low = [k for k in obs_keys if not schema.is_rgb(k)] + ["action"]
        self.low = {k: np.asarray(ds.array(k)[:], dtype=np.float32) for k in low}
        if image_emb is not None:
            self.images = {}
        else:
            self.images = images if images is not None else {k: ds.array(k) for k in self.image_keys}
        starts, ends, ks = [], [], []
        for i in episodes:
            s, e = ds.episode_range(i)
            starts.append(np.full(e - s, s))
            ends.append(np.full(e - s, e))
            ks.append(np.arange(s, e))
        self.start = np.concatenate(starts) if starts else np.zeros(0, np.int64)
        self.end = np.concatenate(ends) if ends else np.zeros(0, np.int64)
        self.k = np.concatenate(ks) if ks else np.zeros(0, np.int64)
        if self.image_keys and image_emb is None:
            self.image_hw = tuple(schema.image_shape[:2])

    def __len__(self) -> int:
        return len(self.k)

    def draw(self, rng: np.random.Generator, batch: int, m: int, random_crop: bool) -> dict:
        """A batch spec: which windows, and the crop offsets of every (window, frame, camera)."""
        idx = rng.integers(0, len(self), size=batch)
        offsets = None
        if random_crop and self.image_keys and self.image_emb is None and self.crop is not None:
            h, w = self.image_hw
            ch, cw = self.crop
            offsets = np.stack([rng.integers(0, h - ch + 1, size=(batch, m, len(self.image_keys))),
                                rng.integers(0, w - cw + 1, size=(batch, m, len(self.image_keys)))], axis=-1)
        return {"idx": idx, "m": m, "offsets": offsets}

    def load(self, spec: dict) -> dict:
        idx, m, offsets = spec["idx"], spec["m"], spec["offsets"]
        window = Window.of(m, self.past_horizon)
        b = len(idx)
        k, s, last = self.k[idx], self.start[idx], self.end[idx] - 1
        obs_rows = window.obs_rows(k, s, last)  # b x m
        act_rows = window.action_rows(k, s, last)  # b x L
        out = {"past": window.past, "action": self.low["action"][act_rows]}
        for key in self.obs_keys:
            if key in self.low:
                out[key] = self.low[key][obs_rows]
        if self.image_emb is not None and self.image_keys:
            out["image_emb"] = self.image_emb[obs_rows]
        for c, key in enumerate(self.image_keys if self.image_emb is None else []):
            arr = self.images[key]
            h, w = self.image_hw
            ch, cw = self.crop if self.crop else (h, w)
            frames = np.empty((b, m, ch, cw, 3), dtype=np.uint8)
            for i in range(b):
                lo, hi = int(obs_rows[i, 0]), int(obs_rows[i, -1]) + 1
                chunk = np.asarray(arr[lo:hi])[obs_rows[i] - lo]  # only the frames this window needs
                for j in range(m):
                    if offsets is None:
                        top, left = center_crop_offsets(h, w, ch, cw)
                    else:
                        top, left = offsets[i, j, c]
                    frames[i, j] = chunk[j, top : top + ch, left : left + cw]
            out[key] = frames
        return out


class BatchLoader:
    """Step i's batch on this rank: context length m (shared by all ranks), windows and crops (per rank),
    each a pure function of (seed, step); with `workers` threads, the next batches load ahead."""

    def __init__(self, src: "WindowSource", cfg, rank: int = 0, world: int = 1):
        tc, pc = cfg.train, cfg.policy
        self.src, self.tc, self.rank = src, tc, rank
        self.per_rank = tc.batch_size // world
        self.random_crop = not tc.freeze_encoder
        self.schedule = HistorySchedule(tc.history, pc.context, pc.min_context, tc.steps, tc.sprinkle_p)
        self.pool = ThreadPoolExecutor(tc.workers) if tc.workers > 0 else None
        self.pending: deque = deque()

    def spec(self, step: int) -> dict:
        m = self.schedule.sample(step_rng(self.tc.seed, step, STREAM_HISTORY), step)
        return self.src.draw(step_rng(self.tc.seed, step, STREAM_BATCH, self.rank), self.per_rank, m, self.random_crop)

    def batch(self, step: int) -> dict:
        if self.pool is None:
            return self.src.load(self.spec(step))
        pending = self.pending
        while len(pending) < self.tc.workers + 1 and (not pending or pending[-1][0] + 1 < self.tc.steps):
            s = pending[-1][0] + 1 if pending else step
            pending.append((s, self.pool.submit(lambda s=s: self.src.load(self.spec(s)))))
        s, fut = pending.popleft()
        assert s == step
        return fut.result()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)


def to_torch(batch: dict, device: torch.device) -> dict:
    out = {}
    for k, v in batch.items():
        out[k] = torch.from_numpy(np.ascontiguousarray(v)).to(device) if isinstance(v, np.ndarray) else v
    return out


# --------------------------------------------------------------------------- embedding cache
def encoder_hash(policy) -> str:
    """sha256 over the encoder's weights (names, shapes, bytes) and the crop it embeds with."""
    h = hashlib.sha256()
    h.update(json.dumps({"crop": list(policy.crop), "cameras": policy.cameras,
                         "stride": policy.cfg.trunk_stride}).encode())
    for name, t in sorted(policy.encoder.state_dict().items()):
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def cache_path(dataset_path: Path, enc_hash: str) -> Path:
    return Path(dataset_path).parent / f"{Path(dataset_path).name}.lcdp-emb" / f"{enc_hash[:20]}.safetensors"


def _dataset_fingerprint(ds: Dataset) -> str:
    return hashlib.sha256(ds.episode_ends.astype(np.int64).tobytes()).hexdigest()[:20]


@torch.no_grad()
def compute_image_embeddings(policy, ds: Dataset, device: torch.device, chunk: int = 64,
                             progress: Callable[[int, int], None] | None = None) -> np.ndarray:
    """Center-cropped image features of every frame of the dataset (n_frames x image_feature_dim)."""
    policy.encoder.eval()
    n = ds.n_frames
    out = np.empty((n, policy.image_feature_dim), dtype=np.float32)
    ch, cw = policy.crop
    arrays = {k: ds.array(k) for k in policy.schema.rgb_keys}
    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        imgs = {}
        for key, arr in arrays.items():
            x = np.asarray(arr[lo:hi])
            h, w = x.shape[1:3]
            top, left = center_crop_offsets(h, w, ch, cw)
            imgs[key] = torch.from_numpy(np.ascontiguousarray(x[:, top : top + ch, left : left + cw])).to(device)
        out[lo:hi] = policy.image_features(imgs).float().cpu().numpy()
        if progress:
            progress(hi, n)
    return out


def load_or_build_cache(policy, ds: Dataset, device: torch.device, log=print, build: bool = True) -> tuple[np.ndarray, Path]:
    """Per-frame embeddings of a frozen encoder, cached beside the dataset keyed by its weights hash. Runs
    that need the same cache at once (a sweep's denoisers on one frozen encoder) build it once: the
    first holds a lock on it while it encodes, the others wait and then read what it wrote."""
    import fcntl

    enc_hash = encoder_hash(policy)
    path = cache_path(ds.path, enc_hash)
    fp = _dataset_fingerprint(ds)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_suffix(".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        emb = _read_cache(path, enc_hash, fp, (ds.n_frames, policy.image_feature_dim), log)
        if emb is not None:
            return emb, path
        if not build:
            raise FileNotFoundError(path)
        log(f"embedding cache: encoding {ds.n_frames} frames into {path}")
        began = time.time()
        emb = compute_image_embeddings(policy, ds, device)
        log(f"embedding cache: {ds.n_frames} frames encoded in {time.time() - began:.1f} s")
        from safetensors.numpy import save_file

        tmp = path.with_suffix(f".tmp{np.random.randint(1 << 30)}")
        save_file({"embeddings": emb}, str(tmp), metadata={"encoder_hash": enc_hash, "dataset": fp,
                                                            "format": "lcdp-embeddings/1"})
        tmp.replace(path)
    return emb, path


def _read_cache(path: Path, enc_hash: str, fingerprint: str, shape: tuple[int, int], log) -> np.ndarray | None:
    """The cached embeddings at `path` if they are those of this encoder and dataset, else None."""
    if not path.is_file():
        return None
    try:
        from safetensors import safe_open
        from safetensors.numpy import load_file

        with safe_open(str(path), "np") as f:
            meta = f.metadata() or {}
        if meta.get("encoder_hash") == enc_hash and meta.get("dataset") == fingerprint:
            emb = load_file(str(path))["embeddings"]
            if emb.shape == shape:
                log(f"embedding cache: using {path}")
                return emb
        log(f"embedding cache: {path} is stale (dataset or encoder changed); rebuilding")
    except Exception as err:  # a corrupt cache is rebuilt, not trusted
        log(f"embedding cache: {path} unreadable ({err}); rebuilding")
    return None
