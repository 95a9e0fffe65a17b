"""Inference-only rollout of a trained nri-rnn: fused products, optional bf16 or int8 weights.

``NRIModel.for_inference(precision)`` returns an :class:`RNNInference`, a snapshot of
the model's weights prepacked for one precision; calling it is ``model(inp, steps,
edge_source)`` in eval mode (one-hot edges, no dropout), inside ``torch.inference_mode``.

What it changes (all exact in float32):

* the new hidden state feeds two products, the next step's message node products
  (``h W1``) and the output MLP's first layer (``h Wo1``): one product with the
  concatenated ``[W1 | Wo1]`` ([H, (2t + 1) H]); the edge gathers index its rows;
* the action part of the input gates is one row per step (the actions are the
  same for every node), the gathers write into buffers reused by every step;
* the GRU loop is a TorchScript module (:class:`RolloutDecoder`), so the ~30 ops of a
  step run without the Python interpreter between them (``script=False`` keeps it eager).

Precisions (``PRECISIONS``): ``"fp32"`` is the same function as the model (to float
rounding); ``"bf16"`` stores the weights of the five large products in bfloat16,
prepacked for oneDNN (AMX / AVX512-BF16 on CPUs that have it), and rounds their
inputs to bfloat16; everything else (the encoder, gathers, activations, the GRU
state, the sums at the receivers, the position update) stays float32. ``"int8"``
quantises the same weights per output channel, activations dynamically per tensor
(the kernels behind ``torch.ao.quantization.quantize_dynamic``). The encoder always
runs in float32, so the inferred graph is the model's own.
"""

import copy
import itertools
import warnings
from typing import TYPE_CHECKING, Literal

import torch
from torch import Tensor, nn

from smgraph.graph import fully_connected
from smgraph.models.base import ModelInput, ModelOutput, step_actions

if TYPE_CHECKING:
    from smgraph.models.nri import NRIModel

__all__ = [
    "PRECISIONS",
    "Precision",
    "RNNInference",
    "RolloutDecoder",
    "bf16_supported",
    "packed_linear",
]

Precision = Literal["fp32", "bf16", "int8"]
PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "int8")
ACTIVATIONS: tuple[str, ...] = ("none", "relu", "tanh")


def bf16_supported() -> bool:
    """Whether oneDNN's prepacked bfloat16 linear runs on this CPU."""
    try:
        return bool(
            torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()
        )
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
        scalars: list[int | float | complex | None] = []  # TorchScript's Scalar?[]
        return torch.ops.mkldnn._linear_pointwise(
            x.to(torch.bfloat16), self.packed, self.bias, self.act, scalars, ""
        )


class _LinearInt8(nn.Module):
    """act(x W + b) with W int8 per output channel, x quantised per call: float32 in and out."""

    act: str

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

    def forward(self, x: Tensor) -> Tensor:
        if self.act == "relu":
            return torch.ops.quantized.linear_relu_dynamic(x, self.packed, False)
        y = torch.ops.quantized.linear_dynamic(x, self.packed, False)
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
            raise ValueError("precision='bf16' needs oneDNN bfloat16 support on this CPU")
        return _LinearBF16(w, b, act, rows_hint)
    return _LinearInt8(w, b, act)


