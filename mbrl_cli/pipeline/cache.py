"""The stage cache: a stage whose inputs, settings, RNG state and code match a FINISHED
run is not run again; its artifacts are used instead.

A key hashes the stage's name and structural arguments, the config sections it reads
(with `seed`, `device` and `env`), the identity of each input artifact (its sha256 when
it came from outside, the producing stage's key when an earlier cached stage made it),
the RNG states it starts from and the code digest. A stage that runs more than once in a
pipeline (the online loop's) has no key: its artifacts are the last pass's, not one
pass's. The run that really computed a result records `stage_state.json`: the RNG states
after it and what it changed in the loop state, so a reusing pipeline goes on exactly as
if the stage had run.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from mbrl_cli.config.schema import RunConfig
from mbrl_cli.data import OpenEpisode
from mbrl_cli.data.digests import META_NAME, file_digest, read_meta
from mbrl_cli.loop.state import Evaluation, LoopState
from mbrl_cli.pipeline.artifacts import load_artifact
from mbrl_cli.pipeline.provenance import code_digest
from mbrl_cli.stages import STAGES
from mbrl_cli.tracking import RunLog, TrackingStore
from mbrl_cli.tracking import tags as tag

STATE_FILE = "stage_state.json"


def _sha(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()


def rng_fingerprint(state: LoopState) -> str:
    return _sha([state.rng.bit_generator.state, torch.get_rng_state().tolist()])


def stage_key(
    config: RunConfig,
    stage: str,
    args: dict[str, Any],
    reads: tuple[str, ...],  # the stage's config sections
    input_keys: dict[str, str],
    state: LoopState,
) -> str:
    sections = {name: getattr(config, name).model_dump(mode="json") for name in reads}
    return _sha(
        {
            "stage": stage,
            "args": args,
            "seed": config.seed,
            "device": config.device,
            "env": config.env.model_dump(mode="json"),
            "sections": sections,
            "inputs": input_keys,
            "rng": rng_fingerprint(state),
            # a collection that goes on with a running episode is another collection
            "open_episode": state.open_episode and state.open_episode.to_json(),
            "code": code_digest(),
        }
    )[:32]


def input_digest(path: Path) -> str:
    """An external artifact's identity: the sha256 its meta.json records, else its bytes'."""
    folder = path if path.is_dir() else path.parent
    meta = folder / META_NAME
    if meta.is_file():
        recorded = read_meta(meta).get("sha256")
        if recorded:
            return str(recorded)
    if path.is_file():
        return file_digest(path)
    return _sha(sorted(file_digest(p) for p in path.rglob("*") if p.is_file()))


def state_after(state: LoopState, steps_before: int, evaluations_before: int) -> str:
    return json.dumps(
        {
            "loop_rng": state.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state().tolist(),
            "env_steps_spent": state.env_steps - steps_before,
            "open_episode": state.open_episode and state.open_episode.to_json(),
            "evaluations": [  # steps relative to the stage's start
                {**asdict(e), "env_steps": e.env_steps - steps_before}
                for e in state.evaluations[evaluations_before:]
            ],
        }
    )


def apply_state_after(state: LoopState, text: str) -> None:
    saved = json.loads(text)
    state.rng.bit_generator.state = saved["loop_rng"]
    torch.set_rng_state(torch.tensor(saved["torch_rng"], dtype=torch.uint8))
    for evaluation in saved["evaluations"]:
        state.evaluations.append(
            Evaluation(**{**evaluation, "env_steps": state.env_steps + evaluation["env_steps"]})
        )
    state.env_steps += int(saved["env_steps_spent"])
    if saved.get("open_episode"):  # the served stage left this episode running: go on with it
        state.open_episode = OpenEpisode.from_json(saved["open_episode"])


class StageCache:
    """The cache as one pipeline run uses it: keys its once-only steps, serves a FINISHED
    run's result in place of running a step, and records each computed result for later."""

    def __init__(self, store: TrackingStore, config: RunConfig, device: Any, reuse: bool) -> None:
        self.store = store
        self.config = config
        self.device = device
        self.reuse = reuse
        self.reused_uris: dict[str, str] = {}  # artifact name -> the URI it was reused from

    def key(self, stage: str, args: dict[str, Any], state: LoopState) -> str | None:
        """None when some input has no key to vouch for it (made in the loop)."""
        definition = STAGES[stage]
        given = [n for n in definition.inputs if n in state.artifacts]
        keys = {n: k for n in given if (k := state.artifact_keys.get(n)) is not None}
        if len(keys) < len(given):
            return None
        return stage_key(self.config, stage, args, definition.reads(self.config), keys, state)

    def serve(self, key: str, state: LoopState, run: RunLog) -> bool:
        """Takes a cached stage's artifacts, RNG states and results instead of running it;
        False when no FINISHED run has this key (or reuse is off)."""
        hit = self.store.finished_stage_run(key) if self.reuse else None
        if hit is None:
            return False
        outputs = [n for n in hit.tags.get(tag.OUTPUTS, "").split(",") if n]
        for name in outputs:
            uri = f"runs:/{hit.run_id}/{name}"
            state.artifacts[name] = load_artifact(name, self.store.fetch_artifact(uri), self.device)
            state.producers.pop(name, None)
            state.artifact_keys[name] = f"{key}/{name}"
            self.reused_uris[name] = uri
        apply_state_after(state, self.store.read_text_artifact(hit.run_id, STATE_FILE))
        run.set_tags({tag.REUSED_FROM: hit.run_id})
        run.log_metrics(dict(hit.metrics), state.env_steps)
        return True

    def record(
        self, key: str, run: RunLog, produced: list[str], state: LoopState, since: tuple[int, int]
    ) -> None:
        """Marks `run` as the computed result for `key`; `since` is (env steps, evaluations)
        before the stage ran."""
        run.set_tags({tag.STAGE_KEY: key, tag.OUTPUTS: ",".join(produced)})
        run.log_text(state_after(state, *since), STATE_FILE)
