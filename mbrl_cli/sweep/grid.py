"""Sweep grids: `key=v1,v2` words, their cross product, and one cell's overrides.

A comma inside brackets or braces belongs to a YAML value (`plan.x=[1,2],[3,4]` sweeps two
lists), so values are split only at top-level commas.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass

from mbrl_cli.errors import UserError

SEED_KEY = "seed"


def split_values(raw: str) -> list[str]:
    values, depth, current = [], 0, []
    for char in raw:
        if char in "[{(":
            depth += 1
        elif char in "]})":
            depth -= 1
            if depth < 0:
                raise UserError(f"unbalanced brackets in '{raw}'")
        if char == "," and depth == 0:
            values.append("".join(current))
            current = []
        else:
            current.append(char)
    if depth != 0:
        raise UserError(f"unbalanced brackets in '{raw}'")
    values.append("".join(current))
    return values


@dataclass(frozen=True)
class Axis:
    key: str
    values: tuple[str, ...]


@dataclass(frozen=True)
class Cell:
    """One trial's settings: the swept keys and their raw (YAML) values, seed included."""

    values: tuple[tuple[str, str], ...]

    @property
    def overrides(self) -> list[str]:
        return [f"{key}={value}" for key, value in self.values]

    @property
    def group(self) -> dict[str, str]:
        """The cell without its seed: trials that differ only by seed share a group."""
        return {k: v for k, v in self.values if k != SEED_KEY}

    @property
    def group_label(self) -> str:
        return json.dumps(self.group, sort_keys=True)

    @property
    def name(self) -> str:
        """The trial's run name, from its settings: `horizon=5 use_value=true seed=1` (each
        key by its last part, unless two keys share it)."""
        keys = [key for key, _ in self.values]
        last = [key.rsplit(".", 1)[-1] for key in keys]
        shown = last if len(set(last)) == len(last) else keys
        return " ".join(f"{k}={v}" for k, (_, v) in zip(shown, self.values, strict=True))

    @property
    def seed(self) -> str | None:
        return dict(self.values).get(SEED_KEY)


def parse_grid(words: list[str]) -> list[Axis]:
    axes: list[Axis] = []
    for word in words:
        key, sep, raw = word.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"sweep word '{word}' is not of the form key=v1,v2,...")
        if any(axis.key == key for axis in axes):
            raise UserError(f"{key} is swept twice")
        values = split_values(raw)
        if any(not v.strip() for v in values):
            raise UserError(f"{key}: an empty value in '{raw}'")
        axes.append(Axis(key, tuple(values)))
    return axes


def cells(axes: list[Axis]) -> list[Cell]:
    """The cross product, in the order the words were given (the last varies fastest)."""
    keys = [axis.key for axis in axes]
    return [Cell(tuple(zip(keys, combo, strict=True)))
            for combo in itertools.product(*(axis.values for axis in axes))]  # fmt: skip
