"""Dynamics models: the NRI (encoder + MLP/GRU decoders) and the baselines.

``build_model(ModelConfig(name=...))`` builds any of ``MODEL_NAMES`` and of the
authors' baselines ``PAPER_MODEL_NAMES``.
"""

from smgraph.models.base import (
    MODEL_NAMES,
    PAPER_MODEL_NAMES,
    DynamicsModel,
    ModelConfig,
    ModelInput,
    ModelOutput,
)
from smgraph.models.baselines import LastPosition, LinearBaseline, LSTMBaseline, MLPBaseline
from smgraph.models.nri import NRIModel
from smgraph.models.paper_baselines import LinearPaper, LSTMPaper, MLPPaper

__all__ = [
    "MODEL_NAMES",
    "PAPER_MODEL_NAMES",
    "DynamicsModel",
    "LSTMBaseline",
    "LSTMPaper",
    "LastPosition",
    "LinearBaseline",
    "LinearPaper",
    "MLPBaseline",
    "MLPPaper",
    "ModelConfig",
    "ModelInput",
    "ModelOutput",
    "NRIModel",
    "build_model",
]

_BUILDERS: dict[str, type[DynamicsModel]] = {
    "last": LastPosition,
    "linear": LinearBaseline,
    "mlp": MLPBaseline,
    "lstm": LSTMBaseline,
    "nri-mlp": NRIModel,
    "nri-rnn": NRIModel,
    "linear-paper": LinearPaper,
    "mlp-paper": MLPPaper,
    "lstm-paper": LSTMPaper,
}


def build_model(cfg: ModelConfig) -> DynamicsModel:
    """The model named ``cfg.name`` (one of ``MODEL_NAMES``), freshly initialised."""
    if not isinstance(cfg, ModelConfig):
        raise TypeError(f"cfg must be a ModelConfig, got {type(cfg).__name__}")
    if cfg.name not in _BUILDERS:
        raise ValueError(
            f"unknown model name {cfg.name!r}; choose one of {MODEL_NAMES + PAPER_MODEL_NAMES}"
        )
    return _BUILDERS[cfg.name](cfg)
