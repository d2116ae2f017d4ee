"""The network of the paper (§IV, Fig. 1) over murmur's flat features.

Input: the flat features of `murmur_agent::Features::write_flat` (FLAT_LEN = 1167):
    [0:4)      s_ego   = [‖g−p‖, v_pref, ψ_ego, r]
    [4:11)     ego token = the robot's own observable state as a neighbour entry
    [11:235)   32 neighbour rows s_obs_j = [p̃x, p̃y, ṽx, ṽy, r_j, d_a, r_i+r_j], nearest first
    [235:267)  neighbour mask (1.0 valid row, 0.0 padding)
    [267:1167) occupancy feature exp(−d²/σ²), 30×30 row-major (row = y, col = x)

Parts (names as in the paper):
  * ViT: 25 patches of 6×6 → d, `vit_blocks` pre-LN transformer blocks with `vit_heads`
    heads, learned position embedding, global average pool → e_occ [B, d].
  * Neighbour self-attention: the neighbour rows followed by the ego token, each projected to d,
    one transformer block with `nbr_heads` heads and a key padding mask (padding rows are never
    attended to; the ego token always is) → e_obs = output at the ego token [B, d], and one
    encoding per neighbour h_j [B, K, d].
  * Observed state encoding enc = [s_ego (scaled), e_obs, e_occ]  → E = 2d + 4.
  * Message head ("what"): 3 FC over [enc, ego token] → 32 floats (tanh).
  * Link head ("whom"): 2 FC over [h_j, e_occ] → 2-way softmax per neighbour; p_link = p[1].
  * Message aggregator: 3 dense layers over [s_obs_j, m_j] → d, then one transformer block
    with `agg_heads` heads over [null token, messages] with a key padding mask; the output at the
    learned null token is e_comm [B, d] (well defined, and 0-message safe, when nothing arrived).
  * Actor: 3 FC over [enc, e_comm(received messages)] → 27 logits.
  * Critic (training only): 3 FC over [enc, e_comm(messages of ALL neighbours)] → V, through the
    same aggregator weights.

Attention is written out (no nn.MultiheadAttention) so that the legacy ONNX exporter produces
plain MatMul/Softmax with dynamic batch and neighbour axes; masks are additive −1e9, never −inf,
so no NaN can appear.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

FLAT_LEN = 1167
EGO_LEN = 4
OBS_LEN = 7
MAX_NEIGHBORS = 32
MAP_CELLS = 30
MSG_DIM = 32
NUM_ACTIONS = 27
FLAT_EGO, FLAT_EGO_TOKEN, FLAT_NEIGHBORS, FLAT_MASK, FLAT_OCCUPANCY = 0, 4, 11, 235, 267

# Fixed input scaling (part of the graph, so the Rust side feeds raw features). Distances in
# metres are divided by a typical scale so that inputs are O(1).
EGO_SCALE = (1 / 10.0, 1.0, 1 / math.pi, 1.0)  # goal distance, v_pref, ψ, r
OBS_SCALE = (1 / 4.0, 1 / 4.0, 1.0, 1.0, 1.0, 1 / 4.0, 1.0)  # p̃x p̃y ṽx ṽy r_j d_a r_i+r_j


@dataclass(frozen=True)
class NetSize:
    """Width and depth. `small` trains on 2 shared CPU cores; `paper` is the paper's size."""

    d: int = 64
    vit_blocks: int = 1
    vit_heads: int = 8
    nbr_heads: int = 4
    agg_heads: int = 4
    hidden: int = 128  # actor / critic / message / link hidden width
    mlp_ratio: int = 2  # transformer feed-forward width = mlp_ratio * d

    def to_dict(self) -> dict:
        return asdict(self)


SIZES = {
    # d=64, 1 block; head width 8 in the ViT and 16 in the neighbour attention, as in `paper`.
    "small": NetSize(d=64, vit_blocks=1, vit_heads=8, nbr_heads=4, agg_heads=4, hidden=128),
    # Paper: 128-d, 2 ViT blocks with 16 heads; neighbour attention "10 heads" is not a divisor
    # of 128, we use 8 (the nearest divisor, head width 16); the aggregator uses 8 as well.
    "paper": NetSize(d=128, vit_blocks=2, vit_heads=16, nbr_heads=8, agg_heads=8, hidden=256),
}


