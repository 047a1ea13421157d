"""The experiment kernel: ``train`` / ``evaluate`` / ``analyze`` as plain functions of a resolved config,
the ``RunContext`` every experiment writes through, the shared builders, checkpoints and figures."""

from sdsnet.run.builders import build
from sdsnet.run.checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from sdsnet.run.context import RunContext
from sdsnet.run.experiment import Experiment, analyze, evaluate, make_experiment, metric_value, prepare, train
from sdsnet.run.export import export

__all__ = [
    "train",
    "evaluate",
    "analyze",
    "export",
    "prepare",
    "make_experiment",
    "metric_value",
    "Experiment",
    "RunContext",
    "build",
    "save_checkpoint",
    "read_checkpoint",
    "CheckpointError",
]
