"""The `actor` artifact: actor, critics, optimizers and the world model they live in, so
`mbrl evaluate --actor URI` needs nothing else."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from mbrl_cli.actor_critic.dreamer import ActorCritic
from mbrl_cli.config.schema import ActorConfig
from mbrl_cli.data.episodes import file_digest
from mbrl_cli.errors import UserError
from mbrl_cli.models.checkpoint import ModelCheckpoint

FILE_NAME = "actor.pt"
META_NAME = "meta.json"


class ActorCheckpoint:
    kind = "actor"

    def __init__(self, agent: ActorCritic, world: ModelCheckpoint) -> None:
        self.agent = agent
        self.world = world

    @classmethod
    def fresh(
        cls, cfg: ActorConfig, world: ModelCheckpoint, device: torch.device
    ) -> ActorCheckpoint:
        agent = ActorCritic(cfg, world.model.latent_dim, world.model.action_dim, device)
        return cls(agent, world)

    def save(self, directory: Path) -> Path:
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / FILE_NAME
        payload = {
            "actor_config": self.agent.cfg.model_dump(mode="json"),
            "agent": self.agent.state_dict(),
            "world_model": self.world.payload(),
        }
        torch.save(payload, path)
        (directory / META_NAME).write_text(
            json.dumps({"kind": self.kind, "sha256": file_digest(path)}, indent=2)
        )
        return path

    @classmethod
    def load(cls, path: Path, device: torch.device | str = "cpu") -> ActorCheckpoint:
        path = Path(path)
        file = path / FILE_NAME if path.is_dir() else path
        if not file.is_file():
            raise UserError(f"actor checkpoint not found: {file}")
        meta = file.parent / META_NAME
        if meta.is_file() and json.loads(meta.read_text()).get("sha256") != file_digest(file):
            raise UserError(f"actor checkpoint {file}: content digest does not match")
        try:
            payload = torch.load(file, map_location=device, weights_only=True)
            cfg = ActorConfig.model_validate(payload["actor_config"])
            world = ModelCheckpoint.from_payload(payload["world_model"], device)
        except UserError:
            raise
        except Exception as exc:
            raise UserError(
                f"actor checkpoint {file} cannot be read ({type(exc).__name__})"
            ) from None
        checkpoint = cls.fresh(cfg, world, torch.device(device))
        checkpoint.agent.load_state_dict(payload["agent"])
        return checkpoint
