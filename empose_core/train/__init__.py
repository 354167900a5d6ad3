"""Training: experiment configs, the training loop (``empose train``) and torchrun/DDP support.

    from empose_core.train import load_experiment_config, train
    cfg = load_experiment_config("lgd_rnn_6_smoke", {"train": {"steps": 10}})
    summary = train(cfg, "runs/smoke")          # log.csv, checkpoints/{last,best}
    train(cfg, "runs/smoke", resume="runs/smoke")   # continue bit-exactly
"""
from empose_core.train.distributed import DistContext, setup_distributed
from empose_core.train.trainer import (CONFIG_DIR, ExperimentConfig, TrainConfig, ValConfig, config_names,
                                       experiment_from_dict, load_config_dict, load_experiment_config,
                                       resume_config, seed_everything, train, validate)

__all__ = [
    "CONFIG_DIR", "DistContext", "ExperimentConfig", "TrainConfig", "ValConfig", "config_names",
    "experiment_from_dict", "load_config_dict", "load_experiment_config", "resume_config", "seed_everything",
    "setup_distributed", "train", "validate",
]
