"""World models behind one interface: `mlp` (state dynamics), `tdmpc`, `rssm`."""

from __future__ import annotations

from mbrl_cli.config.schema import ModelConfig
from mbrl_cli.envs import EnvSpec
from mbrl_cli.models.interface import WorldModel
from mbrl_cli.models.rssm import RSSM
from mbrl_cli.models.state_mlp import StateDynamicsModel
from mbrl_cli.models.tdmpc import TDMPCModel

MODEL_KINDS: dict[str, type[WorldModel]] = {
    "mlp": StateDynamicsModel,
    "tdmpc": TDMPCModel,
    "rssm": RSSM,
}


def build_model(cfg: ModelConfig, spec: EnvSpec) -> WorldModel:
    return MODEL_KINDS[cfg.kind](cfg, spec)


__all__ = ["MODEL_KINDS", "WorldModel", "build_model"]
