"""The numbers the Sensorimotor Graph paper reports, transcribed from its tables.

Source: ``paper/sensorimotor-graph.tex`` (Almeida, Schydlo, Dehban,
Santos-Victor). Values are stored in plain units (the paper prints them times a
power of ten; the ``*_SCALE`` constants give that power so a report can print
them the same way). MSE values are in normalised position units, as in the
paper; the inference times are milliseconds per iteration on one core of an
i7 2.6 GHz CPU.

The paper's LaTeX numbers its tables I-VII in this order: I the test sets,
II the model comparison, III the ablation, IV connectivity, V edge types,
VI prediction length, VII inference speed. The experiment report calls them
Tables 1-6 after the experiments (model comparison = Table 1, ...) and names
the paper's number beside each (``PAPER_TABLE``).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import Final

__all__ = [
    "ABLATION",
    "ABLATION_SCALE",
    "ABLATION_SPLITS",
    "CONNECTIVITY",
    "CONNECTIVITY_MSE_SCALE",
    "EDGE_TYPES",
    "EDGE_TYPES_SCALE",
    "INFERENCE_MS",
    "MODEL_COMPARISON",
    "MODEL_COMPARISON_SCALE",
    "PAPER_TABLE",
    "PREDICTION_STEPS",
    "PREDICTION_STEPS_SCALE",
    "ROW_LABELS",
    "SPLIT_DESCRIPTIONS",
]


def _frozen(d: dict) -> MappingProxyType:
    return MappingProxyType({k: (_frozen(v) if isinstance(v, dict) else v) for k, v in d.items()})


#: The paper's table number (its LaTeX order) of each experiment.
PAPER_TABLE: Final = _frozen(
    {
        "splits": "I",
        "model_comparison": "II",
        "ablation": "III",
        "connectivity": "IV",
        "edge_types": "V",
        "prediction_steps": "VI",
        "inference_speed": "VII",
    }
)

#: Paper Table I: what each test set varies.
SPLIT_DESCRIPTIONS: Final = _frozen(
    {
        "test_base": "overall generalisation: new combinations of motions, elasticities "
        "and configurations",
        "test_motion": "unseen motions: combinations of 3 other trigonometric functions, "
        "with noise",
        "test_config": "unseen configurations: 13 finger placements not in training",
        "test_fingers": "a different number of nodes: three- instead of four-finger hands",
        "test_shuffle": "a new order of points: training data with the node order shuffled",
    }
)

#: Row keys used throughout the experiments and their labels in the paper.
ROW_LABELS: Final = _frozen(
    {
        "last": "last position",
        "linear": "Linear",
        "mlp": "MLP",
        "lstm": "LSTM",
        "nri-mlp-unsupervised": "uns. NRI-mlp",
        "nri-rnn-unsupervised": "uns. NRI-rnn",
        "nri-mlp-supervised": "sup. NRI-mlp",
        "nri-rnn-supervised": "sup. NRI-rnn",
    }
)

#: Paper Table II printing scale of each column (MSE_5 x1e-4, MSE_10 x1e-3, MSEn_10 x1e-2).
MODEL_COMPARISON_SCALE: Final = _frozen({"mse_5": 1e-4, "mse_10": 1e-3, "msen_10": 1e-2})

#: Paper Table II: models on TestBase, all trained for 10 predicted steps.
MODEL_COMPARISON: Final = _frozen(
    {
        "last": {"mse_5": 6.597e-4, "mse_10": 1.656e-3, "msen_10": 2.333e-2},
        "linear": {"mse_5": 7.987e-4, "mse_10": 1.268e-3, "msen_10": 1.839e-2},
        "mlp": {"mse_5": 7.878e-4, "mse_10": 1.117e-3, "msen_10": 1.698e-2},
        "lstm": {"mse_5": 6.157e-4, "mse_10": 1.354e-3, "msen_10": 1.964e-2},
        "nri-mlp-unsupervised": {"mse_5": 4.962e-4, "mse_10": 1.336e-3, "msen_10": 1.926e-2},
        "nri-rnn-unsupervised": {"mse_5": 2.200e-4, "mse_10": 0.801e-3, "msen_10": 1.142e-2},
        "nri-mlp-supervised": {"mse_5": 4.753e-4, "mse_10": 1.281e-3, "msen_10": 1.846e-2},
        "nri-rnn-supervised": {"mse_5": 2.108e-4, "mse_10": 0.746e-3, "msen_10": 1.063e-2},
    }
)

#: The five test sets of the ablation, in the paper's column order.
ABLATION_SPLITS: Final = ("test_base", "test_motion", "test_config", "test_fingers", "test_shuffle")

#: Paper Table III printing scale (x1e-3).
ABLATION_SCALE: Final = 1e-3

#: Paper Table III: MSE_25 of models trained for 10 steps; ``None`` where the paper
#: prints "-" (the MLP takes a fixed-length vector and cannot read 9 nodes).
ABLATION: Final = _frozen(
    {
        "mlp": {
            "test_base": 2.250e-3,
            "test_motion": 1.051e-3,
            "test_config": 3.090e-3,
            "test_fingers": None,
            "test_shuffle": None,
        },
        "lstm": {
            "test_base": 4.762e-3,
            "test_motion": 6.786e-3,
            "test_config": 3.015e-3,
            "test_fingers": 2.843e-3,
            "test_shuffle": 3.323e-3,
        },
        "nri-rnn-supervised": {
            "test_base": 3.303e-3,
            "test_motion": 4.482e-3,
            "test_config": 2.056e-3,
            "test_fingers": 1.469e-3,
            "test_shuffle": 1.502e-3,
        },
    }
)

#: Paper Table IV printing scale of MSE_10 (x1e-4).
CONNECTIVITY_MSE_SCALE: Final = 1e-4

#: Paper Table IV: NRI-rnn edge recovery on TestBase.
CONNECTIVITY: Final = _frozen(
    {
        "supervised": {"mse_10": 7.499e-4, "edge_accuracy": 0.998, "edge_f1": 0.991},
        "unsupervised": {"mse_10": 8.062e-4, "edge_accuracy": 0.486, "edge_f1": 0.176},
    }
)

#: Paper Table V printing scale of MSE_10 (x1e-4).
EDGE_TYPES_SCALE: Final = 1e-4

#: Paper Table V: NRI-rnn MSE_10 with 2 or 3 edge types, keyed by edge types then training.
EDGE_TYPES: Final = _frozen(
    {
        2: {"supervised": 8.045e-4, "unsupervised": 8.206e-4},
        3: {"supervised": 7.588e-4, "unsupervised": 8.083e-4},
    }
)

#: Paper Table VI printing scale (x1e-3).
PREDICTION_STEPS_SCALE: Final = 1e-3

#: Paper Table VI: NRI-rnn trained with PS predicted steps (key), tested on MSE_k for
#: k = 5, 10, 15, 20, 25 (inner key).
PREDICTION_STEPS: Final = _frozen(
    {
        5: {5: 0.115e-3, 10: 0.840e-3, 15: 2.498e-3, 20: 5.307e-3, 25: 9.020e-3},
        10: {5: 0.114e-3, 10: 0.825e-3, 15: 2.433e-3, 20: 5.121e-3, 25: 8.615e-3},
        15: {5: 0.110e-3, 10: 0.785e-3, 15: 2.291e-3, 20: 4.785e-3, 25: 8.008e-3},
        20: {5: 0.099e-3, 10: 0.688e-3, 15: 1.935e-3, 20: 3.928e-3, 25: 6.518e-3},
        25: {5: 0.097e-3, 10: 0.647e-3, 15: 1.768e-3, 20: 3.501e-3, 25: 5.602e-3},
    }
)

#: Paper Table VII: inference time per iteration in milliseconds (one core, i7 2.6 GHz).
INFERENCE_MS: Final = _frozen({"mlp": 0.164, "nri-mlp": 99.8, "nri-rnn": 643.0, "lstm": 666.0})
