"""Model configuration (one source of defaults) and the network factory.

:class:`ModelConfig` describes every estimator kind with one flat dataclass (YAML section ``model:``):

============  ================================================================================
kind          network
============  ================================================================================
``lgd_rnn``   LGD RNN: LSTM initial estimate + N learned-gradient-descent steps (the paper's best)
``lgd``       LGD without RNN ("Ours no RNN"): per-frame MLP initial estimate + N LGD steps
``birnn``     bidirectional LSTM baseline (``causal: true`` makes it unidirectional for live use)
``resnet``    frame-wise residual MLP baseline
``joint_mapper`` two-stage denoiser, stage one: LSTM sensors -> 22 joints + orientations
``lgd_ik``    two-stage denoiser, stage two: LGD on the 22 joints (IK) -> pose and shape
``two_stage`` both stages combined (``empose model combine``); ``stages`` holds their configs
============  ================================================================================

Fields whose meaning depends on the kind:

* ``hidden``: width of the LGD MLPs (and of the no-RNN init MLPs); for ``resnet`` the residual
  width (1024 in the supplement); for ``birnn`` the LSTM size per direction (256).
* ``num_layers``: ``resnet`` residual blocks (5) or ``birnn`` LSTM layers (2); unused by LGD
  (its LSTM depth is ``rnn_layers``, its MLP depth ``num_blocks``).
* ``input_dropout``: dropout on the inputs of an LSTM (``lgd_rnn``, ``birnn``).
* ``mlp_dropout``: dropout inside the LGD MLPs; ``shape_dropout`` inside the baselines' shape head.
* ``joint_mapper`` uses ``hidden`` (LSTM size per direction), ``num_layers``, ``bidirectional``,
  ``causal`` (unidirectional, for live use; wins over ``bidirectional``), ``input_dropout`` and
  ``mapper_window`` (a bidirectional mapper's inference window; ``empose model combine`` sets it to
  the mapper run's ``data.window``);
  ``lgd_ik`` uses the LGD fields ``hidden``, ``num_blocks``, ``num_iterations``, ``step_size``,
  ``mlp_dropout``, ``batch_norm``, ``average_shape``, ``use_gradient``, ``analytic_init`` (its inputs are always all
  22 joints with position and orientation; ``use_*`` and ``sensors`` only matter for rendering the
  sensors of the final estimate). ``two_stage`` takes both from ``stages: {mapper: {...}, ik: {...}}``.

The defaults are the LGD RNN 6 settings of the supplement (Tab. 5) with this project's deploy
choices (``normalisation='deploy'``, ``use_mask=True``). ``paper_*`` configs in
``empose_core/configs`` switch to the reference's choices (``normalisation='paper'``,
``use_mask=False``, ``faithful_leaked_recon=True``).

``output``: only ``'axis_angle'`` (66 numbers, the reference) is implemented; ``'6d'`` is
reserved and rejected with an InputError.
"""
from __future__ import annotations

from dataclasses import dataclass

from torch import nn

from empose_core.errors import InputError

KINDS: tuple[str, ...] = ("lgd_rnn", "lgd", "birnn", "resnet", "joint_mapper", "lgd_ik", "two_stage")
#: kinds that estimate body pose and shape from sensors (evaluation, streaming)
POSE_KINDS: tuple[str, ...] = ("lgd_rnn", "lgd", "birnn", "resnet", "two_stage")
NORMALISATIONS: tuple[str, ...] = ("deploy", "paper")
OUTPUTS: tuple[str, ...] = ("axis_angle",)
SENSOR_SETS: tuple[str, ...] = ("6", "12")