class Attention(nn.Module):
    """Multi-head self-attention with an optional key validity mask [B, S] (1 = attend)."""

    def __init__(self, d: int, heads: int):
        super().__init__()
        assert d % heads == 0, f"d={d} not divisible by heads={heads}"
        self.h, self.dh = heads, d // heads
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)

    def forward(self, x: torch.Tensor, key_valid: torch.Tensor | None = None,
                key_bias: torch.Tensor | None = None) -> torch.Tensor:
        """`key_bias` [B, S] is added to every query's score of that key (training only: the
        relaxed link gate of imitate.py adds log p_link, so a half-open link counts half)."""
        b, s = x.shape[0], x.shape[1]
        qkv = self.qkv(x).reshape(b, s, 3, self.h, self.dh).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]  # [B, h, S, dh]
        att = torch.matmul(q, k.transpose(-1, -2)) * (1.0 / math.sqrt(self.dh))
        bias = self.score_bias(key_valid, key_bias)
        if bias is not None:
            att = att + bias
        y = torch.matmul(torch.softmax(att, dim=-1), v)
        return self.out(y.transpose(1, 2).reshape(b, s, self.h * self.dh))

    @staticmethod
    def score_bias(key_valid: torch.Tensor | None, key_bias: torch.Tensor | None) -> torch.Tensor | None:
        """What every query adds to its score of each key [B, 1, 1, S]: -1e9 for an invalid key
        (its weight is then exactly 0), plus the key bias. (Not F.scaled_dot_product_attention:
        at these sizes its CPU kernel, backward included, was slower than the plain matmuls.)"""
        bias = None
        if key_valid is not None:
            bias = ((key_valid - 1.0) * 1e9)[:, None, None, :]
        if key_bias is not None:
            bias = key_bias[:, None, None, :] if bias is None else bias + key_bias[:, None, None, :]
        return bias

    def first(self, x: torch.Tensor, key_valid: torch.Tensor | None = None,
              key_bias: torch.Tensor | None = None) -> torch.Tensor:
        """`forward(x, ...)[:, 0]` [B, d] with only the first query computed: a reader of one
        token (the aggregator's null token) pays O(S) instead of O(S^2), and the query and
        output projections of the other S - 1 tokens are never made."""
        b, s = x.shape[0], x.shape[1]
        d = self.h * self.dh
        w, bias = self.qkv.weight, self.qkv.bias
        q = F.linear(x[:, 0], w[:d], bias[:d]).reshape(b, self.h, 1, self.dh)
        kv = F.linear(x, w[d:], bias[d:]).reshape(b, s, 2, self.h, self.dh).permute(2, 0, 3, 1, 4)
        att = torch.matmul(q, kv[0].transpose(-1, -2)) * (1.0 / math.sqrt(self.dh))  # [B, h, 1, S]
        bias = self.score_bias(key_valid, key_bias)
        if bias is not None:
            att = att + bias
        y = torch.matmul(torch.softmax(att, dim=-1), kv[1])
        return self.out(y.reshape(b, d))