class RolloutDecoder(nn.Module):
    """The GRU loop of the rollout on node-major flat tensors, scriptable.

    ``forward(frames [bi, BN, D], gi_act [S, 3H] or [S, BN, 3H], agg0 [BN, H], rows_s,
    rows_r [M], recv [t] receivers of each type's edges, starts [t + 1] type offsets,
    total = S steps, bi, vel) -> predictions [BN, steps, D]``.
    """

    hid: int
    stride: int

    def __init__(
        self,
        fused: nn.Module,
        second: list[nn.Module],
        gates: nn.Module,
        fc2: nn.Module,
        fc3_w: Tensor,
        fc3_b: Tensor,
        w_state: Tensor,
        hid: int,
    ) -> None:
        super().__init__()
        self.fused, self.gates, self.fc2 = fused, gates, fc2
        self.second = nn.ModuleList(second)
        self.register_buffer("fc3_w", fc3_w, persistent=False)
        self.register_buffer("fc3_b", fc3_b, persistent=False)
        self.register_buffer("w_state", w_state, persistent=False)
        self.hid = hid
        self.stride = 2 * len(second) + 1  # rows of one node in the fused product

    def forward(
        self,
        frames: Tensor,
        gi_act: Tensor,
        agg0: Tensor,
        rows_s: Tensor,
        rows_r: Tensor,
        recv: list[Tensor],
        starts: list[int],
        total: int,
        bi: int,
        vel: bool,
    ) -> Tensor:
        hid, stride = self.hid, self.stride
        bn = frames.shape[1]
        hidden = torch.zeros(bn, hid, dtype=frames.dtype)
        agg = agg0
        ga = torch.empty(rows_s.shape[0], hid, dtype=frames.dtype)
        gb = torch.empty(rows_s.shape[0], hid, dtype=frames.dtype)
        fused = torch.empty(0, dtype=frames.dtype)
        preds: list[Tensor] = []
        prev = frames[0]
        for s in range(total):
            x = frames[s] if s < bi else preds[-1]
            st = torch.cat([x, x - prev], dim=1) if vel else x  # v = 0 at the first frame
            gi = torch.addmm(gi_act[s], st, self.w_state)
            if s > 0:  # messages of the hidden state; step 0's are agg0 (zero state)
                agg = torch.zeros(bn, hid, dtype=frames.dtype)
                if rows_s.shape[0] > 0:
                    rows = fused.view(-1, hid).float()
                    torch.index_select(rows, 0, rows_s, out=ga)
                    torch.index_select(rows, 0, rows_r, out=gb)
                    a = ga.add_(gb).tanh_()
                    for k, layer in enumerate(self.second):
                        lo, hi = starts[k], starts[k + 1]
                        if hi > lo:
                            agg.index_add_(0, recv[k], layer(a[lo:hi]).float())
            g = self.gates(agg).float()
            rz = torch.sigmoid(gi[:, : 2 * hid] + g[:, : 2 * hid])
            cand = torch.tanh(torch.addcmul(gi[:, 2 * hid :], rz[:, :hid], g[:, 2 * hid :]))
            hidden = torch.lerp(cand, hidden, rz[:, hid:])
            fused = self.fused(hidden)  # [BN, stride * H]: message node products | Wo1 h
            if s >= bi - 1:
                y = self.fc2(fused.view(-1, hid)[stride - 1 :: stride].relu()).float()
                preds.append(torch.addmm(self.fc3_b, y, self.fc3_w).add_(x))
            prev = x
        return torch.stack(preds, dim=1)


