"""Dynamics models: the NRI (encoder + MLP/GRU decoders) and the baselines.

``build_model(ModelConfig(name=...))`` builds any of ``MODEL_NAMES``.
"""

from smgraph.models.base import (
    MODEL_NAMES,
    DynamicsModel,
    ModelConfig,
    ModelInput,
    ModelOutput,
)
from smgraph.models.baselines import LastPosition, LinearBaseline, LSTMBaseline, MLPBaseline
from smgraph.models.nri import NRIModel

__all__ = [
    "MODEL_NAMES",
    "DynamicsModel",
    "LSTMBaseline",
    "LastPosition",
    "LinearBaseline",
    "MLPBaseline",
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
}


def build_model(cfg: ModelConfig) -> DynamicsModel:
    """The model named ``cfg.name`` (one of ``MODEL_NAMES``), freshly initialised."""
    if not isinstance(cfg, ModelConfig):
        raise TypeError(f"cfg must be a ModelConfig, got {type(cfg).__name__}")
    if cfg.name not in _BUILDERS:
        raise ValueError(f"unknown model name {cfg.name!r}; choose one of {MODEL_NAMES}")
    return _BUILDERS[cfg.name](cfg)
