"""Action-conditioned Neural Relational Inference: MLP encoder, MLP and GRU decoders.

One file (about 780 lines): the encoder and both decoders are built of the same pair
layers and message passing (``PairLinear``, ``EdgeMessages``) whose shortcuts the
fast-path tests check against one plain computation; the rollout continuation
(``start_rollout``) reuses the decoders' steps.

After Kipf et al. (2018), with these differences:

* every node input carries the actuation of all F fingers; the step that
  predicts frame t+1 from frame t reads ``actions[:, t+1]`` (see
  :func:`smgraph.models.base.step_actions`);
* dropout and Gumbel noise follow ``self.training``: in eval mode the inferred
  edges are the deterministic one-hot argmax of the logits (``hard_eval``);
* relation indices are (senders, receivers) index tensors for the N at hand,
  and the first layer of every pair MLP is factorised per node
  (W [h_s; h_r] = W_s h_s + W_r h_r), so a gather costs O(E H), not O(E N H);
* with one-hot edges (eval, or true edges) messages are computed only on the
  edges of each type (exactly equal to the dense sum, at 1/K of the cost);
* the GRU decoder's first step, from a zero hidden state, computes one message
  per edge type instead of one per edge (:meth:`EdgeMessages.flat_zero`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from smgraph.graph import edge2node, edges_to_labels, fully_connected
from smgraph.models.base import (
    DynamicsModel,
    ModelConfig,
    ModelInput,
    ModelOutput,
    node_states,
    step_actions,
    zero_output_layer,
)

if TYPE_CHECKING:  # nri_inference builds on this module: imported when first used
    from smgraph.models.nri_inference import RNNInference

__all__ = [
    "EdgeGroups",
    "EdgeMessages",
    "Linear",
    "MLPDecoder",
    "MLPEncoder",
    "NRIModel",
    "NRIRolloutStart",
    "PairLinear",
    "RNNDecoder",
    "gumbel_softmax",
]


def gumbel_softmax(logits: Tensor, tau: float, hard: bool = False) -> Tensor:
    """Gumbel-softmax sample over the last axis: [..., K] -> [..., K].

    ``hard`` returns a one-hot sample with the straight-through gradient of the soft one.
    """
    gumbels = -torch.empty_like(logits).exponential_().log()
    y = torch.softmax((logits + gumbels) / tau, dim=-1)
    if not hard:
        return y
    one_hot = F.one_hot(y.argmax(-1), logits.shape[-1]).to(y.dtype)
    return one_hot - y.detach() + y


class Linear(nn.Module):
    """Affine map [..., n_in] -> [..., n_out] with the weight stored [n_in, n_out].

    Same function and initialisation as ``nn.Linear``; the input-major layout feeds
    ``addmm`` without a transpose, which is faster for the few-row products of a
    single-hand rollout.
    """

    def __init__(self, n_in: int, n_out: int, bias: bool = True) -> None:
        super().__init__()
        ref = nn.Linear(n_in, n_out, bias=bias)
        self.weight = nn.Parameter(ref.weight.detach().T.contiguous())
        self.bias = nn.Parameter(ref.bias.detach().clone()) if bias else None

    def forward(self, x: Tensor) -> Tensor:
        if x.ndim == 2:
            return x @ self.weight if self.bias is None else torch.addmm(self.bias, x, self.weight)
        flat = x.reshape(-1, x.shape[-1])
        y = flat @ self.weight if self.bias is None else torch.addmm(self.bias, flat, self.weight)
        return y.view(*x.shape[:-1], self.weight.shape[1])


class PairLinear(nn.Module):
    """First layer of an edge MLP on cat(h[senders], h[receivers], extra), factorised per node.

    W [h_s; h_r; e] + b = (h W_s)[senders] + (h W_r)[receivers] + e W_e + b:
    the node products cost O(N H^2) and the gathers O(E H), instead of O(E H^2).
    ``forward(h [B, N, n_node], senders [E], receivers [E], extra [B, E, n_edge])``
    returns [B, E, n_out].
    """

    def __init__(self, n_node: int, n_out: int, n_edge: int = 0) -> None:
        super().__init__()
        ref = nn.Linear(2 * n_node + n_edge, n_out)
        w = ref.weight.detach().T  # [2*n_node + n_edge, n_out]
        self.n_out = n_out
        self.weight_nodes = nn.Parameter(
            torch.cat([w[:n_node], w[n_node : 2 * n_node]], dim=1).contiguous()
        )  # [n_node, 2*n_out]: sender half | receiver half
        self.weight_edge = nn.Parameter(w[2 * n_node :].contiguous()) if n_edge else None
        self.bias = nn.Parameter(ref.bias.detach().clone())

    def node_products(self, h: Tensor) -> tuple[Tensor, Tensor]:
        """(h W_s + b, h W_r): two [B, N, n_out] tensors."""
        both = (h.reshape(-1, h.shape[-1]) @ self.weight_nodes).view(*h.shape[:-1], -1)
        ps, pr = both.split(self.n_out, dim=-1)
        return ps + self.bias, pr

    def forward(
        self, h: Tensor, senders: Tensor, receivers: Tensor, extra: Tensor | None = None
    ) -> Tensor:
        ps, pr = self.node_products(h)
        pre = ps.index_select(1, senders) + pr.index_select(1, receivers)
        if extra is not None:
            if self.weight_edge is None:
                raise ValueError("PairLinear built with n_edge=0 got edge features")
            pre = pre + (extra.reshape(-1, extra.shape[-1]) @ self.weight_edge).view_as(pre)
        return pre


class _MLP(nn.Module):
    """NRI's two-layer ELU MLP with dropout and optional batch norm: [..., n_in] -> [..., n_out].

    With ``pairs`` the first layer is a :class:`PairLinear` over (node features, edge
    extra) and ``forward(h, senders, receivers, extra)`` returns edge features.
    """

    def __init__(
        self,
        n_in: int,
        n_hid: int,
        n_out: int,
        dropout: float,
        batchnorm: bool,
        pairs: bool = False,
        n_edge: int = 0,
    ) -> None:
        super().__init__()
        self.fc1: Linear | PairLinear = (
            PairLinear(n_in, n_hid, n_edge) if pairs else Linear(n_in, n_hid)
        )
        self.fc2 = Linear(n_hid, n_out)
        self.drop = nn.Dropout(dropout)
        self.bn = nn.BatchNorm1d(n_out) if batchnorm else None
        for param in (*self.fc1.parameters(), *self.fc2.parameters()):
            if param.ndim == 2:
                nn.init.xavier_normal_(param)
            else:
                nn.init.constant_(param, 0.1)

    def forward(self, *args: Tensor | None) -> Tensor:
        x = self.drop(F.elu(self.fc1(*args)))
        x = F.elu(self.fc2(x))
        if self.bn is not None:
            shape = x.shape
            x = self.bn(x.reshape(-1, shape[-1])).reshape(shape)
        return x


class MLPEncoder(nn.Module):
    """NRI factor-graph MLP encoder: node features [B, N, n_in] -> edge logits [B, E, K].

    node -> edge -> node -> edge, with a skip connection of the first edge embedding.
    """

    def __init__(
        self, n_in: int, n_hid: int, edge_types: int, dropout: float, batchnorm: bool
    ) -> None:
        super().__init__()
        self.mlp1 = _MLP(n_in, n_hid, n_hid, dropout, batchnorm)
        self.mlp2 = _MLP(n_hid, n_hid, n_hid, dropout, batchnorm, pairs=True)
        self.mlp3 = _MLP(n_hid, n_hid, n_hid, dropout, batchnorm)
        self.mlp4 = _MLP(n_hid, n_hid, n_hid, dropout, batchnorm, pairs=True, n_edge=n_hid)
        self.fc_out = Linear(n_hid, edge_types)
        nn.init.xavier_normal_(self.fc_out.weight)
        nn.init.constant_(self.fc_out.bias, 0.1)

    def forward(self, x: Tensor, senders: Tensor, receivers: Tensor) -> Tensor:
        n = x.shape[1]
        x = self.mlp1(x)  # [B, N, H]
        e = self.mlp2(x, senders, receivers)  # [B, E, H]
        x = self.mlp3(edge2node(e, receivers, n, mean=True))  # [B, N, H]
        e = self.mlp4(x, senders, receivers, e)  # [B, E, H]
        return self.fc_out(e)


@dataclass
class EdgeGroups:
    """Edges of one-hot relations sorted by type, as row indices for :class:`EdgeMessages`.

    rows_s / rows_r: [M] rows of the node-product table for the sender / receiver half;
    receivers: [M] flat receiver index b * N + j; types: [M] type index (0 = first sent type);
    bounds: (type, start, stop) of each non-empty run of the sorted edges.
    """

    rows_s: Tensor
    rows_r: Tensor
    receivers: Tensor
    types: Tensor
    bounds: list[tuple[int, int, int]]


@dataclass
class NRIRolloutStart:
    """The shared beginning of rollouts (:meth:`NRIModel.start_rollout`).

    frames: [burn_in, B*N, D] the burn-in frames, node-major. hidden: [B*N, H] the GRU
    state after frames 0 .. burn_in - 2 (GRU decoder; None for the MLP decoder).
    rel: [B, E, K] decoding edges; hard: they are one-hot. b, n: batch and nodes.
    """

    frames: Tensor
    hidden: Tensor | None
    rel: Tensor
    hard: bool
    b: int
    n: int


class EdgeMessages(nn.Module):
    """One two-layer message MLP per edge type, summed at the receivers.

    ``forward(h [B, N, n_in], rel [B, E, K]) -> [B, N, n_hid]``:
    agg_j = sum_i sum_k rel[i->j, k] * act(W2_k act(W1_k [h_i; h_j] + b1_k) + b2_k);
    type 0 is left out when ``skip_first``. The first layer is factorised per node
    (one product of h with all W1_k halves); with one-hot ``rel`` and precomputed
    :meth:`groups`, each edge is computed once, for its own type.
    """

    def __init__(
        self,
        n_in: int,
        n_hid: int,
        edge_types: int,
        skip_first: bool,
        act: str,
        dropout: float,
    ) -> None:
        super().__init__()
        self.first_type = 1 if skip_first else 0
        t = self.types = edge_types - self.first_type
        self.n_hid = n_hid
        b1, b2 = (2 * n_in) ** -0.5, n_hid**-0.5  # nn.Linear's default init bounds
        # w1 columns: [sender half | receiver half] x [type] x [n_hid]
        self.w1 = nn.Parameter(torch.empty(n_in, 2 * t * n_hid).uniform_(-b1, b1))
        self.b1 = nn.Parameter(torch.empty(t, n_hid).uniform_(-b1, b1))
        self.w2 = nn.Parameter(torch.empty(t, n_hid, n_hid).uniform_(-b2, b2))
        self.b2 = nn.Parameter(torch.empty(t, n_hid).uniform_(-b2, b2))
        self.act = torch.tanh if act == "tanh" else F.relu
        self.act_ = torch.tanh_ if act == "tanh" else torch.relu_  # in place, no autograd
        self.drop = nn.Dropout(dropout)

    def groups(self, rel: Tensor, senders: Tensor, receivers: Tensor, n: int) -> EdgeGroups:
        """Index the edges of one-hot ``rel`` [B, E, K] on n nodes; computed once per rollout."""
        labels = rel.argmax(-1)  # [B, E]
        t = self.types
        rows_s, rows_r, recv, types, bounds = [], [], [], [], []
        start = 0
        for k in range(t):
            bi, ei = torch.nonzero(labels == self.first_type + k, as_tuple=True)
            fs, fr = bi * n + senders[ei], bi * n + receivers[ei]
            rows_s.append(fs * 2 * t + k)  # row (f * 2 + 0) * t + k
            rows_r.append((fr * 2 + 1) * t + k)
            recv.append(fr)
            types.append(torch.full_like(fr, k))
            if fr.numel():
                bounds.append((k, start, start + fr.numel()))
                start += fr.numel()
        return EdgeGroups(
            torch.cat(rows_s), torch.cat(rows_r), torch.cat(recv), torch.cat(types), bounds
        )

    def forward(
        self,
        h: Tensor,
        rel: Tensor,
        senders: Tensor,
        receivers: Tensor,
        groups: EdgeGroups | None = None,
    ) -> Tensor:
        """h [B, N, n_in] -> aggregated messages [B, N, n_hid]."""
        b, n, n_in = h.shape
        return self.flat(h.reshape(b * n, n_in), b, n, rel, senders, receivers, groups).view(
            b, n, self.n_hid
        )

    def flat(
        self,
        h: Tensor,
        b: int,
        n: int,
        rel: Tensor,
        senders: Tensor,
        receivers: Tensor,
        groups: EdgeGroups | None = None,
    ) -> Tensor:
        """:meth:`forward` on node-major flat features: h [B*N, n_in] -> [B*N, n_hid]."""
        t, hid = self.types, self.n_hid
        # b1 rides on the node products (an addmm bias over B*N x 2tH entries) unless
        # fewer edges carry a message (sparse one-hot graphs): then it is added per edge
        per_edge_bias = groups is not None and groups.types.numel() < 2 * t * h.shape[0]
        if per_edge_bias:
            both = h @ self.w1  # [B*N, 2 * t * H]
        else:
            bias = torch.cat([self.b1.reshape(-1), self.b1.new_zeros(t * hid)])
            both = torch.addmm(bias, h, self.w1)
        if groups is not None:
            rows = both.view(-1, hid)  # row (f * 2 + half) * t + k
            agg = h.new_zeros(b * n, hid)
            if not groups.bounds:
                return agg
            a = rows.index_select(0, groups.rows_s) + rows.index_select(0, groups.rows_r)
            if per_edge_bias:
                a = a + self.b1.index_select(0, groups.types)
            if torch.is_grad_enabled() or per_edge_bias:
                a = _dropout(self.drop, self.act(a))
                parts = [
                    torch.addmm(self.b2[k], a[lo:hi], self.w2[k]) for k, lo, hi in groups.bounds
                ]
                m = self.act(parts[0] if len(parts) == 1 else torch.cat(parts))
            else:  # many edges, no autograd: in place, each type's product into its rows
                a = _dropout(self.drop, self.act_(a))
                m = torch.empty_like(a)
                for k, lo, hi in groups.bounds:
                    torch.addmm(self.b2[k], a[lo:hi], self.w2[k], out=m[lo:hi])
                m = self.act_(m)
            return agg.index_add_(0, groups.receivers, m)
        both = both.view(b, n, 2, t, hid)
        a = both[:, :, 0].index_select(1, senders) + both[:, :, 1].index_select(1, receivers)
        a = _dropout(self.drop, self.act(a))  # [B, E, t, H]
        m = self.act(torch.matmul(a.transpose(1, 2), self.w2) + self.b2.unsqueeze(1))
        w = rel[..., self.first_type :].transpose(1, 2).unsqueeze(-1)  # [B, t, E, 1]
        msgs = (m * w).sum(1)  # [B, E, H]
        return edge2node(msgs, receivers, n).view(b * n, hid)

    def zero_state_exact(self) -> bool:
        """Whether :meth:`flat_zero` equals :meth:`flat` of a zero state (no dropout active)."""
        return not (self.drop.training and self.drop.p > 0)

    def flat_zero(
        self,
        b: int,
        n: int,
        rel: Tensor,
        receivers: Tensor,
        groups: EdgeGroups | None = None,
    ) -> Tensor:
        """:meth:`flat` of an all-zero state, [B*N, n_hid], without dropout.

        With h = 0 every edge of type k carries the same message
        m_k = act(W2_k act(b1_k) + b2_k), so the messages cost t rows instead of E
        (the GRU decoder's first warm-up step starts from a zero hidden state).
        """
        m = self.act(torch.baddbmm(self.b2.unsqueeze(1), self.act(self.b1).unsqueeze(1), self.w2))
        m = m.squeeze(1)  # [t, H]
        if groups is not None:
            agg = m.new_zeros(b * n, self.n_hid)
            if groups.types.numel():
                agg.index_add_(0, groups.receivers, m.index_select(0, groups.types))
            return agg
        msgs = rel[..., self.first_type :] @ m  # [B, E, H]
        return edge2node(msgs, receivers, n).reshape(b * n, self.n_hid)


def _dropout(drop: nn.Dropout, x: Tensor) -> Tensor:
    """``drop(x)`` in training mode with p > 0; x itself otherwise (no call overhead)."""
    return drop(x) if drop.training and drop.p > 0 else x


class _OutMLP(nn.Module):
    """Output MLP of the decoders: [..., n_in] -> [..., n_out] (ReLU, dropout).

    Its last layer starts at zero: the position change of an untrained decoder is 0, so
    training starts from the last-position model (as the baselines do)."""

    def __init__(
        self, n_in: int, n_hid: int, n_out: int, dropout: float, zero: bool = True
    ) -> None:
        super().__init__()
        self.fc1 = Linear(n_in, n_hid)
        self.fc2 = Linear(n_hid, n_hid)
        self.fc3 = Linear(n_hid, n_out)
        if zero:
            zero_output_layer(self.fc3)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        x = _dropout(self.drop, F.relu(self.fc1(x)))
        x = _dropout(self.drop, F.relu(self.fc2(x)))
        return self.fc3(x)


class MLPDecoder(nn.Module):
    """NRI MLP decoder (Markov): x_{t+1} = x_t + f([u_t, sum of messages of u_t]).

    Node-major flat tensors: u_t = [x_t, (v_t), actions of the step] [B*N, n_in];
    :meth:`step` returns the delta [B*N, D].
    """

    def __init__(self, cfg: ModelConfig, n_in: int) -> None:
        super().__init__()
        h = cfg.decoder_hidden
        self.messages = EdgeMessages(n_in, h, cfg.edge_types, cfg.skip_first, "relu", cfg.dropout)
        self.out = _OutMLP(n_in + h, h, cfg.n_dims, cfg.dropout, cfg.output_init == "zero")

    def step(
        self,
        u: Tensor,
        b: int,
        n: int,
        rel: Tensor,
        senders: Tensor,
        receivers: Tensor,
        groups: EdgeGroups | None,
    ) -> Tensor:
        agg = self.messages.flat(u, b, n, rel, senders, receivers, groups)
        return self.out(torch.cat([u, agg], dim=1))


class RNNDecoder(nn.Module):
    """NRI recurrent decoder: messages of the hidden state drive a GRU update per node.

    agg = sum of messages of h; [r, z, n_u] = W u + b_u, [r_a, z_a, n_a] = U agg;
    r, z = sigmoid(r + r_a), sigmoid(z + z_a); n = tanh(n_u + r * n_a);
    h' = (1 - z) n + z h; delta = f(h'). Node-major flat tensors: u [B*N, n_in], h [B*N, H].
    """

    def __init__(self, cfg: ModelConfig, n_in: int) -> None:
        super().__init__()
        h = cfg.decoder_hidden
        self.n_hid = h
        self.messages = EdgeMessages(h, h, cfg.edge_types, cfg.skip_first, "tanh", cfg.dropout)
        self.input_gates = Linear(n_in, 3 * h)
        self.hidden_gates = Linear(h, 3 * h, bias=False)
        self.out = _OutMLP(h, h, cfg.n_dims, cfg.dropout, cfg.output_init == "zero")

    def step(
        self,
        gi: Tensor,
        hidden: Tensor,
        b: int,
        n: int,
        rel: Tensor,
        senders: Tensor,
        receivers: Tensor,
        groups: EdgeGroups | None,
        predict: bool = True,
        zero_hidden: bool = False,
    ) -> tuple[Tensor | None, Tensor]:
        """One GRU step from the input-gate pre-activations gi = input_gates(u) [B*N, 3H].

        ``zero_hidden`` asserts that ``hidden`` is all zeros (the first warm-up step):
        its messages are then computed once per edge type (:meth:`EdgeMessages.flat_zero`).
        Returns (delta [B*N, D], or None when not ``predict``; new hidden [B*N, H]).
        """
        h = self.n_hid
        msg = self.messages
        if zero_hidden and msg.zero_state_exact():
            agg = msg.flat_zero(b, n, rel, receivers, groups)
        else:
            agg = msg.flat(hidden, b, n, rel, senders, receivers, groups)
        gh = agg @ self.hidden_gates.weight  # [B*N, 3H]
        rz = torch.sigmoid(gi[:, : 2 * h] + gh[:, : 2 * h])
        cand = torch.tanh(torch.addcmul(gi[:, 2 * h :], rz[:, :h], gh[:, 2 * h :]))
        hidden = torch.lerp(cand, hidden, rz[:, h:])  # (1 - z) * cand + z * hidden
        return (self.out(hidden) if predict else None), hidden


class NRIModel(DynamicsModel):
    """Encoder (edge inference on the context window) + MLP or GRU decoder (rollout).

    Encoder input per node: the Lc = ``encoder_frames`` context frames of
    [x, (v), actions of all fingers], flattened into Lc * (S + F) features, so Lc is
    fixed at construction. Decoding: ``burn_in`` ground-truth frames (the GRU's
    hidden state is warmed up on all of them; the MLP decoder is Markov and starts
    from the last), then ``steps`` autoregressive steps; the step from frame t to
    t+1 reads ``actions[:, t+1]``.
    """

    uses_encoder = True

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        if cfg.name not in ("nri-mlp", "nri-rnn"):
            raise ValueError(f"NRIModel needs name 'nri-mlp' or 'nri-rnn', got {cfg.name!r}")
        self.name = cfg.name
        self.burn_in = cfg.burn_in
        s = cfg.n_dims * (2 if cfg.use_velocity else 1)
        self.state_dim = s
        self.encoder = MLPEncoder(
            cfg.encoder_frames * (s + cfg.n_actions),
            cfg.encoder_hidden,
            cfg.edge_types,
            cfg.dropout,
            cfg.encoder_batchnorm,
        )
        n_in = s + cfg.action_frames * cfg.n_actions
        self.decoder: MLPDecoder | RNNDecoder
        if cfg.name == "nri-mlp":
            self.decoder = MLPDecoder(cfg, n_in)
        else:
            self.decoder = RNNDecoder(cfg, n_in)

    def encode(self, context_positions: Tensor, context_actions: Tensor) -> Tensor:
        """Edge logits [B, E, K] from the context window [B, N, Lc, D], [B, Lc, F]."""
        x = self.encoder_input(context_positions, context_actions)
        senders, receivers = fully_connected(x.shape[1], x.device)
        return self.encoder(x, senders, receivers)

    def encoder_input(self, context_positions: Tensor, context_actions: Tensor) -> Tensor:
        """The encoder's node features [B, N, Lc * (S + F)] from [B, N, Lc, D], [B, Lc, F]."""
        cfg = self.cfg
        if context_positions.ndim != 4 or context_positions.shape[-1] != cfg.n_dims:
            raise ValueError(
                f"context_positions must be [B, N, Lc, D={cfg.n_dims}], "
                f"got {tuple(context_positions.shape)}"
            )
        b, n, lc, _ = context_positions.shape
        if lc != cfg.encoder_frames:
            raise ValueError(
                f"context window must hold encoder_frames={cfg.encoder_frames} frames, got {lc}"
            )
        if context_actions.shape != (b, lc, cfg.n_actions):
            raise ValueError(
                f"context_actions must be [B={b}, Lc={lc}, F={cfg.n_actions}], "
                f"got {tuple(context_actions.shape)}"
            )
        states = node_states(context_positions, cfg.use_velocity)
        acts = context_actions.unsqueeze(1).expand(b, n, lc, cfg.n_actions)
        return torch.cat([states, acts], dim=-1).reshape(b, n, -1)

    def for_inference(
        self,
        precision: str = "fp32",
        encoder_precision: str = "fp32",
        backend: str = "torch",
    ) -> RNNInference:
        """Eval-mode rollout from a snapshot of these weights (nri-rnn with hard_eval only).

        ``precision`` (the decoder's products) and ``encoder_precision``: "fp32" (the
        same function, fused products), "bf16" (bfloat16 weights of the large products,
        oneDNN / AMX) or "int8" (dynamic int8); see :mod:`smgraph.models.nri_inference`.
        ``backend="native"`` (with ``precision="int8"``) runs the decoder's whole rollout
        in one call of the Rust core, on the CPU's AMX tile unit where it has one.
        Call it like the model: ``fast(inp, steps, edge_source) -> ModelOutput``.
        Rebuild after training further.
        """
        if self.cfg.smg_burn_in:
            raise ValueError("the fast rollout does not implement smg_burn_in; call the model")
        from smgraph.models.nri_inference import RNNInference

        return RNNInference(self, precision, encoder_precision, backend)

    def forward(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> ModelOutput:
        self.check_input(inp, steps, edge_source)
        pos = inp.positions
        n = pos.shape[1]
        senders, receivers = fully_connected(n, pos.device)
        rel, hard, logits, prob = self.decoding_edges(inp, edge_source, senders, receivers)
        groups = self.decoder.messages.groups(rel, senders, receivers, n) if hard else None
        preds = self._rollout(pos, inp.actions, rel, senders, receivers, groups, steps)
        return ModelOutput(predictions=preds, edge_logits=logits, edge_prob=prob)

    def decoding_edges(
        self, inp: ModelInput, edge_source: str, senders: Tensor, receivers: Tensor
    ) -> tuple[Tensor, bool, Tensor | None, Tensor | None]:
        """The edge-type weights the decoder uses, on the pairs (senders, receivers).

        Returns (rel [B, E, K], hard: rel is one-hot, logits [B, E, K] or None, prob
        [B, E, K] or None). ``"true"``: one-hot true edges; ``"inferred"``: Gumbel-softmax
        samples in training, the one-hot argmax in eval mode (``hard_eval``, else the
        softmax). The encoder runs whenever the context window is given."""
        cfg = self.cfg
        dtype = inp.positions.dtype
        logits = prob = None
        if inp.context_positions is not None and inp.context_actions is not None:
            logits = self.encode(inp.context_positions, inp.context_actions)
            prob = torch.softmax(logits, dim=-1)
        if edge_source == "true":
            labels = edges_to_labels(inp.edges, senders, receivers)
            if labels.min() < 0 or labels.max() >= cfg.edge_types:
                raise ValueError(f"inp.edges labels must be in [0, edge_types={cfg.edge_types})")
            return F.one_hot(labels, cfg.edge_types).to(dtype), True, logits, prob
        if logits is None:
            raise ValueError(
                "edge_source='inferred' needs inp.context_positions and inp.context_actions"
            )
        if self.training:
            return gumbel_softmax(logits, cfg.tau, hard=False), False, logits, prob
        if cfg.hard_eval:
            return F.one_hot(logits.argmax(-1), cfg.edge_types).to(dtype), True, logits, prob
        return prob, False, logits, prob

    def _step_actions(self, actions: Tensor, t0: int, count: int, n: int) -> Tensor:
        """Actions of the steps from frames t0 .. t0+count-1, per node: [count, B*N, A*F]."""
        a = torch.stack(
            [step_actions(actions, t, self.cfg.action_frames) for t in range(t0, t0 + count)]
        )
        c, b, af = a.shape
        return a.unsqueeze(2).expand(c, b, n, af).reshape(c, b * n, af)

    def _rollout(self, pos, actions, rel, senders, receivers, groups, steps: int) -> Tensor:
        """Burn-in + autoregressive rollout on node-major flat tensors -> [B, N, steps, D]."""
        bi = self.burn_in
        b, n, _, d = pos.shape
        # SMG's RNNDecoder feeds the truth while step <= burn_in_steps: one frame more
        truth = bi + 1 if self.cfg.smg_burn_in and steps > 1 else bi
        if truth > pos.shape[2]:
            raise ValueError(
                f"smg_burn_in feeds frame burn_in={bi} as truth: positions must hold "
                f">= {truth} frames, got {pos.shape[2]}"
            )
        frames = pos[:, :, :truth].permute(2, 0, 1, 3).reshape(truth, b * n, d)  # [., B*N, D]
        dec = self.decoder
        preds = []
        if isinstance(dec, RNNDecoder):
            s_dim = self.state_dim
            w = dec.input_gates.weight  # rows: state features, then actions
            acts = self._step_actions(actions, 0, bi - 1 + steps, n)
            gi_act = torch.addmm(
                dec.input_gates.bias, acts.reshape(-1, acts.shape[-1]), w[s_dim:]
            ).view(acts.shape[0], b * n, -1)
            w_state = w[:s_dim]
            hidden = pos.new_zeros(b * n, dec.n_hid)
            prev = None
            for t in range(bi - 1 + steps):
                x = frames[t] if t < truth else preds[-1]
                predict = t >= bi - 1
                delta, hidden = self._gru_frame(
                    x, prev, hidden, gi_act[t], w_state, b, n, rel, senders, receivers, groups,
                    predict=predict, zero_hidden=t == 0,
                )  # fmt: skip
                if predict:
                    preds.append(x + delta)
                prev = x
        else:
            acts = self._step_actions(actions, bi - 1, steps, n)
            x = frames[bi - 1]
            prev = frames[bi - 2] if bi >= 2 else None
            preds = self._mlp_steps(x, prev, acts, steps, b, n, rel, senders, receivers, groups)
        return torch.stack(preds, dim=1).view(b, n, steps, d)

    def _mlp_steps(
        self, x, prev, acts, steps: int, b: int, n: int, rel, senders, receivers, groups
    ) -> list[Tensor]:
        """The MLP decoder's autoregressive steps from state ``x`` [B*N, D] (``prev``: the
        frame before, ``None`` at the first) with actions ``acts`` [steps, B*N, F]: the
        ``steps`` predicted states."""
        dec, vel = self.decoder, self.cfg.use_velocity
        preds = []
        for s in range(steps):
            parts = [x]
            if vel:
                parts.append(x - prev if prev is not None else torch.zeros_like(x))
            parts.append(acts[s])
            delta = dec.step(torch.cat(parts, dim=1), b, n, rel, senders, receivers, groups)
            prev, x = x, x + delta
            preds.append(x)
        return preds

    def _gru_frame(
        self,
        x,
        prev,
        hidden,
        gi_act_t,
        w_state,
        b,
        n,
        rel,
        senders,
        receivers,
        groups,
        predict: bool,
        zero_hidden: bool,
    ) -> tuple[Tensor | None, Tensor]:
        """One GRU step of the rollout from frame x [B*N, D] (and the frame before it, for the
        velocity): (delta [B*N, D] or None, new hidden [B*N, H])."""
        if self.cfg.use_velocity:
            v = x - prev if prev is not None else torch.zeros_like(x)
            st = torch.cat([x, v], dim=1)
        else:
            st = x
        gi = torch.addmm(gi_act_t, st, w_state)
        return self.decoder.step(
            gi, hidden, b, n, rel, senders, receivers, groups,
            predict=predict, zero_hidden=zero_hidden,
        )  # fmt: skip

    def start_rollout(self, inp: ModelInput, edge_source: str = "inferred") -> NRIRolloutStart:
        """What every rollout after the same burn-in shares: the decoding edges and, for the
        GRU decoder, its hidden state after the warm-up steps on frames 0 .. burn_in - 2.

        ``inp.positions`` [B, N, >= burn_in, D] and ``inp.actions`` [B, >= burn_in, F]
        (frames 0 .. burn_in - 1) are read; :meth:`continue_rollout` then predicts from any
        number of action sequences per sample, with the same result as :meth:`forward`.
        """
        if self.cfg.smg_burn_in:
            raise ValueError("start_rollout does not implement smg_burn_in; call the model")
        bi = self.burn_in
        pos = inp.positions
        if pos.ndim != 4 or pos.shape[-1] != self.cfg.n_dims or inp.actions.ndim != 3:
            raise ValueError(
                f"positions must be [B, N, L, D={self.cfg.n_dims}] and actions [B, L, F], got "
                f"{tuple(pos.shape)} and {tuple(inp.actions.shape)}"
            )
        b, n, length, d = pos.shape
        if length < bi or inp.actions.shape[1] < bi:
            raise ValueError(f"start_rollout needs >= burn_in={bi} frames of positions and actions")
        senders, receivers = fully_connected(n, pos.device)
        rel, hard, _, _ = self.decoding_edges(inp, edge_source, senders, receivers)
        frames = pos[:, :, :bi].permute(2, 0, 1, 3).reshape(bi, b * n, d)
        hidden = None
        dec = self.decoder
        if isinstance(dec, RNNDecoder):
            groups = dec.messages.groups(rel, senders, receivers, n) if hard else None
            s_dim = self.state_dim
            w = dec.input_gates.weight
            hidden = pos.new_zeros(b * n, dec.n_hid)
            if bi > 1:
                acts = self._step_actions(inp.actions, 0, bi - 1, n)
                gi_act = torch.addmm(
                    dec.input_gates.bias, acts.reshape(-1, acts.shape[-1]), w[s_dim:]
                ).view(acts.shape[0], b * n, -1)
                prev = None
                for t in range(bi - 1):
                    _, hidden = self._gru_frame(
                        frames[t], prev, hidden, gi_act[t], w[:s_dim], b, n, rel, senders,
                        receivers, groups, predict=False, zero_hidden=t == 0,
                    )  # fmt: skip
                    prev = frames[t]
        return NRIRolloutStart(frames, hidden, rel, hard, b, n)

    def continue_rollout(
        self, start: NRIRolloutStart, actions: Tensor, steps: int, repeats: int = 1
    ) -> Tensor:
        """Predictions [B * repeats, N, steps, D] of ``repeats`` action sequences per sample of
        :meth:`start_rollout` (sample-major: row ``b * repeats + r``); ``actions``
        [B * repeats, >= burn_in + steps, F] hold the burn-in's actions then the new ones
        (only frames from burn_in - 1 on are read). Differentiable in ``actions``."""
        bi = self.burn_in
        b, n, r = start.b, start.n, repeats
        if actions.ndim != 3 or actions.shape[0] != b * r or actions.shape[1] < bi + steps:
            raise ValueError(
                f"actions must be [B * repeats = {b * r}, >= burn_in + steps = {bi + steps}, F], "
                f"got {tuple(actions.shape)}"
            )
        d = start.frames.shape[-1]

        def rep(t: Tensor) -> Tensor:  # node-major [B*N, ...] -> [B*R*N, ...]
            tail = t.shape[1:]
            return t.view(b, n, *tail).repeat_interleave(r, 0).reshape(b * r * n, *tail)

        rel = start.rel.repeat_interleave(r, 0) if r > 1 else start.rel
        bb = b * r
        senders, receivers = fully_connected(n, rel.device)
        dec = self.decoder
        groups = dec.messages.groups(rel, senders, receivers, n) if start.hard else None
        x = rep(start.frames[bi - 1])
        prev = rep(start.frames[bi - 2]) if bi >= 2 else None
        preds = []
        if isinstance(dec, RNNDecoder):
            s_dim = self.state_dim
            w = dec.input_gates.weight
            acts = self._step_actions(actions, bi - 1, steps, n)
            gi_act = torch.addmm(
                dec.input_gates.bias, acts.reshape(-1, acts.shape[-1]), w[s_dim:]
            ).view(steps, bb * n, -1)
            assert start.hidden is not None
            hidden = rep(start.hidden)
            for s in range(steps):
                delta, hidden = self._gru_frame(
                    x, prev, hidden, gi_act[s], w[:s_dim], bb, n, rel, senders, receivers,
                    groups, predict=True, zero_hidden=bi == 1 and s == 0,
                )  # fmt: skip
                prev, x = x, x + delta
                preds.append(x)
        else:
            acts = self._step_actions(actions, bi - 1, steps, n)
            preds = self._mlp_steps(x, prev, acts, steps, bb, n, rel, senders, receivers, groups)
        return torch.stack(preds, dim=1).view(bb, n, steps, d)
