"""What a stage works on: the loop state of a pipeline and the context a stage receives.

It sits below both `stages/` (which read and fill it) and `pipeline/` (which owns it
across steps and checkpoints it), so neither reaches up into the other.
"""

from mbrl_cli.loop.context import StageContext, StageLog
from mbrl_cli.loop.state import Evaluation, LoopState

__all__ = ["Evaluation", "LoopState", "StageContext", "StageLog"]
