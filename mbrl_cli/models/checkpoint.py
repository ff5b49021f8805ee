"""The `model` artifact: weights, optimizer state and the config and env facts that built
them, so a checkpoint loads back into the same classes with no other input."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from mbrl_cli.config.schema import ModelConfig
from mbrl_cli.data.digests import (
    check_archive,
    check_format,
    format_stamp,
    locate_verified,
    write_meta,
)
from mbrl_cli.envs import EnvSpec
from mbrl_cli.errors import UserError, cause
from mbrl_cli.models import build_model
from mbrl_cli.models.interface import WorldModel
from mbrl_cli.models.training import ModelTrainer

FILE_NAME = "model.pt"


class ModelCheckpoint:
    """A world model with its trainer, as it lives in a pipeline's loop state."""

    kind = "model"

    def __init__(self, model: WorldModel, cfg: ModelConfig, spec: EnvSpec) -> None:
        self.model = model
        self.cfg = cfg
        self.spec = spec
        self.trainer = ModelTrainer(model, cfg)

    @classmethod
    def fresh(cls, cfg: ModelConfig, spec: EnvSpec, device: torch.device) -> ModelCheckpoint:
        return cls(build_model(cfg, spec).to(device), cfg, spec)

    def payload(self) -> dict[str, Any]:
        return {
            **format_stamp(),
            "kind": self.cfg.kind,
            "model_config": self.cfg.model_dump(mode="json"),
            "env_spec": dataclasses.asdict(self.spec),
            "state_dict": self.model.state_dict(),
            "optimizer": self.trainer.optimizer.state_dict(),
            "updates": self.trainer.total_updates,
        }

    def save(self, directory: Path) -> Path:
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / FILE_NAME
        torch.save(self.payload(), path)
        write_meta(path, self.kind, model_kind=self.cfg.kind)
        return path

    @classmethod
    def load(cls, path: Path, device: torch.device | str = "cpu") -> ModelCheckpoint:
        file = locate_verified(path, FILE_NAME, "model checkpoint")
        check_archive(file, "model checkpoint")
        try:
            payload = torch.load(file, map_location=device, weights_only=True)
        except Exception as exc:
            raise UserError(f"model checkpoint {file} cannot be read ({cause(exc)})") from None
        return cls.from_payload(payload, device, f"checkpoint {file}")

    @classmethod
    def from_payload(
        cls, payload: dict[str, Any], device: torch.device | str, where: str = "checkpoint"
    ) -> ModelCheckpoint:
        check_format(payload, f"model {where}")
        try:
            cfg = ModelConfig.model_validate(payload["model_config"])
            spec_fields = dict(payload["env_spec"])
            spec_fields["obs_shape"] = tuple(spec_fields["obs_shape"])
            spec = EnvSpec(**spec_fields)
            checkpoint = cls(build_model(cfg, spec).to(device), cfg, spec)
            checkpoint.model.load_state_dict(payload["state_dict"])
            checkpoint.trainer.optimizer.load_state_dict(payload["optimizer"])
        except Exception as exc:
            raise UserError(f"model {where} does not match its config ({cause(exc)})") from None
        checkpoint.trainer.total_updates = int(payload["updates"])
        return checkpoint
