"""Inference-only rollout of a trained nri-rnn: fused products, optional bf16 or int8 weights.

One file (about 750 lines): the snapshot's encoder, rollout inputs, GRU loop and native
binding are prepared together from one model and share the packed linear modules of
each precision; each is its own class. The copies of the GRU step it must agree with
are listed in docs/twins.md.

``NRIModel.for_inference(precision, encoder_precision=...)`` returns an
:class:`RNNInference`, a snapshot of the model's weights prepacked for the chosen
precisions; calling it is ``model(inp, steps, edge_source)`` in eval mode (one-hot edges,
no dropout), inside ``torch.inference_mode``.

What it changes (all exact in float32):

* the encoder (:class:`FastEncoder`) runs on node-major flat tensors with every batch
  norm folded into the layers that read its output (an eval-mode batch norm is an
  affine map), the pair gathers as one ``embedding_bag`` each, and the edge ELUs as
  max(y, exp(min(y, 0)) - 1) (torch's ELU is unvectorised here);
* the new hidden state feeds two products, the next step's message node products
  (``h W1``) and the output MLP's first layer (``h Wo1``): one product with the
  concatenated ``[W1 | Wo1]`` ([H, (2t + 1) H]); the edge gathers index its rows
  (sender row + receiver row per edge, one ``embedding_bag``); the last step computes
  only ``h Wo1``;
* the input gates: the action part is one row per step (the actions are the same for
  every node), the state part of the burn-in frames one product before the loop;
* the edges are sorted by type once per call (one ``argsort``);
* the rollout (its preparation and the GRU loop, :class:`RolloutDecoder`) and the encoder
  (:class:`FastEncoder`) are plain eager modules of torch ops (torch 2.16 has no
  TorchScript).

Precisions (``PRECISIONS``), chosen separately for the decoder (``precision``) and the
encoder (``encoder_precision``, float32 by default so that the inferred graph is the
model's own): ``"fp32"`` is the same function as the model (to float rounding);
``"bf16"`` stores the weights of the large products in bfloat16, prepacked for oneDNN
(AMX / AVX512-BF16 on CPUs that have it), and rounds their inputs to bfloat16;
everything else (gathers, activations, the GRU state, the sums at the receivers, the
position update, the encoder's last layer) stays float32. ``"int8"`` quantises the same
weights per output channel, activations dynamically per tensor (the kernels behind
``torch.ao.quantization.quantize_dynamic``).

Backends (``BACKENDS``) of the decoder: ``"torch"`` (the eager loop above, any
precision) and ``"native"`` (:class:`NativeRollout`, with ``precision="int8"``): the
inputs are prepared by the same :class:`RolloutInputs`, then the whole loop runs in
one call of the Rust core (``smgraph._native.Int8GruRollout``, ``src/gru_rollout.rs``):
int8 weights per output channel, activations per row, on AMX tiles
(``src/qgemm.rs``; AVX-512 VNNI where AMX is missing, the same integers), the gathers,
``tanh``, sums at the receivers and GRU update fused around them in float32.
"""

import copy
import warnings
from typing import Literal

import torch
from torch import Tensor, nn

from smgraph import _native
from smgraph.graph import edges_to_labels, fully_connected
from smgraph.models.base import ModelInput, ModelOutput
from smgraph.models.nri import NRIModel, RNNDecoder

__all__ = [
    "BACKENDS",
    "PRECISIONS",
    "FastEncoder",
    "NativeRollout",
    "Precision",
    "RNNInference",
    "RolloutDecoder",
    "RolloutInputs",
    "bf16_supported",
    "int8_full_range",
    "int8_supported",
    "packed_linear",
]

Precision = Literal["fp32", "bf16", "int8"]
PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "int8")
#: Where the decoder's rollout runs: torch ops, or one call of the Rust core.
BACKENDS: tuple[str, ...] = ("torch", "native")
ACTIVATIONS: tuple[str, ...] = ("none", "relu", "tanh")


def bf16_supported() -> bool:
    """Whether oneDNN's prepacked bfloat16 linear (``torch.ops.mkldnn._reorder_linear_weight``,
    ``_linear_pointwise``) exists in this torch build and runs on this CPU."""
    try:
        mkldnn = torch.ops.mkldnn
        return bool(
            torch.backends.mkldnn.is_available()
            and mkldnn._is_mkldnn_bf16_supported()
            and hasattr(mkldnn, "_reorder_linear_weight")
            and hasattr(mkldnn, "_linear_pointwise")
        )
    except (AttributeError, RuntimeError):
        return False


