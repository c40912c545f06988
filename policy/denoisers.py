"""The three denoisers behind one interface.

    denoiser(sample, timesteps, frames) -> predicted noise, same shape as sample

sample: B x L x A noisy (normalised) action chunk, L a multiple of 4; timesteps: B diffusion steps;
frames: B x m x D per-frame embeddings, oldest first, newest last (m <= T_o).

* `unet_film`   1-D conditional UNet (Janner et al. / Diffusion Policy layout: three resolutions, two
  residual blocks each, two down- and up-samplings). Every residual block is FiLM-modulated (scale and
  bias) by one global vector = [flattened T_o frame embeddings, diffusion-step embedding]. Variable
  history: frames older than the m given ones are filled with one learned "missing frame" vector
  (`missing_frame`, D numbers), so the conditioning keeps its T_o x D size and the network can tell a
  truncated history from a real one (episode-start padding repeats the first real frame instead).
* `unet_xattn`  the same UNet without FiLM; after every residual block a transformer-style block
  cross-attends from the UNet's time positions to the conditioning tokens (one per observation frame:
  the frame embedding projected to `token_dim` plus a sinusoidal encoding of the frame's age; and one
  token for the diffusion step), followed by a feed-forward layer. Any m works: m + 1 tokens.
* `dit`         a transformer decoder over the action chunk (learned positions indexed relative to the
  current action, so a shorter past keeps the same positions for the same time offsets), each layer
  self-attends over the chunk *without* a causal mask and cross-attends to the same tokens.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import PolicyConfig


def sinusoidal(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of a 1-D tensor of positions/steps -> len(x) x dim."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=x.device, dtype=torch.float32) / max(half - 1, 1))
    args = x.to(torch.float32)[:, None] * freqs[None]
    emb = torch.cat([args.sin(), args.cos()], dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class StepEmbedding(nn.Module):
    def __init__(self, dim: int, out_dim: int | None = None):
        super().__init__()
        self.dim = dim
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, out_dim or dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(sinusoidal(t, self.dim))


class ConvBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int):
        super().__init__(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish())


class ResBlock(nn.Module):
    """Two conv blocks with a residual; FiLM from `cond` between them when cond_dim is given."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int, cond_dim: int | None):
        super().__init__()
        self.block1 = ConvBlock(c_in, c_out, kernel, groups)
        self.block2 = ConvBlock(c_out, c_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out)) if cond_dim else None
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
        h = self.block1(x)
        if self.film is not None:
            scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
            h = scale * h + bias
        return self.block2(h) + self.skip(x)


