"""What a stage receives: the config, the env facts, the loop state and a logging handle."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mbrl_cli.config.schema import RunConfig
from mbrl_cli.console import Bar, progress_bar
from mbrl_cli.envs import EnvSpec, MbrlEnv
from mbrl_cli.loop.background import BackgroundWork
from mbrl_cli.loop.state import LoopState


class StageLog:
    """Metrics default to step = real env steps so far; `parent=True` mirrors them onto the
    pipeline's run (what dashboards and sweeps compare)."""

    def __init__(self, run: Any, parent: Any | None, state: LoopState) -> None:
        self._run = run
        self._parent = parent
        self._state = state

    @property
    def run_id(self) -> str:
        return self._run.run_id

    def metrics(
        self, values: dict[str, float], step: int | None = None, *, parent: bool = False
    ) -> None:
        at = self._state.env_steps if step is None else step
        self._run.log_metrics(values, at)
        if parent and self._parent is not None:
            self._parent.log_metrics(values, at)

    def file(self, path: Path, folder: str | None = None) -> str:
        return self._run.log_file(path, folder)

    def text(self, text: str, file_name: str) -> None:
        self._run.log_text(text, file_name)

    def scratch_dir(self) -> Path:
        return self._run.scratch_dir()


@dataclass
class StageContext:
    config: RunConfig
    spec: EnvSpec
    state: LoopState
    log: StageLog
    args: Mapping[str, Any]
    env: Callable[[str], MbrlEnv]
    device: Any
    stage: str
    in_loop: bool = False  # run by a loop block, not once
    status: str = ""  # where the pipeline is ("pass 3/5 · 600/1,000 real steps · eval -149.6")
    background: BackgroundWork | None = None  # where in-loop evaluations run, when overlapped

    def progress(self, label: str, total: int, unit: str = "") -> AbstractContextManager[Bar]:
        """A progress bar for one of the stage's loops, after the pipeline's status."""
        return progress_bar(label, total, unit, self.status)

    def produce(self, name: str, value: Any) -> None:
        """Hands an output to later stages in memory; it is logged as artifact `name`."""
        self.state.produce(name, value, self.stage)