class Block(nn.Module):
    """Pre-LN transformer block."""

    def __init__(self, d: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = Attention(d, heads)
        self.mlp = nn.Sequential(nn.Linear(d, mlp_ratio * d), nn.GELU(), nn.Linear(mlp_ratio * d, d))

    def forward(self, x, key_valid=None, key_bias=None):
        x = x + self.attn(self.ln1(x), key_valid, key_bias)
        return x + self.mlp(self.ln2(x))

    def first(self, x, key_valid=None, key_bias=None):
        """`forward(x, ...)[:, 0]`: attention reads every token but the residual, the
        layer norms and the MLP act per token, so only token 0's path is needed."""
        x0 = x[:, 0] + self.attn.first(self.ln1(x), key_valid, key_bias)
        return x0 + self.mlp(self.ln2(x0))


def mlp(sizes, last_std=None):
    layers = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        layers.append(lin)
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if last_std is not None:
        nn.init.orthogonal_(layers[-1].weight, last_std)
        nn.init.zeros_(layers[-1].bias)
    return nn.Sequential(*layers)


class ViT(nn.Module):
    def __init__(self, size: NetSize):
        super().__init__()
        d = size.d
        self.patch = nn.Linear(36, d)
        self.pos = nn.Parameter(torch.randn(1, 25, d) * 0.02)
        self.blocks = nn.ModuleList([Block(d, size.vit_heads, size.mlp_ratio) for _ in range(size.vit_blocks)])
        self.ln = nn.LayerNorm(d)

    def forward(self, occ: torch.Tensor) -> torch.Tensor:  # occ [B, 900]
        b = occ.shape[0]
        p = occ.reshape(b, 5, 6, 5, 6).permute(0, 1, 3, 2, 4).reshape(b, 25, 36)
        x = self.patch(p) + self.pos
        for blk in self.blocks:
            x = blk(x)
        return self.ln(x).mean(dim=1)


class Net(nn.Module):
    """All parts; `encode`, `aggregate`, `actor_logits`, `value` are the pieces PPO and the
    ONNX wrappers call."""

    def __init__(self, size: NetSize = SIZES["small"]):
        super().__init__()
        self.size = size
        d, h = size.d, size.hidden
        self.register_buffer("ego_scale", torch.tensor(EGO_SCALE, dtype=torch.float32))
        self.register_buffer("obs_scale", torch.tensor(OBS_SCALE, dtype=torch.float32))
        self.vit = ViT(size)
        self.nbr_embed = nn.Linear(OBS_LEN, d)
        self.ego_type = nn.Parameter(torch.zeros(1, 1, d))  # marks the ego token
        self.nbr_block = Block(d, size.nbr_heads, size.mlp_ratio)
        self.nbr_ln = nn.LayerNorm(d)
        self.enc_dim = EGO_LEN + 2 * d
        self.message = nn.Sequential(mlp([self.enc_dim + OBS_LEN, h, h, MSG_DIM]), nn.Tanh())
        self.link = mlp([2 * d, h, 2], last_std=0.01)
        self.agg_in = mlp([OBS_LEN + MSG_DIM, d, d, d])
        self.agg_null = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.agg_block = Block(d, size.agg_heads, size.mlp_ratio)
        self.agg_ln = nn.LayerNorm(d)
        self.actor = mlp([self.enc_dim + d, h, h, NUM_ACTIONS], last_std=0.01)
        self.critic = mlp([self.enc_dim + d, h, h, 1], last_std=1.0)

    # ---- pieces -------------------------------------------------------------------------
    def split(self, flat: torch.Tensor, k: int = MAX_NEIGHBORS):
        """Views of the flat features; `k` truncates the neighbour slots (exact when every
        row has at most k neighbours, since padding is masked)."""
        ego = flat[:, FLAT_EGO:FLAT_EGO_TOKEN]
        ego_tok = flat[:, FLAT_EGO_TOKEN:FLAT_NEIGHBORS]
        nbr = flat[:, FLAT_NEIGHBORS:FLAT_MASK].reshape(-1, MAX_NEIGHBORS, OBS_LEN)[:, :k]
        mask = flat[:, FLAT_MASK:FLAT_OCCUPANCY][:, :k]
        occ = flat[:, FLAT_OCCUPANCY:]
        return ego, ego_tok, nbr, mask, occ

    def occ_encode(self, occ: torch.Tensor, skip_empty: bool = False) -> torch.Tensor:
        """ViT; with `skip_empty`, rows whose crop is all free share one evaluation of the
        all-zero crop (exact: the ViT is a function of the crop alone)."""
        if not skip_empty:
            return self.vit(occ)
        nonzero = occ.abs().sum(dim=1) > 0
        zero_code = self.vit(torch.zeros(1, occ.shape[1], dtype=occ.dtype, device=occ.device))
        out = zero_code.expand(occ.shape[0], -1)
        if bool(nonzero.any()):
            idx = nonzero.nonzero(as_tuple=True)[0]
            out = out.index_put((idx,), self.vit(occ[idx]))
        return out

    def encode(self, flat: torch.Tensor, k: int = MAX_NEIGHBORS, skip_empty: bool = False):
        """Returns (enc [B, E], message [B, 32], link_logits [B, k, 2], nbr [B, k, 7] raw,
        mask [B, k])."""
        ego, ego_tok, nbr, mask, occ = self.split(flat, k)
        e_occ = self.occ_encode(occ, skip_empty)
        tokens = torch.cat([nbr * self.obs_scale, (ego_tok * self.obs_scale).unsqueeze(1)], dim=1)
        x = self.nbr_embed(tokens)
        x = torch.cat([x[:, :-1], x[:, -1:] + self.ego_type], dim=1)
        valid = torch.cat([mask, torch.ones_like(mask[:, :1])], dim=1)
        x = self.nbr_ln(self.nbr_block(x, valid))
        e_obs, h_nbr = x[:, -1], x[:, :-1]
        enc = torch.cat([ego * self.ego_scale, e_obs, e_occ], dim=1)
        message = self.message(torch.cat([enc, ego_tok * self.obs_scale], dim=1))
        link_logits = self.link_logits(h_nbr, e_occ)
        return enc, message, link_logits, nbr, mask

    def link_logits(self, h_nbr: torch.Tensor, e_occ: torch.Tensor) -> torch.Tensor:
        """The link head on [h_nbr_k, e_occ] per slot [B, k, 2]. Its first layer is split by
        input, so the e_occ half is computed once per row instead of once per slot (the
        same function as `self.link` on the concatenation, without building it)."""
        first, rest = self.link[0], self.link[1:]
        d = h_nbr.shape[2]
        w = first.weight
        hidden = F.linear(h_nbr, w[:, :d]) + F.linear(e_occ, w[:, d:], first.bias).unsqueeze(1)
        return rest(hidden)

    def aggregate(self, nbr: torch.Tensor, msgs: torch.Tensor, msg_mask: torch.Tensor,
                  msg_bias: torch.Tensor | None = None, skip_silent: bool = False) -> torch.Tensor:
        """e_comm from [s_obs_j, m_j] of the neighbours with msg_mask 1 (nbr raw [B,K,7],
        msgs [B,K,32], msg_mask [B,K]); `msg_bias` [B,K] is an optional additive attention
        bias per message (the relaxed link gate of imitate.py). e_comm is the null token's
        output, so only its query is computed (`Block.first`). With `skip_silent`, rows that
        hear nobody share one evaluation of the null token alone (exact: masked keys weigh
        exactly 0), which is most rows of a policy that seldom asks; training only, since
        the data-dependent row split does not belong in the exported graph."""
        if skip_silent:
            heard = msg_mask.sum(dim=1) > 0
            silent = self.agg_ln(self.agg_block.first(self.agg_null, torch.ones(1, 1, dtype=msg_mask.dtype,
                                                                                 device=msg_mask.device)))
            out = silent.expand(nbr.shape[0], -1)
            if bool(heard.any()):
                idx = heard.nonzero(as_tuple=True)[0]
                b = None if msg_bias is None else msg_bias[idx]
                out = out.index_put((idx,), self.aggregate(nbr[idx], msgs[idx], msg_mask[idx], b))
            return out
        x = self.agg_in(torch.cat([nbr * self.obs_scale, msgs], dim=2))
        null = self.agg_null.expand(x.shape[0], -1, -1)
        x = torch.cat([null, x], dim=1)
        valid = torch.cat([torch.ones_like(msg_mask[:, :1]), msg_mask], dim=1)
        bias = None if msg_bias is None else torch.cat([torch.zeros_like(msg_bias[:, :1]), msg_bias], dim=1)
        return self.agg_ln(self.agg_block.first(x, valid, bias))

    def actor_logits(self, enc, nbr, msgs, msg_mask, msg_bias=None, skip_silent: bool = False):
        return self.actor(torch.cat([enc, self.aggregate(nbr, msgs, msg_mask, msg_bias, skip_silent)], dim=1))

    def value(self, enc, nbr, msgs, all_mask, skip_silent: bool = False):
        return self.critic(torch.cat([enc, self.aggregate(nbr, msgs, all_mask, skip_silent=skip_silent)],
                                     dim=1)).squeeze(1)


# ---- ONNX wrappers (the deployed contract, see export.py / MODEL.md) --------------------------
class EncoderGraph(nn.Module):
    """flat [B, 1167] → message [B, 32], link_prob [B, 32] (0 on padding slots), encoding [B, E]."""

    def __init__(self, net: Net):
        super().__init__()
        self.net = net

    def forward(self, flat):
        enc, message, link_logits, _, mask = self.net.encode(flat)
        link_prob = torch.softmax(link_logits, dim=-1)[..., 1] * mask
        return message, link_prob, enc


class ActorGraph(nn.Module):
    """encoding [B, E], nbr [B, K, 7], messages [B, K, 32], msg_mask [B, K] → logits [B, 27]."""

    def __init__(self, net: Net):
        super().__init__()
        self.net = net

    def forward(self, encoding, nbr, messages, msg_mask):
        return self.net.actor_logits(encoding, nbr, messages, msg_mask)


def param_count(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())
