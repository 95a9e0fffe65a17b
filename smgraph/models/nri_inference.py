"""Inference-only rollout of a trained nri-rnn: fused products, optional bf16 or int8 weights.

``NRIModel.for_inference(precision)`` returns an :class:`RNNInference`, a snapshot of
the model's weights prepacked for one precision; calling it is ``model(inp, steps,
edge_source)`` in eval mode (one-hot edges, no dropout), inside ``torch.inference_mode``.

What it changes, per GRU step (all exact in float32):

* the new hidden state feeds two products, the next step's message node products
  (``h W1``) and the output MLP's first layer (``h Wo1``): one product with the
  concatenated ``[W1 | Wo1]`` ([H, (2t + 1) H]); the edge gathers index its rows;
* the bias-free hidden-gate product and the output MLP run with preallocated
  per-type outputs, activations in place.

Precisions (``PRECISIONS``): ``"fp32"`` is the same function as the model (to float
rounding); ``"bf16"`` stores the weights of the five large products in bfloat16,
prepacked for oneDNN (AMX / AVX512-BF16 on CPUs that have it), and rounds their
inputs to bfloat16; everything else (the encoder, gathers, activations, the GRU
state, the sums at the receivers, the position update) stays float32. ``"int8"``
quantises the same weights per output channel (dynamic int8 activations, the
``torch.ao`` dynamic-quantisation kernels). The encoder always runs in float32, so
the inferred graph is the model's own.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import torch
import torch.nn.functional as F
from torch import Tensor

from smgraph.graph import edges_to_labels, fully_connected
from smgraph.models.base import ModelInput, ModelOutput, step_actions

if TYPE_CHECKING:
    from smgraph.models.nri import NRIModel

__all__ = ["PRECISIONS", "PackedLinear", "Precision", "RNNInference", "bf16_supported"]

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


class PackedLinear:
    """act(x W + b) with W [n_in, n_out] prepacked for one precision.

    ``__call__(x [M, n_in])`` takes ``input_dtype`` (float32, or bfloat16 for "bf16")
    and returns [M, n_out] in ``output_dtype`` (bfloat16 for "bf16", else float32).
    """

    def __init__(
        self,
        weight: Tensor,
        bias: Tensor | None,
        precision: str,
        act: str = "none",
        rows_hint: int = 12,
    ) -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        if act not in ACTIVATIONS:
            raise ValueError(f"act must be one of {ACTIVATIONS}, got {act!r}")
        if weight.ndim != 2:
            raise ValueError(f"weight must be [n_in, n_out], got shape {tuple(weight.shape)}")
        self.precision, self.act = precision, act
        self.n_out = weight.shape[1]
        w = weight.detach().to(torch.float32, copy=True)  # a snapshot, never the parameter
        b = None if bias is None else bias.detach().to(torch.float32, copy=True)
        if precision == "fp32":
            self.weight, self.bias = w.contiguous(), b
        elif precision == "bf16":
            if not bf16_supported():
                raise ValueError("precision='bf16' needs oneDNN bfloat16 support on this CPU")
            wb = w.T.contiguous().to(torch.bfloat16)  # [n_out, n_in], oneDNN's layout
            self.weight = torch.ops.mkldnn._reorder_linear_weight(wb, rows_hint)
            if b is None:
                b = w.new_zeros(self.n_out)
            self.bias = b.to(torch.bfloat16)
        else:
            scale = w.abs().amax(0).clamp_min(1e-12) / 127.0  # per output channel
            zero = torch.zeros(self.n_out, dtype=torch.long)
            qw = torch.quantize_per_channel(w.T.contiguous(), scale, zero, 0, torch.qint8)
            self.weight = torch.ops.quantized.linear_prepack(qw, b)
            self.bias = None

    @property
    def input_dtype(self) -> torch.dtype:
        return torch.bfloat16 if self.precision == "bf16" else torch.float32

    @property
    def output_dtype(self) -> torch.dtype:
        return self.input_dtype

    def __call__(self, x: Tensor, out: Tensor | None = None) -> Tensor:
        """x [M, n_in] -> [M, n_out]; ``out`` (fp32 only) receives the result."""
        if self.precision == "bf16":
            return torch.ops.mkldnn._linear_pointwise(x, self.weight, self.bias, self.act, [], "")
        if self.precision == "int8":
            if self.act == "relu":
                return torch.ops.quantized.linear_relu_dynamic(x, self.weight, False)
            y = torch.ops.quantized.linear_dynamic(x, self.weight, False)
        elif self.bias is None:
            y = torch.mm(x, self.weight, out=out) if out is not None else x @ self.weight
        elif out is not None:
            y = torch.addmm(self.bias, x, self.weight, out=out)
        else:
            y = torch.addmm(self.bias, x, self.weight)
        if self.act == "relu":
            return y.relu_()
        if self.act == "tanh":
            return y.tanh_()
        return y


class RNNInference:
    """Eval-mode nri-rnn rollout from a snapshot of the model's weights, in one precision.

    ``__call__(inp, steps, edge_source)`` -> :class:`ModelOutput` like ``model.eval()(...)``;
    predictions [B, N, steps, D] float32. Built by :meth:`NRIModel.for_inference`; a
    snapshot: rebuild it after the model's weights change.
    """

    def __init__(self, model: NRIModel, precision: str = "fp32") -> None:
        from smgraph.models.nri import RNNDecoder

        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        if not isinstance(model.decoder, RNNDecoder):
            raise ValueError(f"for_inference needs an 'nri-rnn' model, got {model.name!r}")
        if not model.cfg.hard_eval:
            raise ValueError("for_inference needs ModelConfig.hard_eval=True (one-hot edges)")
        self.model = model
        self.precision = precision
        dec = model.decoder
        msg = dec.messages
        t, h = msg.types, msg.n_hid
        self.types, self.n_hid, self.first_type = t, h, msg.first_type
        self.stride = 2 * t + 1  # rows of one node in the fused product: 2t message halves + Wo1
        with torch.no_grad():
            out = dec.out
            w_cat = torch.cat([msg.w1, out.fc1.weight], dim=1)  # [H, (2t + 1) H]
            b_cat = torch.cat([msg.b1.reshape(-1), msg.b1.new_zeros(t * h), out.fc1.bias])
            self.fused = PackedLinear(w_cat, b_cat, precision)
            # fp32: each type's product into its rows of one buffer, one tanh_ after
            act2 = "none" if precision == "fp32" else "tanh"
            self.second = [PackedLinear(msg.w2[k], msg.b2[k], precision, act2) for k in range(t)]
            self.gates = PackedLinear(dec.hidden_gates.weight, None, precision)
            self.fc2 = PackedLinear(out.fc2.weight, out.fc2.bias, precision, "relu")
            self.fc3_w = out.fc3.weight.detach().clone()
            self.fc3_b = out.fc3.bias.detach().clone()
            ig = dec.input_gates
            self.ig_w = ig.weight.detach().clone()
            self.ig_b = ig.bias.detach().clone()
            # every edge of type k from a zero state carries m_k (EdgeMessages.flat_zero)
            self.zero_msgs = msg.act(
                torch.baddbmm(msg.b2.unsqueeze(1), msg.act(msg.b1).unsqueeze(1), msg.w2)
            ).squeeze(1)  # [t, H]

    def __call__(self, inp: ModelInput, steps: int, edge_source: str = "inferred") -> ModelOutput:
        model = self.model
        model.check_input(inp, steps, edge_source)
        cfg = model.cfg
        with torch.inference_mode():
            pos = inp.positions
            n = pos.shape[1]
            senders, receivers = fully_connected(n, pos.device)
            logits = prob = None
            if inp.context_positions is not None and inp.context_actions is not None:
                was_training = model.training
                model.eval()
                try:
                    logits = model.encode(inp.context_positions, inp.context_actions)
                finally:
                    model.train(was_training)
                prob = torch.softmax(logits, dim=-1)
            if edge_source == "true":
                labels = edges_to_labels(inp.edges, senders, receivers)
                if labels.min() < 0 or labels.max() >= cfg.edge_types:
                    raise ValueError(
                        f"inp.edges labels must be in [0, edge_types={cfg.edge_types})"
                    )
            else:
                if logits is None:
                    raise ValueError(
                        "edge_source='inferred' needs inp.context_positions and inp.context_actions"
                    )
                labels = logits.argmax(-1)
            rel = F.one_hot(labels, cfg.edge_types).to(pos.dtype)
            preds = self._rollout(pos, inp.actions, rel, senders, receivers, steps)
        return ModelOutput(predictions=preds, edge_logits=logits, edge_prob=prob)

    def _rollout(
        self, pos: Tensor, actions: Tensor, rel: Tensor, senders: Tensor, receivers: Tensor, steps
    ) -> Tensor:
        """Burn-in + rollout on node-major flat tensors -> [B, N, steps, D] float32."""
        model = self.model
        groups = model.decoder.messages.groups(rel, senders, receivers, pos.shape[1])
        t, hid, stride = self.types, self.n_hid, self.stride
        low = self.fused.input_dtype
        # rows of the fused product viewed [B*N*stride, H]: (f, half, k) -> f*stride + half*t + k
        two_t = 2 * t
        rows_s = groups.rows_s // two_t * stride + groups.rows_s % two_t
        rows_r = groups.rows_r // two_t * stride + t + groups.rows_r % t
        recv = groups.receivers
        bounds = groups.bounds
        bi, vel = model.burn_in, model.cfg.use_velocity
        b, n, _, d = pos.shape
        bn = b * n
        frames = pos[:, :, :bi].permute(2, 0, 1, 3).reshape(bi, bn, d)
        s_dim = model.state_dim
        # the actions are the same for every node of a window: their part of the input
        # gates is one [B, 3H] row per step, broadcast over the nodes
        acts = torch.stack(
            [step_actions(actions, s, model.cfg.action_frames) for s in range(bi - 1 + steps)]
        )  # [steps', B, A*F]
        gi_act = torch.addmm(self.ig_b, acts.reshape(-1, acts.shape[-1]), self.ig_w[s_dim:])
        gi_act = gi_act.view(acts.shape[0], b, 1, -1)
        if b > 1:
            gi_act = gi_act.expand(-1, b, n, -1).reshape(acts.shape[0], bn, -1)
        else:
            gi_act = gi_act.view(acts.shape[0], -1)  # [steps', 3H], an addmm bias row
        w_state = self.ig_w[:s_dim]
        hidden = pos.new_zeros(bn, hid)
        agg = pos.new_zeros(bn, hid)
        if groups.types.numel():
            agg.index_add_(0, recv, self.zero_msgs.index_select(0, groups.types))
        fp32 = self.precision == "fp32"
        n_edges = recv.numel()
        # buffers reused by every step: the gathered pre-activations and (fp32) the messages
        ga, gb = pos.new_empty(n_edges, hid), pos.new_empty(n_edges, hid)
        msgs = pos.new_empty(n_edges, hid) if fp32 else None
        gh = pos.new_empty(bn, 3 * hid) if fp32 else None
        recv_k = [recv[lo:hi] for _, lo, hi in bounds]
        preds: list[Tensor] = []
        prev = None
        fused = None
        for s in range(bi - 1 + steps):
            x = frames[s] if s < bi else preds[-1]
            if vel:
                v = x - prev if prev is not None else torch.zeros_like(x)
                st = torch.cat([x, v], dim=1)
            else:
                st = x
            gi = torch.addmm(gi_act[s], st, w_state)
            if fused is not None:  # messages of the hidden state; step 0's are zero_msgs
                agg = pos.new_zeros(bn, hid)
                if bounds:
                    rows = fused.view(-1, hid)
                    if rows.dtype != torch.float32:
                        rows = rows.float()
                    torch.index_select(rows, 0, rows_s, out=ga)
                    torch.index_select(rows, 0, rows_r, out=gb)
                    a = ga.add_(gb).tanh_()
                    if fp32:
                        for k, lo, hi in bounds:
                            self.second[k](a[lo:hi], out=msgs[lo:hi])
                        agg.index_add_(0, recv, msgs.tanh_())
                    else:
                        a = a.to(low)
                        for (k, lo, hi), r in zip(bounds, recv_k, strict=True):
                            agg.index_add_(0, r, self.second[k](a[lo:hi]).float())
            if fp32:
                g = self.gates(agg, out=gh)
            else:
                g = self.gates(agg.to(low)).float()
            rz = torch.sigmoid(gi[:, : 2 * hid] + g[:, : 2 * hid])
            cand = torch.tanh(torch.addcmul(gi[:, 2 * hid :], rz[:, :hid], g[:, 2 * hid :]))
            hidden = torch.lerp(cand, hidden, rz[:, hid:])
            fused = self.fused(hidden if fp32 else hidden.to(low))  # [B*N, stride * H]
            if s >= bi - 1:
                y = self.fc2(fused.view(-1, hid)[two_t::stride].relu())  # rows of Wo1
                if y.dtype != torch.float32:
                    y = y.float()
                preds.append(torch.addmm(self.fc3_b, y, self.fc3_w).add_(x))
            prev = x
        return torch.stack(preds, dim=1).view(b, n, steps, d)
