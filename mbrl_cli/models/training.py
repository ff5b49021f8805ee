"""Fitting a world model on real episodes: one trainer for every kind.

`mlp` trains by epochs over transitions with early stopping on held-out episodes;
sequence models (`tdmpc`, `rssm`) take `model.updates` gradient steps. A fit continues
from the model and optimizer it is given, so the online loop trains incrementally.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from mbrl_cli.config.schema import ModelConfig
from mbrl_cli.data import Episodes
from mbrl_cli.data.relabel import GoalRelabeler
from mbrl_cli.data.sequences import SequenceSampler, split_episodes
from mbrl_cli.errors import NonFiniteLossError
from mbrl_cli.models.interface import WorldModel

VAL_BATCHES = 8
MetricsSink = Callable[[dict[str, float], int], None]
Progress = Callable[[int, int], None]  # (updates done, updates planned) of this fit


@dataclass
class FitReport:
    updates: int
    train_loss: float
    val_loss: float
    seconds: float
    parts: dict[str, float] = field(default_factory=dict)

    @property
    def updates_per_s(self) -> float:
        return self.updates / max(self.seconds, 1e-9)


class ModelTrainer:
    """Owns the optimizer of one world model, and its update counter."""

    def __init__(self, model: WorldModel, cfg: ModelConfig) -> None:
        self.model = model
        self.cfg = cfg
        self.optimizer = torch.optim.AdamW(
            model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay
        )
        self.total_updates = 0

    def _step(self, batch: dict[str, torch.Tensor]) -> tuple[float, dict[str, float]]:
        self.model.train()
        loss, parts = self.model.loss(batch)
        if not torch.isfinite(loss):
            raise NonFiniteLossError(
                f"model loss is {loss.item()} at update {self.total_updates + 1} "
                f"(components: {parts}); lower model.lr"
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        self.model.after_update()
        self.total_updates += 1
        return loss.item(), parts

    def _validate(self, sampler: SequenceSampler, rng: np.random.Generator) -> float:
        self.model.eval()
        windows = sampler.num_windows
        count = min(windows, VAL_BATCHES * self.cfg.batch_size)
        index = rng.choice(windows, size=count, replace=False)
        losses = []
        for start in range(0, count, self.cfg.batch_size):
            batch = sampler.batch(index[start : start + self.cfg.batch_size])
            with torch.no_grad():
                losses.append(self.model.loss(batch)[0].item())
        return float(np.mean(losses))

    def fit(
        self,
        episodes: Episodes,
        rng: np.random.Generator,
        sink: MetricsSink,
        relabel: GoalRelabeler | None = None,
        progress: Progress | None = None,
    ) -> FitReport:
        """`relabel` gives training windows hindsight goals; validation keeps the real ones.
        `progress` hears of each update (an early-stopping fit may end before the plan)."""
        device = self.model.device
        train, val = split_episodes(episodes, self.cfg.val_fraction, rng)
        self.model.prepare_fit(train)
        length = self.model.sequence_length
        train_s = SequenceSampler(
            train,
            length,
            device,
            shorten=True,
            relabel=relabel,
            end_fraction=self.model.end_fraction,
            pad_ends=self.model.pads_episode_ends,
            returns_discount=self.model.returns_discount,
        )
        val_s = SequenceSampler(
            val,
            train_s.length,
            device,
            shorten=True,
            pad_ends=self.model.pads_episode_ends,
            returns_discount=self.model.returns_discount,
        )
        started = time.perf_counter()
        tell = progress or (lambda done, total: None)
        if self.model.fits_by_epochs:
            report = self._fit_epochs(train_s, val_s, rng, sink, tell)
        else:
            report = self._fit_updates(train_s, val_s, rng, sink, tell)
        report.seconds = time.perf_counter() - started
        return report

    def _fit_updates(self, train_s, val_s, rng, sink: MetricsSink, tell: Progress) -> FitReport:
        losses, parts = [], {}
        for done in range(1, self.cfg.updates + 1):
            loss, parts = self._step(train_s.sample(self.cfg.batch_size, rng))
            losses.append(loss)
            tell(done, self.cfg.updates)
            if self.total_updates % 50 == 0:
                sink(
                    {
                        "model/train_loss_update": loss,
                        **{f"model/{k}": v for k, v in parts.items()},
                    },
                    self.total_updates,
                )
        val_loss = self._validate(val_s, rng)
        train_loss = float(np.mean(losses[-50:])) if losses else math.nan
        return FitReport(len(losses), train_loss, val_loss, 0.0, parts)

    def _fit_epochs(self, train_s, val_s, rng, sink: MetricsSink, tell: Progress) -> FitReport:
        model = self.model
        best_val, best_state, stale, updates = math.inf, None, 0, 0
        epoch_losses: list[float] = []
        parts: dict[str, float] = {}
        per_epoch = -(-train_s.num_windows // self.cfg.batch_size)
        planned = per_epoch * self.cfg.mlp.max_epochs
        for _ in range(self.cfg.mlp.max_epochs):
            order = rng.permutation(train_s.num_windows)
            epoch_losses = []
            for start in range(0, len(order), self.cfg.batch_size):
                batch = train_s.batch(order[start : start + self.cfg.batch_size], rng)
                loss, parts = self._step(batch)
                epoch_losses.append(loss)
                updates += 1
                tell(updates, planned)
            val_loss = self._validate(val_s, rng)
            sink(
                {
                    "model/epoch_train_loss": float(np.mean(epoch_losses)),
                    "model/epoch_val_loss": val_loss,
                },
                self.total_updates,  # monotone over the fits of a loop (an epoch restarts)
            )
            if val_loss < best_val - 1e-6:
                best_val, best_state, stale = val_loss, copy.deepcopy(model.state_dict()), 0
            else:
                stale += 1
                if stale >= self.cfg.mlp.patience:
                    break
        if best_state is not None:
            model.load_state_dict(best_state)
        return FitReport(updates, float(np.mean(epoch_losses)), best_val, 0.0, parts)