def int8_supported() -> bool:
    """Whether torch's dynamic int8 linear (``torch.ops.quantized.linear_prepack``,
    ``linear_dynamic``, ``linear_relu_dynamic``) exists in this build with a CPU engine."""
    try:
        quantized = torch.ops.quantized
        ops = ("linear_prepack", "linear_dynamic", "linear_relu_dynamic")
        engines = set(torch.backends.quantized.supported_engines) - {"none"}
        return bool(engines) and all(hasattr(quantized, op) for op in ops)
    except (AttributeError, RuntimeError):
        return False


class _LinearFP32(nn.Module):
    """act(x W + b), float32 in and out; W [n_in, n_out]."""

    act: str

    def __init__(self, weight: Tensor, bias: Tensor, act: str) -> None:
        super().__init__()
        self.register_buffer("weight", weight.contiguous(), persistent=False)
        self.register_buffer("bias", bias, persistent=False)
        self.act = act

    def forward(self, x: Tensor) -> Tensor:
        y = torch.addmm(self.bias, x, self.weight)
        if self.act == "relu":
            return y.relu_()
        if self.act == "tanh":
            return y.tanh_()
        return y


class _LinearBF16(nn.Module):
    """act(x W + b) with W in bfloat16, prepacked for oneDNN: float32 in, bfloat16 out."""

    act: str

    def __init__(self, weight: Tensor, bias: Tensor, act: str, rows_hint: int) -> None:
        super().__init__()
        wb = weight.T.contiguous().to(torch.bfloat16)  # [n_out, n_in], oneDNN's layout
        self.packed = torch.ops.mkldnn._reorder_linear_weight(wb, rows_hint)
        self.bias = bias.to(torch.bfloat16)
        self.act = act

    def forward(self, x: Tensor) -> Tensor:
        return torch.ops.mkldnn._linear_pointwise(
            x.to(torch.bfloat16), self.packed, self.bias, self.act, [], ""
        )


def int8_full_range() -> bool:
    """Whether torch's int8 kernels may quantise activations to the full 8 bits here.

    fbgemm multiplies uint8 activations by int8 weights with VNNI where the CPU has it
    (exact int32 sums); without it (AVX2, AVX-512 without VNNI) it uses ``vpmaddubsw``,
    whose int16 pair sums saturate for 8-bit activations, so there they are quantised to
    7 bits (``reduce_range``, as ``torch.ao.quantization.quantize_dynamic`` does).
    """
    vnni = getattr(torch.cpu, "_is_vnni_supported", None)  # avx512_vnni
    try:
        return bool(vnni is not None and vnni())
    except (AttributeError, RuntimeError):
        return False


class _LinearInt8(nn.Module):
    """act(x W + b) with W int8 per output channel, x quantised per call: float32 in and out.

    The activations get 8 bits on CPUs with VNNI, 7 elsewhere (:func:`int8_full_range`).
    """

    act: str
    reduce_range: bool

    def __init__(self, weight: Tensor, bias: Tensor, act: str) -> None:
        super().__init__()
        n_out = weight.shape[1]
        scale = weight.abs().amax(0).clamp_min(1e-12) / 127.0  # per output channel
        zero = torch.zeros(n_out, dtype=torch.long)
        with warnings.catch_warnings():  # torch deprecates the quantized tensor constructors
            warnings.simplefilter("ignore", UserWarning)
            qw = torch.quantize_per_channel(weight.T.contiguous(), scale, zero, 0, torch.qint8)
        self.packed = torch.ops.quantized.linear_prepack(qw, bias)
        self.act = act
        self.reduce_range = not int8_full_range()

    def forward(self, x: Tensor) -> Tensor:
        if self.act == "relu":
            return torch.ops.quantized.linear_relu_dynamic(x, self.packed, self.reduce_range)
        y = torch.ops.quantized.linear_dynamic(x, self.packed, self.reduce_range)
        if self.act == "tanh":
            return y.tanh_()
        return y


