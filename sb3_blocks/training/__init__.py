"""Training: configuration, curriculum, checkpoints and their averages (offline, and the
moving average a run evaluates), distillation into other networks, the run loop
(``python -m sb3_blocks.train``)."""

from sb3_blocks.training.averaging import average_models, last_checkpoints, save_average
from sb3_blocks.training.checkpoint import CheckpointError, latest_checkpoint, save_checkpoint
from sb3_blocks.training.config import ConfigError
from sb3_blocks.training.curriculum import Curriculum, CurriculumCallback, Stage
from sb3_blocks.training.distillation import distill
from sb3_blocks.training.ema import PolicyEMA
from sb3_blocks.training.her import MovedGoalHerReplayBuffer
from sb3_blocks.training.trainer import TrainArgs, Trainer, make_trainer, train
from sb3_blocks.training.warm_start import transfer_state

__all__ = [
    "CheckpointError",
    "ConfigError",
    "Curriculum",
    "CurriculumCallback",
    "MovedGoalHerReplayBuffer",
    "PolicyEMA",
    "Stage",
    "TrainArgs",
    "Trainer",
    "average_models",
    "distill",
    "last_checkpoints",
    "latest_checkpoint",
    "make_trainer",
    "save_average",
    "save_checkpoint",
    "train",
    "transfer_state",
]
