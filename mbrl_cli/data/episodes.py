"""A dataset of whole episodes, the replay buffer of online loops and the `dataset` artifact.

Storage is flat: episode e of length T contributes T+1 rows of per-step observations
(`observations`, and `states`, `goals`, `achieved` where the task has them) and T rows of
per-transition arrays (`actions`, `rewards`, `terminated`, `truncated`, `successes`).
`episode_lengths` splits them. uint8 frames stay uint8.
"""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mbrl_cli.data.digests import file_digest, locate_verified, write_meta
from mbrl_cli.errors import UserError, cause

FILE_NAME = "episodes.npz"
PER_OBS = ("observations", "states", "goals", "achieved", "latents")
PER_TRANSITION = ("actions", "rewards", "terminated", "truncated", "successes")


@dataclass(frozen=True)
class Chunk:
    """One file of an append-only copy of episodes: `count` episodes from `start` on."""

    file: str
    start: int
    count: int
    sha256: str

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class Episodes:
    """Append-only episodes; flat arrays are concatenated lazily and cached."""

    kind = "dataset"

    def __init__(self) -> None:
        self._episodes: list[dict[str, np.ndarray]] = []
        self._flat: dict[str, np.ndarray] | None = None
        # the chunks this object's episodes were written to so far (`write_chunks`): being
        # append-only, those stay true, and the next write adds only the episodes after them
        self._chunks: list[Chunk] = []
        self._lineage = secrets.token_hex(6)

    # -- building ---------------------------------------------------------------
    def add(self, episode: dict[str, np.ndarray]) -> None:
        steps = len(episode["actions"])
        if steps == 0:
            return
        for key in PER_OBS:
            if key in episode and len(episode[key]) != steps + 1:
                raise ValueError(f"{key} needs {steps + 1} rows, has {len(episode[key])}")
        if self._episodes and set(episode) != set(self._episodes[0]):
            raise ValueError("every episode must carry the same arrays")
        self._episodes.append(episode)
        self._flat = None

    def extend(self, other: Episodes) -> None:
        for episode in other:
            self.add(episode)

    # -- reading ----------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._episodes)

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        return iter(self._episodes)

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        return self._episodes[index]

    @property
    def num_transitions(self) -> int:
        return int(sum(len(e["actions"]) for e in self._episodes))

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(self._episodes[0]) if self._episodes else ()

    def returns(self) -> np.ndarray:
        return np.array([float(e["rewards"].sum()) for e in self._episodes])

    def flat(self) -> dict[str, np.ndarray]:
        if self._flat is None:
            self._flat = _flatten(self._episodes)
        return self._flat

    # -- append-only chunks (pipeline checkpoints) --------------------------------------
    def write_chunks(self, folder: Path) -> tuple[list[Chunk], list[Path]]:
        """Writes the episodes added since the last call as one new chunk file in `folder`;
        returns every chunk that holds this object's episodes, and the files just written.
        A checkpoint so costs what was collected since the one before, not the whole buffer."""
        done = sum(chunk.count for chunk in self._chunks)
        if done == len(self._episodes):
            return list(self._chunks), []
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{self._lineage}-{done:07d}.npz"
        np.savez(path, **_flatten(self._episodes[done:]))
        self._chunks.append(Chunk(path.name, done, len(self._episodes) - done, file_digest(path)))
        return list(self._chunks), [path]

    @classmethod
    def read_chunks(cls, folder: Path, chunks: list[Chunk], what: str) -> Episodes:
        """The episodes of `chunks`, each file checked against its digest first."""
        episodes = cls()
        for chunk in chunks:
            path = folder / chunk.file
            if not path.is_file() or file_digest(path) != chunk.sha256:
                raise UserError(f"{what}: {path} is missing or does not match its digest")
            with np.load(path) as data:
                arrays = {k: data[k] for k in data.files}
            _check_layout(arrays, f"{what}: {path.name}")
            episodes.extend(cls.from_flat(arrays))
            if len(episodes) != chunk.start + chunk.count:
                raise UserError(f"{what}: {path.name} does not hold episodes {chunk.start}+")
        if chunks:  # appending goes on in the same files
            episodes._chunks = list(chunks)
            episodes._lineage = chunks[0].file.split("-", 1)[0]
        return episodes

    # -- files --------------------------------------------------------------------
    def save(self, directory: Path) -> Path:
        """Writes `episodes.npz` and `meta.json` (counts and content digest) into a folder."""
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / FILE_NAME
        np.savez(path, **self.flat())
        write_meta(path, self.kind, episodes=len(self), transitions=self.num_transitions,
                   keys=list(self.keys))  # fmt: skip
        return path

    @classmethod
    def load(cls, path: Path) -> Episodes:
        """From a saved folder (digest checked) or a bare `.npz` file."""
        npz = locate_verified(path, FILE_NAME, "dataset")
        try:
            with np.load(npz) as data:
                arrays = {k: data[k] for k in data.files}
        except Exception as exc:
            raise UserError(f"dataset {npz} cannot be read ({cause(exc)})") from None
        if "episode_lengths" not in arrays or "actions" not in arrays:
            raise UserError(f"dataset {npz} is not an mbrl episodes file")
        _check_layout(arrays, f"dataset {npz}")
        return cls.from_flat(arrays)

    @classmethod
    def from_flat(cls, arrays: dict[str, np.ndarray]) -> Episodes:
        episodes = cls()
        lengths = arrays.pop("episode_lengths")
        obs_at = trans_at = 0
        for steps in lengths.tolist():
            episode = {}
            for key, values in arrays.items():
                if key in PER_OBS:
                    episode[key] = values[obs_at : obs_at + steps + 1]
                else:
                    episode[key] = values[trans_at : trans_at + steps]
            episodes.add(episode)
            obs_at += steps + 1
            trans_at += steps
        return episodes


