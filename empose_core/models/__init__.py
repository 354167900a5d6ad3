"""Estimators: LGD RNN, LGD, BiRNN, ResNet; their configs, losses and checkpoints.

    from empose_core.models import ModelConfig, build_estimator, load_checkpoint
    est = build_estimator(ModelConfig(kind="lgd_rnn", sensors="6"))
    out = est(batch)                      # theta (N, T, 66), beta (N, T, 10), joints (N, T, 22, 3), ...
    est, info = load_checkpoint("runs/x/checkpoints/best")   # or a shipped name

Frames and units: the normalised frame of the model's normalisation (SMPL axes: y up, facing +z,
+x = the subject's left), metres, radians (axis-angle).
"""
from empose_core.models.checkpoint import (export_checkpoint, load_checkpoint, load_train_state,
                                           resolve_checkpoint, save_checkpoint, save_train_state,
                                           shipped_checkpoints)
from empose_core.models.config import KINDS, ModelConfig, build_model, count_parameters
from empose_core.models.estimator import Estimator, build_estimator
from empose_core.models.losses import LossConfig, baseline_loss, estimator_loss, lgd_loss

__all__ = [
    "KINDS", "ModelConfig", "build_model", "count_parameters", "Estimator", "build_estimator",
    "LossConfig", "lgd_loss", "baseline_loss", "estimator_loss",
    "save_checkpoint", "load_checkpoint", "export_checkpoint", "resolve_checkpoint", "shipped_checkpoints",
    "save_train_state", "load_train_state",
]
