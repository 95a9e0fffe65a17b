"""Dynamics models: the NRI (encoder + MLP/GRU decoders) and the baselines."""

from smgraph.models.base import (
    MODEL_NAMES,
    DynamicsModel,
    ModelConfig,
    ModelInput,
    ModelOutput,
)

__all__ = ["MODEL_NAMES", "DynamicsModel", "ModelConfig", "ModelInput", "ModelOutput"]
