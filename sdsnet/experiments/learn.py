"""``experiment=learn_bioreactor`` (the main job) and ``experiment=learn``: learning while controlling
(SPEC §2.6) on any plant — a network learns the inverse dynamics online from SDS-controlled
action–response pairs, then runs the plant's evaluation protocol with and without SDS feedback.

The run itself is the kernel's ``sdsnet.run.learn.OnlineLearning`` (other learning experiments run it
per cell); this module makes it the experiment ``learn``."""

from __future__ import annotations

from typing import ClassVar

from sdsnet.registry import register
from sdsnet.run.learn import OnlineLearning


class Learn(OnlineLearning):
    """``experiment=learn``: one online-learning run on the configured plant, network and perturbation
    (``OnlineLearning``), resumable from its checkpoints."""

    schema_name: ClassVar[str] = "learn"


register("experiment", Learn, "sdsnet.run.online.Learn")  # the name before sdsnet.experiments