class RNNInference:
    """Eval-mode nri-rnn rollout from a snapshot of the model's weights, in one precision.

    ``__call__(inp, steps, edge_source)`` -> :class:`ModelOutput` like ``model.eval()(...)``;
    predictions [B, N, steps, D] float32. Built by :meth:`NRIModel.for_inference`; a
    snapshot: rebuild it after the model's weights change.
    """

    def __init__(self, model: "NRIModel", precision: str = "fp32", script: bool = True) -> None:
        from smgraph.models.nri import RNNDecoder

        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        if not isinstance(model.decoder, RNNDecoder):
            raise ValueError(f"for_inference needs an 'nri-rnn' model, got {model.name!r}")
        if not model.cfg.hard_eval:
            raise ValueError("for_inference needs ModelConfig.hard_eval=True (one-hot edges)")
        # a snapshot: the encoder and the checks run on a frozen eval-mode copy
        model = copy.deepcopy(model).eval().requires_grad_(False)
        self.model = model
        self.precision = precision
        dec = model.decoder
        msg = dec.messages
        t, h = msg.types, msg.n_hid
        self.types, self.n_hid = t, h
        with torch.no_grad():
            out = dec.out
            w_cat = torch.cat([msg.w1, out.fc1.weight], dim=1)  # [H, (2t + 1) H]
            b_cat = torch.cat([msg.b1.reshape(-1), msg.b1.new_zeros(t * h), out.fc1.bias])
            ig = dec.input_gates
            s_dim = model.state_dim
            self.ig_w_act = ig.weight[s_dim:].detach().clone()
            self.ig_b = ig.bias.detach().clone()
            decoder = RolloutDecoder(
                fused=packed_linear(w_cat, b_cat, precision),
                second=[packed_linear(msg.w2[k], msg.b2[k], precision, "tanh") for k in range(t)],
                gates=packed_linear(dec.hidden_gates.weight, None, precision),
                fc2=packed_linear(out.fc2.weight, out.fc2.bias, precision, "relu"),
                fc3_w=out.fc3.weight.detach().clone(),
                fc3_b=out.fc3.bias.detach().clone(),
                w_state=ig.weight[:s_dim].detach().clone(),
                hid=h,
            )
            # every edge of type k from a zero state carries m_k (EdgeMessages.flat_zero)
            self.zero_msgs = msg.act(
                torch.baddbmm(msg.b2.unsqueeze(1), msg.act(msg.b1).unsqueeze(1), msg.w2)
            ).squeeze(1)  # [t, H]
        self.scripted = script
        self.decoder: nn.Module = decoder
        if script:
            with warnings.catch_warnings():  # torch 2.15 marks torch.jit.script deprecated
                warnings.simplefilter("ignore", FutureWarning)
                self.decoder = torch.jit.script(decoder)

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
            senders, receivers = fully_connected(pos.shape[1], pos.device)
            # the snapshot is in eval mode with hard_eval: one-hot edges
            rel, _, logits, prob = model.decoding_edges(inp, edge_source, senders, receivers)
            preds = self._rollout(pos, inp.actions, rel, senders, receivers, steps)
        return ModelOutput(predictions=preds, edge_logits=logits, edge_prob=prob)

    def _rollout(
        self, pos: Tensor, actions: Tensor, rel: Tensor, senders: Tensor, receivers: Tensor, steps
    ) -> Tensor:
        """Burn-in + rollout -> [B, N, steps, D] float32."""
        model = self.model
        b, n, _, d = pos.shape
        groups = model.decoder.messages.groups(rel, senders, receivers, n)
        t = self.types
        # rows of the fused product viewed [B*N*(2t+1), H]: (f, half, k) -> f*(2t+1) + half*t + k
        two_t, stride = 2 * t, 2 * t + 1
        rows_s = groups.rows_s // two_t * stride + groups.rows_s % two_t
        rows_r = groups.rows_r // two_t * stride + t + groups.rows_r % t
        counts = torch.bincount(groups.types, minlength=t).tolist()
        starts = [0]
        for c in counts:
            starts.append(starts[-1] + c)
        recv = [groups.receivers[lo:hi] for lo, hi in itertools.pairwise(starts)]
        bi = model.burn_in
        bn = b * n
        frames = pos[:, :, :bi].permute(2, 0, 1, 3).reshape(bi, bn, d)
        total = bi - 1 + steps
        # the actions are the same for every node of a window: their part of the input
        # gates is one [B, 3H] row per step, broadcast over the nodes
        acts = torch.stack(
            [step_actions(actions, s, model.cfg.action_frames) for s in range(total)]
        )
        gi_act = torch.addmm(self.ig_b, acts.reshape(-1, acts.shape[-1]), self.ig_w_act)
        if b > 1:
            gi_act = gi_act.view(total, b, 1, -1).expand(-1, b, n, -1).reshape(total, bn, -1)
        agg0 = pos.new_zeros(bn, self.n_hid)
        if groups.types.numel():
            agg0.index_add_(0, groups.receivers, self.zero_msgs.index_select(0, groups.types))
        preds = self.decoder(
            frames, gi_act, agg0, rows_s, rows_r, recv, starts, total, bi, model.cfg.use_velocity
        )
        return preds.view(b, n, steps, d)
