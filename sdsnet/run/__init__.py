"""Train / evaluate as plain ``run(cfg)`` functions, logging, checkpoints and figures."""

from sdsnet.run.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from sdsnet.run.experiment import evaluate, prepare, train
from sdsnet.run.setup import build

__all__ = ["train", "evaluate", "prepare", "build", "save_checkpoint", "load_checkpoint", "CheckpointError"]