@dataclass
class ModelConfig:
    """Everything needed to build an estimator (and nothing about training)."""

    kind: str = "lgd_rnn"
    sensors: str = "6"                 # '6' (S_CONFIG_6) or '12'
    normalisation: str = "deploy"      # 'deploy' (live: back-sensor frame) or 'paper' (reference: GT root)
    use_positions: bool = True
    use_orientations: bool = True
    use_mask: bool = True              # append the 0/1 sensor-validity mask to the input (reference: False)
    output: str = "axis_angle"
    body_model: str = "default"        # 'default' (embedded) or a model file used for rendering/FK
    # LGD (lgd_rnn, lgd)
    rnn_hidden: int = 512
    rnn_layers: int = 2
    hidden: int = 512
    num_blocks: int = 2
    num_iterations: int = 2            # N: 2 for 6 sensors, 4 for 12
    step_size: float = 0.1             # alpha
    input_dropout: float = 0.0
    mlp_dropout: float = 0.0
    batch_norm: bool = True
    average_shape: bool = True
    use_gradient: bool = True
    faithful_leaked_recon: bool = False  # add the reference's hidden weight-1 sum_i L_r(Omega^i) to the loss
    analytic_init: bool = False        # lgd_ik: start from the pose read off the joint orientations (+ MLP correction)
    # baselines (birnn, resnet)
    num_layers: int = 2
    bidirectional: bool = True
    causal: bool = False
    mapper_window: int = 0             # joint_mapper, bidirectional: inference in windows of N frames (0: whole)
    shape_hidden: int = 256
    shape_dropout: float = 0.0
    # two_stage: the configs of the two stages ({"mapper": {...}, "ik": {...}}, ModelConfig fields)
    stages: dict | None = None

    def __post_init__(self) -> None:
        self.sensors = str(self.sensors)
        checks = (("kind", self.kind, KINDS), ("sensors", self.sensors, SENSOR_SETS),
                  ("normalisation", self.normalisation, NORMALISATIONS))
        for key, value, valid in checks:
            if value not in valid:
                raise InputError(f"model.{key} must be one of {list(valid)}, got {value!r}")
        if self.output not in OUTPUTS:
            raise InputError(f"model.output {self.output!r} is not implemented; valid: {list(OUTPUTS)}")
        if not (self.use_positions or self.use_orientations):
            raise InputError("model.use_positions and model.use_orientations are both false: no input left")
        if self.analytic_init and self.kind != "lgd_ik":
            raise InputError(f"model.analytic_init is an option of the lgd_ik stage (its inputs are joint "
                             f"orientations), not of a {self.kind} model")
        for key in ("rnn_hidden", "rnn_layers", "hidden", "num_layers", "shape_hidden"):
            if getattr(self, key) < 1:
                raise InputError(f"model.{key} must be positive, got {getattr(self, key)}")
        for key in ("num_blocks", "num_iterations", "mapper_window"):
            if getattr(self, key) < 0:
                raise InputError(f"model.{key} must be >= 0, got {getattr(self, key)}")
        for key in ("input_dropout", "mlp_dropout", "shape_dropout"):
            if not 0.0 <= getattr(self, key) < 1.0:
                raise InputError(f"model.{key} must be in [0, 1), got {getattr(self, key)}")
        if self.kind == "two_stage":
            if not isinstance(self.stages, dict) or set(self.stages) != {"mapper", "ik"}:
                raise InputError("model.stages of a two_stage model must be {mapper: {...}, ik: {...}} "
                                 "(build it with: empose model combine --mapper RUN --ik RUN --out DIR)")
            kinds = (self.mapper_config.kind, self.ik_config.kind)
            if kinds != ("joint_mapper", "lgd_ik"):
                raise InputError(f"model.stages: the mapper must be a joint_mapper and the ik an lgd_ik model, "
                                 f"got {kinds[0]} and {kinds[1]}")

    @property
    def mapper_config(self) -> "ModelConfig":
        """The joint-mapper stage of a ``two_stage`` model."""
        from empose_core.config import from_dict

        return from_dict(ModelConfig, dict(self.stages["mapper"]), prefix="model.stages.mapper.")

    @property
    def ik_config(self) -> "ModelConfig":
        """The IK stage of a ``two_stage`` model."""
        from empose_core.config import from_dict

        return from_dict(ModelConfig, dict(self.stages["ik"]), prefix="model.stages.ik.")

    @property
    def is_offline_only(self) -> bool:
        """True when the model needs future frames (a bidirectional LSTM: a ``birnn`` or
        ``joint_mapper`` with ``bidirectional`` and not ``causal``, or a ``two_stage`` model whose
        mapper is one); such a model sees whole sequences and cannot stream."""
        if self.kind == "two_stage":
            return self.mapper_config.is_offline_only
        return self.kind in ("birnn", "joint_mapper") and self.bidirectional and not self.causal

    @property
    def num_sensors(self) -> int:
        return int(self.sensors)

    @property
    def is_lgd(self) -> bool:
        return self.kind in ("lgd_rnn", "lgd")

    @property
    def is_pose_model(self) -> bool:
        """True for kinds that output body pose and shape from sensors (not a single two-stage stage)."""
        return self.kind in POSE_KINDS


