"""Training losses of the NRI ELBO and of supervised edge inference.

Normalisations follow NRI (Kipf et al. 2018) so that published loss values and
hyper-parameters (variance 5e-5, KL weight 1) carry over:

* ``nll_gaussian``  = sum over (N, S, D) of (pred - target)^2 / (2 variance), divided
  by B * N, i.e. summed over steps and coordinates, averaged over batch and nodes;
* ``kl_categorical`` = sum over (E, K) of q (log q - log prior), divided by B * n_nodes.

:func:`loss_terms` is the training objective of one batch for a
:class:`~smgraph.config.TrainConfig` (see :mod:`smgraph.train`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor

if TYPE_CHECKING:
    from smgraph.config import TrainConfig
    from smgraph.models.base import DynamicsModel, ModelInput, ModelOutput

__all__ = ["edge_cross_entropy", "edge_targets", "kl_categorical", "loss_terms", "nll_gaussian"]

_EPS = 1e-16


def nll_gaussian(
    pred: Tensor, target: Tensor, variance: float = 5e-5, add_const: bool = False
) -> Tensor:
    """Gaussian negative log-likelihood of target under N(pred, variance): scalar.

    pred, target: [B, N, S, D]. Sum over N, S, D, mean over B and N (as NRI); with
    ``add_const`` the constant 0.5 log(2 pi variance) per element is included.
    """
    if pred.shape != target.shape or pred.ndim != 4:
        raise ValueError(
            f"pred and target must both be [B, N, S, D], got {tuple(pred.shape)} "
            f"and {tuple(target.shape)}"
        )
    if not variance > 0:
        raise ValueError(f"variance must be > 0, got {variance}")
    neg_log_p = (pred - target) ** 2 / (2 * variance)
    total = neg_log_p.sum()
    if add_const:
        total = total + 0.5 * math.log(2 * math.pi * variance) * neg_log_p.numel()
    return total / (target.shape[0] * target.shape[1])


def kl_categorical(prob: Tensor, prior: Tensor | None, n_nodes: int) -> Tensor:
    """KL(q || prior) of the edge-type posterior, summed over edges, / (B * n_nodes): scalar.

    prob: [B, E, K] edge-type probabilities (softmax of the logits). prior: [K]
    probabilities (e.g. [0.9, 0.05, 0.05] for a sparse graph) or None for uniform 1/K.
    """
    if prob.ndim != 3:
        raise ValueError(f"prob must be [B, E, K], got shape {tuple(prob.shape)}")
    if not isinstance(n_nodes, int) or n_nodes < 1:
        raise ValueError(f"n_nodes must be an int >= 1, got {n_nodes!r}")
    k = prob.shape[-1]
    if prior is None:
        log_prior = torch.full((k,), -math.log(k), dtype=prob.dtype, device=prob.device)
    else:
        prior = torch.as_tensor(prior, dtype=prob.dtype, device=prob.device)
        if prior.shape != (k,):
            raise ValueError(f"prior must have shape [K={k}], got {tuple(prior.shape)}")
        if (prior <= 0).any() or abs(float(prior.sum()) - 1.0) > 1e-4:
            raise ValueError("prior must be positive and sum to 1")
        log_prior = prior.log()
    kl = prob * (torch.log(prob + _EPS) - log_prior)
    return kl.sum() / (prob.shape[0] * n_nodes)


def edge_cross_entropy(logits: Tensor, true_labels: Tensor) -> Tensor:
    """Mean cross-entropy of edge-type logits [B, E, K] against labels [B, E] (int64)."""
    if logits.ndim != 3 or true_labels.shape != logits.shape[:2]:
        raise ValueError(
            f"logits must be [B, E, K] and true_labels [B, E], got {tuple(logits.shape)} "
            f"and {tuple(true_labels.shape)}"
        )
    return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), true_labels.reshape(-1).long())


def edge_targets(inp: ModelInput) -> torch.Tensor:
    """True edge labels [B, E] over ``graph.fully_connected(N)``."""
    from smgraph.graph import edges_to_labels, fully_connected

    assert inp.edges is not None
    senders, receivers = fully_connected(inp.positions.shape[1], inp.positions.device)
    return edges_to_labels(inp.edges, senders, receivers)


def loss_terms(
    cfg: TrainConfig,
    model: DynamicsModel,
    inp: ModelInput,
    prior: torch.Tensor | None,
    steps: int | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor], ModelOutput]:
    """The training objective of one batch of ``steps`` predicted frames (default
    ``cfg.train_steps``) and its parts (detached scalar tensors, for logging; read with
    ``.item()`` once per epoch so a GPU is not synchronised per part)."""
    steps = cfg.train_steps if steps is None else steps
    burn = model.burn_in
    target = inp.positions[:, :, burn : burn + steps]
    if cfg.is_nri and cfg.edges == "supervised":
        out = model(inp, steps, edge_source="true")
        nll = nll_gaussian(out.predictions, target, cfg.variance)
        ce = edge_cross_entropy(out.edge_logits, edge_targets(inp))
        loss = nll + ce
        parts = {"nll": nll.detach(), "edge_ce": ce.detach()}
    elif cfg.is_nri:
        out = model(inp, steps, edge_source="inferred")
        nll = nll_gaussian(out.predictions, target, cfg.variance)
        kl = kl_categorical(out.edge_prob, prior, inp.positions.shape[1])
        loss = nll + kl
        parts = {"nll": nll.detach(), "kl": kl.detach()}
    else:
        out = model(inp, steps, edge_source="inferred")
        loss = nll_gaussian(out.predictions, target, cfg.variance)
        parts = {"nll": loss.detach()}
    with torch.no_grad():
        parts["mse"] = torch.mean((out.predictions - target) ** 2)
    return loss, parts, out