def _flatten(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    keys = tuple(episodes[0]) if episodes else ()
    flat = {k: np.concatenate([e[k] for e in episodes]) for k in keys}
    flat["episode_lengths"] = np.array([len(e["actions"]) for e in episodes], dtype=np.int64)
    return flat


FLOAT_KEYS = ("actions", "rewards", "successes")
BOOL_KEYS = ("terminated", "truncated")


def _check_layout(arrays: dict[str, np.ndarray], what: str) -> None:
    """Shapes and kinds a saved dataset must have before it is split into episodes: a
    file that is not what it claims is refused naming the key, not crashed on later."""
    lengths = arrays["episode_lengths"]
    if lengths.ndim != 1 or lengths.dtype.kind not in "iu" or (lengths < 1).any():
        raise UserError(f"{what}: episode_lengths must be positive integers, one per episode")
    steps, episodes = int(lengths.sum()), len(lengths)
    for key, values in arrays.items():
        if key == "episode_lengths":
            continue
        rows = steps + episodes if key in PER_OBS else steps
        if values.ndim == 0 or len(values) != rows:
            raise UserError(
                f"{what}: {key} has {values.shape[0] if values.ndim else 0} rows, but the "
                f"episode_lengths ({episodes} episodes, {steps} steps) need {rows}"
            )
        if key in FLOAT_KEYS and values.dtype.kind != "f":
            raise UserError(f"{what}: {key} must be floating point, not {values.dtype}")
        if key in BOOL_KEYS and values.dtype.kind != "b":
            raise UserError(f"{what}: {key} must be boolean, not {values.dtype}")
        if key in PER_OBS and values.dtype.kind not in "fiu":
            raise UserError(f"{what}: {key} must be numbers, not {values.dtype}")
    if arrays["actions"].ndim != 2:
        raise UserError(
            f"{what}: actions must be [steps, action_dim], not {arrays['actions'].shape}"
        )
