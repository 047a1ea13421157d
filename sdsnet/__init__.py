"""sdsnet: robust neurocontrol with static and dynamic state feedback (SDS) through inverse dynamics."""

from __future__ import annotations

__version__ = "0.1.0"
