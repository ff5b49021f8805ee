"""The `actor` artifact: actor, critics, optimizers and the world model they live in, so
`mbrl evaluate --actor URI` needs nothing else."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from mbrl_cli.actor_critic.dreamer import ActorCritic
from mbrl_cli.config.schema import ActorConfig
from mbrl_cli.data.digests import (
    check_archive,
    check_format,
    format_stamp,
    locate_verified,
    write_meta,
)
from mbrl_cli.errors import UserError, cause
from mbrl_cli.models.checkpoint import ModelCheckpoint

FILE_NAME = "actor.pt"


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
        torch.save(self.payload(), path)
        write_meta(path, self.kind)
        return path

    @classmethod
    def load(cls, path: Path, device: torch.device | str = "cpu") -> ActorCheckpoint:
        file = locate_verified(path, FILE_NAME, "actor checkpoint")
        check_archive(file, "actor checkpoint")
        try:
            payload = torch.load(file, map_location=device, weights_only=True)
        except Exception as exc:
            raise UserError(f"actor checkpoint {file} cannot be read ({cause(exc)})") from None
        return cls.from_payload(payload, device, f"actor checkpoint {file}")

    def payload(self) -> dict[str, Any]:
        return {
            **format_stamp(),
            "actor_config": self.agent.cfg.model_dump(mode="json"),
            "agent": self.agent.state_dict(),
            "world_model": self.world.payload(),
        }

    @classmethod
    def from_payload(
        cls, payload: dict[str, Any], device: torch.device | str, where: str = "actor checkpoint"
    ) -> ActorCheckpoint:
        check_format(payload, where)
        world = ModelCheckpoint.from_payload(payload["world_model"], device, f"in {where}")
        try:
            cfg = ActorConfig.model_validate(payload["actor_config"])
            checkpoint = cls.fresh(cfg, world, torch.device(device))
            checkpoint.agent.load_state_dict(payload["agent"])
        except Exception as exc:
            raise UserError(f"{where} does not match its config ({cause(exc)})") from None
        return checkpoint
