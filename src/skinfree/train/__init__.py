"""Training the transfer networks: configs, data order, checkpoints, the loop, DDP, and the train-a-run recipe."""

from skinfree.train.checkpoint import load_run
from skinfree.train.config import DataConfig, OptimConfig, TrainConfig, make_train_config, paper_config
from skinfree.train.run import train_run
from skinfree.train.trainer import TrainingInterrupted, evaluate_network, train

__all__ = [
    "DataConfig",
    "OptimConfig",
    "TrainConfig",
    "TrainingInterrupted",
    "evaluate_network",
    "load_run",
    "make_train_config",
    "paper_config",
    "train",
    "train_run",
]