class CrossAttnBlock(nn.Module):
    """x (B x C x L) attends to tokens (B x N x token_dim); then a feed-forward layer. Pre-norm.

    The tokens are first projected to this layer's width C (as the paper describes: "each of these
    embeddings are individually projected to intermediate UNet layer dimensions, and cross attended").
    """

    def __init__(self, channels: int, token_dim: int, heads: int, ff_mult: int):
        super().__init__()
        self.token_proj = nn.Linear(token_dim, channels)
        self.norm1 = nn.LayerNorm(channels)
        self.attn = nn.MultiheadAttention(channels, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(channels)
        self.ff = nn.Sequential(nn.Linear(channels, ff_mult * channels), nn.GELU(), nn.Linear(ff_mult * channels, channels))

    def forward(self, x: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        h = x.transpose(1, 2)
        q = self.norm1(h)
        kv = self.token_proj(tokens)
        h = h + self.attn(q, kv, kv, need_weights=False)[0]
        h = h + self.ff(self.norm2(h))
        return h.transpose(1, 2)


class UNet1D(nn.Module):
    def __init__(self, cfg: PolicyConfig, action_dim: int, frame_dim: int, film: bool):
        super().__init__()
        self.film_mode = film
        self.context = cfg.context
        dims = list(cfg.down_dims)
        k, g = cfg.kernel_size, cfg.n_groups
        if film:
            self.step_embed = StepEmbedding(cfg.step_embed_dim)
            cond_dim = cfg.step_embed_dim + cfg.context * frame_dim
            self.missing_frame = nn.Parameter(torch.zeros(frame_dim))
            token_dim = None
        else:
            cond_dim = None
            token_dim = cfg.token_dim
            self.step_embed = StepEmbedding(cfg.step_embed_dim, token_dim)
            self.frame_proj = nn.Linear(frame_dim, token_dim)
            self.step_type = nn.Parameter(torch.zeros(token_dim))

        def block(c_in, c_out):
            return ResBlock(c_in, c_out, k, g, cond_dim)

        def attn(c):
            return CrossAttnBlock(c, token_dim, cfg.attn_heads, cfg.ff_mult) if not film else None

        chans = [action_dim, *dims]
        self.down = nn.ModuleList()
        for i in range(len(dims)):
            last = i == len(dims) - 1
            self.down.append(nn.ModuleList([
                block(chans[i], chans[i + 1]), _opt(attn(chans[i + 1])),
                block(chans[i + 1], chans[i + 1]), _opt(attn(chans[i + 1])),
                nn.Identity() if last else nn.Conv1d(chans[i + 1], chans[i + 1], 3, 2, 1),
            ]))
        self.mid = nn.ModuleList([block(dims[-1], dims[-1]), _opt(attn(dims[-1])), block(dims[-1], dims[-1]), _opt(attn(dims[-1]))])
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(list(zip(dims[:-1], dims[1:]))):
            self.up.append(nn.ModuleList([
                block(2 * c_out, c_in), _opt(attn(c_in)),
                block(c_in, c_in), _opt(attn(c_in)),
                nn.ConvTranspose1d(c_in, c_in, 4, 2, 1),
            ]))
        self.final = nn.Sequential(ConvBlock(dims[0], dims[0], k, g), nn.Conv1d(dims[0], action_dim, 1))

    def _conditioning(self, timesteps: torch.Tensor, frames: torch.Tensor):
        b, m, d = frames.shape
        if self.film_mode:
            if m > self.context:
                raise ValueError(f"got {m} frames, the FiLM UNet was built for at most {self.context}")
            pad = self.missing_frame.expand(b, self.context - m, d)
            cond = torch.cat([pad, frames], dim=1).reshape(b, self.context * d)
            # keep missing_frame in the graph when m == T_o (DDP needs every parameter used)
            cond = cond + 0.0 * self.missing_frame.sum()
            return torch.cat([cond, self.step_embed(timesteps)], dim=-1), None
        age = torch.arange(m - 1, -1, -1, device=frames.device)
        obs_tokens = self.frame_proj(frames) + sinusoidal(age, self.frame_proj.out_features)[None]
        step_token = (self.step_embed(timesteps) + self.step_type)[:, None]
        return None, torch.cat([step_token, obs_tokens], dim=1)

    def forward(self, sample: torch.Tensor, timesteps: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
        if sample.shape[1] % 4:
            raise ValueError(f"the UNet needs a chunk length that is a multiple of 4, got {sample.shape[1]}")
        cond, tokens = self._conditioning(timesteps, frames)
        x = sample.transpose(1, 2)

        def run(res, at, x):
            x = res(x, cond)
            return at(x, tokens) if isinstance(at, CrossAttnBlock) else x

        skips = []
        for r1, a1, r2, a2, down in self.down:
            x = run(r2, a2, run(r1, a1, x))
            skips.append(x)
            x = down(x)
        r1, a1, r2, a2 = self.mid
        x = run(r2, a2, run(r1, a1, x))
        for r1, a1, r2, a2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(run(r2, a2, run(r1, a1, x)))
        return self.final(x).transpose(1, 2)


def _opt(m: nn.Module | None) -> nn.Module:
    return nn.Identity() if m is None else m


class DiT(nn.Module):
    """Transformer decoder denoiser: non-causal self-attention over the chunk, cross-attention to tokens."""

    def __init__(self, cfg: PolicyConfig, action_dim: int, frame_dim: int):
        super().__init__()
        d = cfg.dit_dim
        self.max_past = cfg.past_horizon
        self.max_future = cfg.max_horizon - 1  # generous: future length is at most L(P) - P <= 17
        self.in_proj = nn.Linear(action_dim, d)
        self.pos = nn.Parameter(torch.zeros(self.max_past + self.max_future, d))
        nn.init.normal_(self.pos, std=0.02)
        self.step_embed = StepEmbedding(d)
        self.frame_proj = nn.Linear(frame_dim, d)
        self.step_type = nn.Parameter(torch.zeros(d))
        self.layers = nn.ModuleList([
            nn.TransformerDecoderLayer(d, cfg.dit_heads, cfg.ff_mult * d, dropout=0.0, activation="gelu",
                                       batch_first=True, norm_first=True)
            for _ in range(cfg.dit_layers)
        ])
        self.norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, action_dim)

    def forward(self, sample: torch.Tensor, timesteps: torch.Tensor, frames: torch.Tensor, past: int) -> torch.Tensor:
        b, length, _ = sample.shape
        start = self.max_past - past
        if start < 0 or start + length > self.pos.shape[0]:
            raise ValueError(f"chunk of {length} with {past} past actions exceeds the DiT's positions")
        x = self.in_proj(sample) + self.pos[start : start + length][None]
        m = frames.shape[1]
        age = torch.arange(m - 1, -1, -1, device=frames.device)
        d = x.shape[-1]
        tokens = torch.cat([(self.step_embed(timesteps) + self.step_type)[:, None],
                            self.frame_proj(frames) + sinusoidal(age, d)[None]], dim=1)
        for layer in self.layers:
            x = layer(x, tokens)  # no tgt_mask: every chunk element sees every other
        return self.out(self.norm(x))


def build_denoiser(cfg: PolicyConfig, action_dim: int, frame_dim: int) -> nn.Module:
    if cfg.arch == "unet_film":
        return UNet1D(cfg, action_dim, frame_dim, film=True)
    if cfg.arch == "unet_xattn":
        return UNet1D(cfg, action_dim, frame_dim, film=False)
    if cfg.arch == "dit":
        return DiT(cfg, action_dim, frame_dim)
    raise ValueError(f"unknown arch {cfg.arch!r}")
