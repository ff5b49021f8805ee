"""Pipeline files: `stages:` is an ordered list of stage steps and at most one loop block.

    stages:
      - {stage: collect, with: {seed_phase: true}}
      - loop: [fit-model, collect, evaluate]
      - {stage: evaluate, with: {final: true}}

A step is a stage name or `{stage: NAME, with: {...}}` (structural arguments that the
stage interprets, never user settings: those live at config addresses). The loop runs
until `loop.env_steps` real env steps have been spent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from mbrl_cli.errors import UserError
from mbrl_cli.resources import bundled_dir
from mbrl_cli.stages import STAGES


@dataclass(frozen=True)
class StageStep:
    stage: str
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class LoopBlock:
    steps: tuple[StageStep, ...]


@dataclass(frozen=True)
class Pipeline:
    name: str
    description: str
    steps: tuple[StageStep | LoopBlock, ...]

    def count(self, stage: str) -> int:
        """How many steps run `stage` (a loop block's steps counted once)."""
        return sum(
            inner.stage == stage
            for step in self.steps
            for inner in (step.steps if isinstance(step, LoopBlock) else (step,))
        )

    def describe(self) -> str:
        """One line: `collect -> loop [fit-model -> collect -> evaluate] -> evaluate(final)`."""

        def step_text(step: StageStep) -> str:
            args = ",".join(f"{k}={v}" for k, v in step.args.items())
            return f"{step.stage}({args})" if args else step.stage

        parts = [
            f"loop until loop.env_steps [{' -> '.join(step_text(s) for s in step.steps)}]"
            if isinstance(step, LoopBlock)
            else step_text(step)
            for step in self.steps
        ]
        return " -> ".join(parts)

    def stage_names(self) -> list[str]:
        names: list[str] = []
        for step in self.steps:
            for inner in step.steps if isinstance(step, LoopBlock) else (step,):
                if inner.stage not in names:
                    names.append(inner.stage)
        return names


def _stage_step(item: Any, where: str) -> StageStep:
    if isinstance(item, str):
        name, args = item, {}
    elif isinstance(item, dict) and "stage" in item and set(item) <= {"stage", "with"}:
        name, args = item["stage"], dict(item.get("with") or {})
    else:
        raise UserError(f"{where}: a step is a stage name or {{stage: NAME, with: {{...}}}}")
    if name not in STAGES:
        raise UserError(f"{where}: unknown stage '{name}' (known: {', '.join(sorted(STAGES))})")
    return StageStep(name, args)


def parse_pipeline(name: str, data: Any, where: str) -> Pipeline:
    if not isinstance(data, dict) or not isinstance(data.get("stages"), list):
        raise UserError(f"{where}: a pipeline needs a `stages:` list")
    steps: list[StageStep | LoopBlock] = []
    for index, item in enumerate(data["stages"]):
        at = f"{where}: stages[{index}]"
        if isinstance(item, dict) and set(item) == {"loop"}:
            if any(isinstance(s, LoopBlock) for s in steps):
                raise UserError(f"{at}: only one loop block is allowed")
            inner = item["loop"]
            if not isinstance(inner, list) or not inner:
                raise UserError(f"{at}: `loop:` needs a list of stage steps")
            steps.append(LoopBlock(tuple(_stage_step(s, at) for s in inner)))
        else:
            steps.append(_stage_step(item, at))
    return Pipeline(name, str(data.get("description", "")), tuple(steps))


def load_pipeline(name: str) -> Pipeline:
    """A bundled pipeline by name, or a pipeline file given explicitly as a .yaml path."""
    if name.endswith((".yaml", ".yml")):
        path = Path(name)
        if not path.is_file():
            raise UserError(f"pipeline: file not found: {name}")
        return parse_pipeline(path.stem, _read(path), str(path))
    folder = bundled_dir("pipelines")
    known = sorted(p.stem for p in folder.glob("*.yaml"))
    if name not in known:
        raise UserError(
            f"pipeline: unknown pipeline '{name[:80]}' (known: {', '.join(known)}; "
            "or a .yaml file path)"
        )
    path = folder / f"{name}.yaml"
    return parse_pipeline(name, _read(path), str(path))


def _read(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot be read as YAML text ({type(exc).__name__})") from None
    except yaml.YAMLError as exc:
        raise UserError(f"{path}: invalid YAML ({exc})") from None