def packed_linear(
    weight: Tensor, bias: Tensor | None, precision: str, act: str = "none", rows_hint: int = 12
) -> nn.Module:
    """A module computing act(x W + b) for x [M, n_in] float32, W [n_in, n_out], in one precision.

    The output is [M, n_out], bfloat16 for "bf16", float32 otherwise. The weights are
    a copy (a snapshot); ``rows_hint`` is the typical M, for oneDNN's weight layout.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if act not in ACTIVATIONS:
        raise ValueError(f"act must be one of {ACTIVATIONS}, got {act!r}")
    if weight.ndim != 2:
        raise ValueError(f"weight must be [n_in, n_out], got shape {tuple(weight.shape)}")
    w = weight.detach().to(torch.float32, copy=True)
    b = w.new_zeros(w.shape[1]) if bias is None else bias.detach().to(torch.float32, copy=True)
    if precision == "fp32":
        return _LinearFP32(w, b, act)
    if precision == "bf16":
        if not bf16_supported():
            raise ValueError(
                "precision='bf16' needs oneDNN's prepacked bfloat16 linear "
                "(torch.ops.mkldnn._linear_pointwise) and a CPU with bfloat16 support"
            )
        return _LinearBF16(w, b, act, rows_hint)
    if not int8_supported():
        raise ValueError(
            "precision='int8' needs torch's dynamic int8 linear (torch.ops.quantized."
            "linear_dynamic) with a quantized CPU engine, missing from this torch build"
        )
    return _LinearInt8(w, b, act)


def _fold_batchnorm(bn: nn.BatchNorm1d | None, n: int) -> tuple[Tensor, Tensor]:
    """Eval-mode batch norm as y = x * scale + shift: (scale [n], shift [n]); identity if None."""
    if bn is None:
        return torch.ones(n), torch.zeros(n)
    scale = bn.weight.detach() / torch.sqrt(bn.running_var + bn.eps)
    return scale, bn.bias.detach() - bn.running_mean * scale


def _folded(weight: Tensor, bias: Tensor, scale: Tensor, shift: Tensor) -> tuple[Tensor, Tensor]:
    """W, b of x W + b for an input x = x' * scale + shift, as a layer of x': (diag(scale) W,
    b + shift W)."""
    return weight * scale.unsqueeze(1), bias + shift @ weight


class FastEncoder(nn.Module):
    """The eval-mode :class:`MLPEncoder` on node-major flat tensors, batch norm folded.

    ``forward(x [BN, n_in], pairs [2 BE] rows (sender, receiver) of the pair products viewed
    [2 BN, H] per edge, offsets [BE] = 0, 2, 4, ..., recv [BE] receivers, inv_in: 1 /
    incoming edges per node) -> logits [BE, K]``.
    Every batch norm is an affine map of its layer's output, so it is folded into the
    layers that read it (the next MLP's first layer, the skip connection's product and
    the output layer); the mean over incoming edges is a scaled ``index_add_``.
    """

    hid: int
    fp32_skip: bool
    bf16: bool

    def __init__(self, encoder: nn.Module, precision: str) -> None:
        super().__init__()
        h = encoder.mlp1.fc2.weight.shape[1]
        self.hid = h
        m1, m2, m3, m4 = encoder.mlp1, encoder.mlp2, encoder.mlp3, encoder.mlp4
        s1, c1 = _fold_batchnorm(m1.bn, h)
        s2, c2 = _fold_batchnorm(m2.bn, h)
        s3, c3 = _fold_batchnorm(m3.bn, h)
        s4, c4 = _fold_batchnorm(m4.bn, h)
        zero = torch.zeros(h)
        # pair layers: [sender | receiver] halves; the bias rides on the sender half
        w2, b2 = _folded(m2.fc1.weight_nodes, torch.cat([m2.fc1.bias, zero]), s1, c1)
        w3a, b3a = _folded(m3.fc1.weight, m3.fc1.bias, s2, c2)
        w4e, b4e = _folded(m4.fc1.weight_edge, zero, s2, c2)
        w4, b4 = _folded(m4.fc1.weight_nodes, torch.cat([m4.fc1.bias + b4e, zero]), s3, c3)
        wo, bo = _folded(encoder.fc_out.weight, encoder.fc_out.bias, s4, c4)
        p = precision
        self.l1a = packed_linear(m1.fc1.weight, m1.fc1.bias, p, rows_hint=12)
        self.l1b = packed_linear(m1.fc2.weight, m1.fc2.bias, p, rows_hint=12)
        self.l2 = packed_linear(w2, b2, p, rows_hint=12)
        self.l2b = packed_linear(m2.fc2.weight, m2.fc2.bias, p, rows_hint=132)
        self.l3a = packed_linear(w3a, b3a, p, rows_hint=12)
        self.l3b = packed_linear(m3.fc2.weight, m3.fc2.bias, p, rows_hint=12)
        self.l4 = packed_linear(w4, b4, p, rows_hint=12)
        self.l4b = packed_linear(m4.fc2.weight, m4.fc2.bias, p, rows_hint=132)
        self.fp32_skip = p == "fp32"  # float32: the skip product is one addmm onto the gather
        self.bf16 = p == "bf16"
        self.l4e = packed_linear(w4e, zero, p, rows_hint=132)
        self.register_buffer("w4e", w4e.detach().clone(), persistent=False)
        self.register_buffer("w_out", wo.detach().clone(), persistent=False)
        self.register_buffer("b_out", bo.detach().clone(), persistent=False)

    def _f32(self, y: Tensor) -> Tensor:
        return y.float() if self.bf16 else y

    def _elu(self, y: Tensor) -> Tensor:
        return torch.nn.functional.elu(self._f32(y), inplace=True)

    def _elu_edges(self, y: Tensor) -> Tensor:
        """ELU of an edge tensor as max(y, exp(min(y, 0)) - 1): torch's ELU evaluates expm1
        unvectorised, 3x slower than these three vectorised ops on [132, 256]."""
        y = self._f32(y)
        return torch.maximum(y, torch.clamp_max(y, 0.0).exp_().sub_(1.0))

    def forward(
        self, x: Tensor, pairs: Tensor, offsets: Tensor, recv: Tensor, inv_in: float
    ) -> Tensor:
        h = self.hid
        bn = x.shape[0]
        x = self._elu(self.l1b(self._elu(self.l1a(x))))
        rows = self._f32(self.l2(x)).view(-1, h)
        e = torch.embedding_bag(rows, pairs, offsets, False, 0)[0]  # sender + receiver
        e = self._elu_edges(self.l2b(self._elu_edges(e)))  # [BE, H]; its batch norm is in l3a, l4e
        x = torch.zeros(bn, h, dtype=e.dtype).index_add_(0, recv, e, alpha=inv_in)
        x = self._elu(self.l3b(self._elu(self.l3a(x))))
        rows = self._f32(self.l4(x)).view(-1, h)
        pre = torch.embedding_bag(rows, pairs, offsets, False, 0)[0]
        if self.fp32_skip:
            pre = torch.addmm(pre, e, self.w4e)
        else:
            pre = pre.add_(self._f32(self.l4e(e)))
        e = self._elu_edges(self.l4b(self._elu_edges(pre)))
        return torch.addmm(self.b_out, e, self.w_out)


class RolloutInputs(nn.Module):
    """What every rollout step reads, prepared once per call.

    ``forward(pos [B, N, L, D], actions [B, L, F], labels [B, E] edge types, fs, fr [B E]
    flat sender / receiver nodes, steps) -> (frames [bi, BN, D], gi_act [S, B, 3H],
    agg0 [BN, H], send [M], recv [M], kind [M], starts [t + 1])``: the burn-in frames,
    the action part of the input gates with their bias for each of the S = bi - 1 +
    steps steps (the actions are the same for every node of a window: one row per step
    and graph), the messages of the zero state at the receivers, and the M
    message-carrying edges sorted by type (type k is ``starts[k]:starts[k + 1]``,
    stable: (b, e) order within a type).
    """

    hid: int
    types: int
    first_type: int
    edge_types: int
    action_frames: int
    burn_in: int

    def __init__(
        self,
        w_act: Tensor,
        b_gates: Tensor,
        zero_msgs: Tensor,
        first_type: int,
        action_frames: int,
        burn_in: int,
    ) -> None:
        super().__init__()
        self.register_buffer("w_act", w_act, persistent=False)  # [A F, 3H]
        self.register_buffer("b_gates", b_gates, persistent=False)  # [3H]
        self.register_buffer("zero_msgs", zero_msgs, persistent=False)  # [t, H]
        self.hid = zero_msgs.shape[1]
        self.types = zero_msgs.shape[0]
        self.first_type = first_type
        self.edge_types = first_type + zero_msgs.shape[0]
        self.action_frames = action_frames
        self.burn_in = burn_in

    def forward(
        self, pos: Tensor, actions: Tensor, labels: Tensor, fs: Tensor, fr: Tensor, steps: int
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, list[int]]:
        b, n, d = pos.shape[0], pos.shape[1], pos.shape[3]
        first, bi = self.first_type, self.burn_in
        bn = b * n
        keys = labels.reshape(-1)
        order = torch.argsort(keys, stable=True)
        counts: list[int] = torch.bincount(keys, minlength=self.edge_types).tolist()
        skipped = 0
        for c in counts[:first]:
            skipped += c
        ids = order[skipped:]
        kind = keys.index_select(0, ids) - first
        send, recv = fs.index_select(0, ids), fr.index_select(0, ids)
        starts = [0]
        for c in counts[first:]:
            starts.append(starts[-1] + c)
        frames = pos[:, :, :bi].permute(2, 0, 1, 3).reshape(bi, bn, d)
        total = bi - 1 + steps
        if self.action_frames == 1:  # step s reads actions[:, s + 1]
            acts = actions[:, 1 : total + 1]
        else:  # and actions[:, s]
            acts = torch.cat([actions[:, :total], actions[:, 1 : total + 1]], dim=-1)
        acts = acts.transpose(0, 1).reshape(total * b, -1)
        gi_act = torch.addmm(self.b_gates, acts, self.w_act).view(total, b, -1)
        # every edge of type k from a zero state carries m_k (EdgeMessages.flat_zero)
        agg0 = torch.zeros(bn, self.hid, dtype=pos.dtype)
        agg0 = agg0.index_add_(0, recv, self.zero_msgs.index_select(0, kind))
        return frames, gi_act, agg0, send, recv, kind, starts


class RolloutDecoder(nn.Module):
    """Burn-in + rollout of the GRU decoder on node-major flat tensors.

    ``forward(pos [B, N, L, D], actions [B, L, F], labels [B, E] edge types, fs, fr [B E]
    flat sender / receiver nodes, steps) -> predictions [B, N, steps, D]``: the inputs
    of :class:`RolloutInputs`, the fused product's rows of every message edge, then
    :meth:`loop`.
    """

    hid: int
    stride: int
    bf16: bool
    types: int
    vel: bool

    def __init__(
        self,
        inputs: RolloutInputs,
        fused: nn.Module,
        head: nn.Module,
        second: list[nn.Module],
        gates: nn.Module,
        fc2: nn.Module,
        fc3_w: Tensor,
        fc3_b: Tensor,
        w_state: Tensor,
        bf16: bool,
        vel: bool,
    ) -> None:
        super().__init__()
        self.inputs = inputs
        self.fused, self.head, self.gates, self.fc2 = fused, head, gates, fc2
        self.second = nn.ModuleList(second)
        self.register_buffer("fc3_w", fc3_w, persistent=False)
        self.register_buffer("fc3_b", fc3_b, persistent=False)
        self.register_buffer("w_state", w_state, persistent=False)  # [S, 3H]
        self.hid = inputs.hid
        self.types = len(second)
        self.stride = 2 * len(second) + 1  # rows of one node in the fused product
        self.bf16 = bf16
        self.vel = vel

    def forward(
        self, pos: Tensor, actions: Tensor, labels: Tensor, fs: Tensor, fr: Tensor, steps: int
    ) -> Tensor:
        b, n, d = pos.shape[0], pos.shape[1], pos.shape[3]
        t, stride = self.types, self.stride
        frames, gi_act, agg0, send, recv, kind, starts = self.inputs(
            pos, actions, labels, fs, fr, steps
        )
        # fused product rows [B*N*(2t+1), H]: (node, half, k) -> node * (2t+1) + half * t + k
        pairs = torch.stack([send * stride + kind, recv * stride + t + kind], dim=1)
        recv_k = [recv[starts[k] : starts[k + 1]] for k in range(t)]
        total = gi_act.shape[0]
        if b > 1:
            gi_act = gi_act.unsqueeze(2).expand(-1, b, n, -1).reshape(total, b * n, -1)
        preds = self.loop(frames, gi_act, agg0, pairs, recv_k, starts, total)
        return preds.view(b, n, steps, d)

    def loop(
        self,
        frames: Tensor,
        gi_act: Tensor,
        agg0: Tensor,
        pairs: Tensor,
        recv: list[Tensor],
        starts: list[int],
        total: int,
    ) -> Tensor:
        """The GRU loop: frames [bi, BN, D], gi_act [S, BN or 1, 3H] the action part of the
        input gates, agg0 [BN, H] the zero state's messages, pairs [M, 2] rows (sender,
        receiver) of the fused product per message edge, recv [t] receivers of each type's
        edges, starts [t + 1] type offsets, total = S steps -> predictions [BN, steps, D]."""
        # eager Python: every op is dispatched from here, so the loop keeps their count low
        # (module forwards and buffers bound to locals once, gate slices by one split)
        hid, stride, vel, bf16 = self.hid, self.stride, self.vel, self.bf16
        w_state, fc3_w, fc3_b = self.w_state, self.fc3_w, self.fc3_b
        fused_fn, head_fn, gates_fn, fc2_fn = (
            self.fused.forward,
            self.head.forward,
            self.gates.forward,
            self.fc2.forward,
        )
        # (layer, receivers, rows of the type's edges) of every type that has edges
        second = [
            (layer.forward, recv[k], starts[k], starts[k + 1])
            for k, layer in enumerate(self.second)
            if starts[k + 1] > starts[k]
        ]
        bi, bn = frames.shape[0], frames.shape[1]
        # the burn-in frames are given: their state part of the input gates in one product
        st = frames
        if vel:  # v = 0 at the first frame
            st = torch.cat([frames, frames - torch.cat([frames[:1], frames[:-1]])], dim=2)
        gi_burn = torch.mm(st.reshape(bi * bn, -1), w_state).view(bi, bn, -1)
        gi_burn = gi_burn.add_(gi_act[:bi])
        hidden = torch.zeros(bn, hid, dtype=frames.dtype)
        no_msgs = torch.zeros(bn, hid, dtype=frames.dtype)  # read only: index_add, not _
        agg = agg0
        fused = no_msgs
        # embedding_bag with 1-D indices and given offsets (2-D ones build offsets per call);
        # torch.embedding_bag itself, without the argument checks of F.embedding_bag
        flat = pairs.reshape(-1)
        offsets = torch.arange(0, flat.shape[0], 2)
        preds: list[Tensor] = []
        x = prev = frames[0]
        for s in range(total):
            if s < bi:
                x = frames[s]
                gi = gi_burn[s]
            else:
                x = preds[-1]
                st = torch.cat([x, x - prev], dim=1) if vel else x
                gi = torch.addmm(gi_act[s], st, w_state)
            if s > 0:  # messages of the hidden state; step 0's are agg0 (zero state)
                agg = no_msgs
                if second:  # tanh of (sender row + receiver row) per edge
                    rows = (fused.float() if bf16 else fused).view(-1, hid)
                    a = torch.embedding_bag(rows, flat, offsets, False, 0)[0].tanh_()
                    for j, (layer, rk, lo, hi) in enumerate(second):
                        m = layer(a[lo:hi])
                        if bf16:
                            m = m.float()
                        agg = no_msgs.index_add(0, rk, m) if j == 0 else agg.index_add_(0, rk, m)
            g = gates_fn(agg)
            if bf16:
                g = g.float()
            g_rz, g_n = g.split((2 * hid, hid), 1)
            i_rz, i_n = gi.split((2 * hid, hid), 1)
            r, z = g_rz.add_(i_rz).sigmoid_().split(hid, 1)
            hidden = torch.lerp(torch.addcmul(i_n, r, g_n).tanh_(), hidden, z)
            if s + 1 < total:  # message node products of the next step | Wo1 h
                fused = fused_fn(hidden)
                o = fused.view(-1, hid)[stride - 1 :: stride]
            else:  # the last step needs only the output MLP
                o = head_fn(hidden)
            if s >= bi - 1:
                y = fc2_fn((o.float() if bf16 else o).relu())
                if bf16:
                    y = y.float()
                preds.append(torch.addmm(fc3_b, y, fc3_w).add_(x))
            prev = x
        return torch.stack(preds, dim=1)


class NativeRollout(nn.Module):
    """The GRU rollout in one call of the Rust core (``smgraph._native.Int8GruRollout``).

    Same signature as :class:`RolloutDecoder`; the inputs are prepared by
    :class:`RolloutInputs`, then the whole loop runs natively: every product but the
    two small ones (state part of the input gates, the output layer) in int8, weights
    per output channel, activations per row, on the CPU's AMX tile unit where it has
    one (``smgraph._native.int8_path()``: AVX-512 VNNI or a portable loop elsewhere, the
    same integers); the element-wise functions as float32 rational functions and
    polynomials. A batch of B graphs is split into up to ``torch.get_num_threads()``
    groups rolled out in parallel (the same predictions bit for bit); one graph runs on
    one thread.
    """

    def __init__(self, inputs: RolloutInputs, rollout: "_native.Int8GruRollout") -> None:
        super().__init__()
        self.inputs = inputs
        self.rollout = rollout

    def forward(
        self, pos: Tensor, actions: Tensor, labels: Tensor, fs: Tensor, fr: Tensor, steps: int
    ) -> Tensor:
        b, n, d = pos.shape[0], pos.shape[1], pos.shape[3]
        if not (torch.isfinite(pos).all() and torch.isfinite(actions).all()):
            # int8 quantisation would turn a NaN into some finite value: refuse instead
            raise ValueError("the native rollout needs finite positions and actions")
        frames, gi_act, agg0, send, recv, _kind, starts = self.inputs(
            pos, actions, labels, fs, fr, steps
        )
        preds = self.rollout.run(
            frames.contiguous().numpy(),
            gi_act.numpy(),
            agg0.numpy(),
            send.numpy(),
            recv.numpy(),
            starts,
            n,
            steps,
            torch.get_num_threads(),  # batches of graphs in parallel, as torch's ops would be
        )
        return torch.from_numpy(preds).view(b, n, steps, d)


class RNNInference:
    """Eval-mode nri-rnn rollout from a snapshot of the model's weights, in one precision.

    ``__call__(inp, steps, edge_source)`` -> :class:`ModelOutput` like ``model.eval()(...)``;
    predictions [B, N, steps, D] float32. Built by :meth:`NRIModel.for_inference`; a
    snapshot: rebuild it after the model's weights change. ``precision`` applies to the
    decoder's products, ``encoder_precision`` to the encoder's (float32 by default, so the
    inferred graph is the model's own up to float rounding).
    """

    def __init__(
        self,
        model: NRIModel,
        precision: str = "fp32",
        encoder_precision: str = "fp32",
        backend: str = "torch",
    ) -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        if encoder_precision not in PRECISIONS:
            raise ValueError(
                f"encoder_precision must be one of {PRECISIONS}, got {encoder_precision!r}"
            )
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if backend == "native" and precision != "int8":
            raise ValueError(
                "backend='native' computes the decoder's products in int8: pass precision='int8'"
                f" (got {precision!r})"
            )
        if not isinstance(model.decoder, RNNDecoder):
            raise ValueError(f"for_inference needs an 'nri-rnn' model, got {model.name!r}")
        if backend == "native" and _native.int8_path() == "portable":
            warnings.warn(
                "this CPU has neither AMX nor AVX-512 VNNI: the native rollout's int8 "
                "products run a portable loop, much slower than backend='torch'",
                RuntimeWarning,
                stacklevel=3,
            )
        if not model.cfg.hard_eval:
            raise ValueError("for_inference needs ModelConfig.hard_eval=True (one-hot edges)")
        # a snapshot: the checks and the features run on a frozen eval-mode copy
        model = copy.deepcopy(model).eval().requires_grad_(False)
        self.model = model
        self.precision = precision
        self.encoder_precision = encoder_precision
        self.backend = backend
        dec = model.decoder
        msg = dec.messages
        t, h = msg.types, msg.n_hid
        self.types, self.n_hid, self.first_type = t, h, msg.first_type
        self.edge_types = model.cfg.edge_types
        with torch.no_grad():
            out = dec.out
            w_cat = torch.cat([msg.w1, out.fc1.weight], dim=1)  # [H, (2t + 1) H]
            b_cat = torch.cat([msg.b1.reshape(-1), msg.b1.new_zeros(t * h), out.fc1.bias])
            ig = dec.input_gates
            s_dim = model.state_dim
            cfg = model.cfg
            inputs = RolloutInputs(
                w_act=ig.weight[s_dim:].detach().clone(),
                b_gates=ig.bias.detach().clone(),
                # every edge of type k from a zero state carries m_k (EdgeMessages.flat_zero)
                zero_msgs=msg.act(
                    torch.baddbmm(msg.b2.unsqueeze(1), msg.act(msg.b1).unsqueeze(1), msg.w2)
                ).squeeze(1),  # [t, H]
                first_type=msg.first_type,
                action_frames=cfg.action_frames,
                burn_in=model.burn_in,
            )
            fc3_w, fc3_b = out.fc3.weight.detach().clone(), out.fc3.bias.detach().clone()
            w_state = ig.weight[:s_dim].detach().clone()
            decoder: nn.Module
            if backend == "native":
                bad = [n for n, p in model.decoder.named_parameters() if not p.isfinite().all()]
                if bad:
                    raise ValueError(f"the decoder has non-finite weights in {bad}")
                weights = {
                    "fused_w": w_cat,
                    "fused_b": b_cat,
                    "second_w": msg.w2,
                    "second_b": msg.b2,
                    "gates_w": dec.hidden_gates.weight,
                    "fc2_w": out.fc2.weight,
                    "fc2_b": out.fc2.bias,
                    "fc3_w": fc3_w,
                    "fc3_b": fc3_b,
                    "w_state": w_state,
                }
                arrays = {k: w.detach().float().contiguous().numpy() for k, w in weights.items()}
                rollout = _native.Int8GruRollout(**arrays, velocity=cfg.use_velocity)
                decoder = NativeRollout(inputs, rollout)
            else:
                decoder = RolloutDecoder(
                    inputs,
                    fused=packed_linear(w_cat, b_cat, precision),
                    head=packed_linear(out.fc1.weight, out.fc1.bias, precision),
                    second=[
                        packed_linear(msg.w2[k], msg.b2[k], precision, "tanh") for k in range(t)
                    ],
                    gates=packed_linear(dec.hidden_gates.weight, None, precision),
                    fc2=packed_linear(out.fc2.weight, out.fc2.bias, precision, "relu"),
                    fc3_w=fc3_w,
                    fc3_b=fc3_b,
                    w_state=w_state,
                    bf16=precision == "bf16",
                    vel=cfg.use_velocity,
                )
            encoder = FastEncoder(model.encoder, encoder_precision)
        self.decoder: nn.Module = decoder
        self.encoder: nn.Module = encoder
        self._flat_edges: dict[tuple[int, int], tuple[Tensor, Tensor]] = {}
        self._encoder_pairs: dict[tuple[int, int], tuple[Tensor, Tensor]] = {}

    def flat_edges(self, b: int, n: int) -> tuple[Tensor, Tensor]:
        """Flat sender and receiver nodes [B * E] (b * n + node) of B fully connected graphs."""
        key = (b, n)
        if key not in self._flat_edges:
            senders, receivers = fully_connected(n)
            base = (torch.arange(b) * n).unsqueeze(1)
            self._flat_edges[key] = (
                (base + senders).reshape(-1),
                (base + receivers).reshape(-1),
            )
        return self._flat_edges[key]

    def encoder_pairs(self, b: int, n: int) -> tuple[Tensor, Tensor]:
        """Rows (2 sender, 2 receiver + 1) [2 B E] of the encoder's pair products per edge,
        and the embedding_bag offsets [B E]."""
        key = (b, n)
        if key not in self._encoder_pairs:
            fs, fr = self.flat_edges(b, n)
            pairs = torch.stack([2 * fs, 2 * fr + 1], dim=1).reshape(-1)
            self._encoder_pairs[key] = (pairs, torch.arange(0, pairs.shape[0], 2))
        return self._encoder_pairs[key]

    def encode(self, context_positions: Tensor, context_actions: Tensor) -> Tensor:
        """Edge logits [B, E, K] of the context window, as ``NRIModel.encode``."""
        x = self.model.encoder_input(context_positions, context_actions)
        b, n, _ = x.shape
        fr = self.flat_edges(b, n)[1]
        pairs, offsets = self.encoder_pairs(b, n)
        logits = self.encoder(x.reshape(b * n, -1), pairs, offsets, fr, 1.0 / (n - 1))
        return logits.view(b, n * (n - 1), -1)

    def __call__(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> ModelOutput:
        model = self.model
        model.check_input(inp, steps, edge_source)
        pos = inp.positions
        if pos.dtype != torch.float32 or inp.actions.dtype != torch.float32:
            raise TypeError(
                "for_inference takes float32 positions and actions, "
                f"got {pos.dtype} and {inp.actions.dtype}"
            )
        if pos.device.type != "cpu":
            raise ValueError(f"for_inference runs on the CPU, got positions on {pos.device}")
        with torch.inference_mode():
            logits = prob = None
            if inp.context_positions is not None and inp.context_actions is not None:
                logits = self.encode(inp.context_positions, inp.context_actions)
                prob = torch.softmax(logits, dim=-1)
            if edge_source == "true":
                senders, receivers = fully_connected(pos.shape[1])
                labels = edges_to_labels(inp.edges, senders, receivers).long()
                if labels.min() < 0 or labels.max() >= self.edge_types:
                    raise ValueError(
                        f"inp.edges labels must be in [0, edge_types={self.edge_types})"
                    )
            elif logits is None:
                raise ValueError(
                    "edge_source='inferred' needs inp.context_positions and inp.context_actions"
                )
            else:  # the snapshot is in eval mode with hard_eval: the argmax edges
                labels = logits.argmax(-1)
            fs, fr = self.flat_edges(pos.shape[0], pos.shape[1])
            preds = self.decoder(pos, inp.actions, labels, fs, fr, steps)
        return ModelOutput(predictions=preds, edge_logits=logits, edge_prob=prob)