def lgd_config(cfg: ModelConfig):
    """The :class:`~empose_core.models.lgd.LGDConfig` of an ``lgd_rnn``/``lgd`` model config."""
    from empose_core.models.lgd import LGDConfig

    return LGDConfig(num_sensors=cfg.num_sensors, use_positions=cfg.use_positions,
                     use_orientations=cfg.use_orientations, use_mask=cfg.use_mask,
                     use_rnn=cfg.kind == "lgd_rnn", rnn_hidden=cfg.rnn_hidden, rnn_layers=cfg.rnn_layers,
                     hidden=cfg.hidden, num_blocks=cfg.num_blocks, num_iterations=cfg.num_iterations,
                     step_size=cfg.step_size, input_dropout=cfg.input_dropout, mlp_dropout=cfg.mlp_dropout,
                     batch_norm=cfg.batch_norm, average_shape=cfg.average_shape, use_gradient=cfg.use_gradient,
                     faithful_leaked_recon=cfg.faithful_leaked_recon)


def baseline_config(cfg: ModelConfig):
    """The :class:`~empose_core.models.baselines.BaselineConfig` of a ``birnn``/``resnet`` model config."""
    from empose_core.models.baselines import BaselineConfig

    return BaselineConfig(kind=cfg.kind, num_sensors=cfg.num_sensors, use_positions=cfg.use_positions,
                          use_orientations=cfg.use_orientations, use_mask=cfg.use_mask, hidden=cfg.hidden,
                          num_layers=cfg.num_layers, bidirectional=cfg.bidirectional, causal=cfg.causal,
                          input_dropout=cfg.input_dropout, shape_hidden=cfg.shape_hidden,
                          shape_dropout=cfg.shape_dropout, average_shape=cfg.average_shape)


def mapper_config(cfg: ModelConfig):
    """The :class:`~empose_core.models.two_stage.JointMapperConfig` of a ``joint_mapper`` model config."""
    from empose_core.models.two_stage import JointMapperConfig

    return JointMapperConfig(num_sensors=cfg.num_sensors, use_positions=cfg.use_positions,
                             use_orientations=cfg.use_orientations, use_mask=cfg.use_mask, hidden=cfg.hidden,
                             num_layers=cfg.num_layers, bidirectional=cfg.bidirectional and not cfg.causal,
                             input_dropout=cfg.input_dropout, window=cfg.mapper_window)


def ik_config(cfg: ModelConfig):
    """The :class:`~empose_core.models.lgd.LGDConfig` of an ``lgd_ik`` model config."""
    from empose_core.models.two_stage import ik_lgd_config

    return ik_lgd_config(hidden=cfg.hidden, num_blocks=cfg.num_blocks, num_iterations=cfg.num_iterations,
                         step_size=cfg.step_size, mlp_dropout=cfg.mlp_dropout, batch_norm=cfg.batch_norm,
                         average_shape=cfg.average_shape, use_gradient=cfg.use_gradient,
                         analytic_init=cfg.analytic_init)


def build_model(cfg: ModelConfig) -> nn.Module:
    """The bare network of ``cfg`` (LGDModel, BiRNNBaseline, ResNetBaseline, JointMapper or
    TwoStageNet), float32, CPU.

    The body model is not part of it; :class:`~empose_core.models.estimator.Estimator` adds the
    renderer and the feature building around it.
    """
    if cfg.is_lgd:
        from empose_core.models.lgd import LGDModel

        return LGDModel(lgd_config(cfg))
    if cfg.kind in ("joint_mapper", "lgd_ik", "two_stage"):
        from empose_core.models.lgd import LGDModel
        from empose_core.models.two_stage import JointMapper, TwoStageNet

        if cfg.kind == "joint_mapper":
            return JointMapper(mapper_config(cfg))
        if cfg.kind == "lgd_ik":
            return LGDModel(ik_config(cfg))
        return TwoStageNet(mapper_config(cfg.mapper_config), ik_config(cfg.ik_config))
    from empose_core.models.baselines import BiRNNBaseline, ResNetBaseline

    return (ResNetBaseline if cfg.kind == "resnet" else BiRNNBaseline)(baseline_config(cfg))


def count_parameters(module: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable) parameters; the body model holds none (buffers only)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
