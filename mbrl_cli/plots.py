"""PNG figures logged as artifacts (matplotlib without a screen)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# One summarized cell on a plot: its x (a number, or a label for bars), mean, low, high.
Point = tuple[Any, float, float, float]


def open_loop_error_plot(
    errors: np.ndarray, reward_errors: np.ndarray, what: str, path: Path
) -> Path:
    """Error of open-loop predictions against the horizon k: compounding made visible."""
    ks = np.arange(1, len(errors) + 1)
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.5))
    left.plot(ks, errors, marker=".")
    left.set(xlabel="open-loop step k", ylabel=f"{what} MSE", title=f"{what} error vs horizon")
    left.set_yscale("log")
    right.plot(ks, reward_errors, marker=".", color="tab:orange")
    right.set(xlabel="open-loop step k", ylabel="reward MSE", title="reward error vs horizon")
    for ax in (left, right):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plan_paths_plot(
    candidates: list[np.ndarray],
    chosen: list[np.ndarray],
    real: np.ndarray,
    goal: np.ndarray,
    path: Path,
) -> Path:
    """The lecture's picture: candidate imagined paths (faint), the chosen imagined plans
    (dashed), the path the robot really took (solid) and the goal."""
    fig, ax = plt.subplots(figsize=(5, 5))
    for line in candidates:
        ax.plot(line[:, 0], line[:, 1], color="tab:gray", alpha=0.15, lw=0.8)
    for i, line in enumerate(chosen):
        ax.plot(line[:, 0], line[:, 1], "--", color="tab:orange", lw=1.2,
                label="chosen imagined plan" if i == 0 else None)  # fmt: skip
    ax.plot(real[:, 0], real[:, 1], "-", color="tab:red", lw=2, label="real path")
    ax.plot(real[0, 0], real[0, 1], "o", color="tab:red")
    ax.plot(goal[0], goal[1], "*", color="tab:cyan", ms=16, label="goal")
    ax.set(xlabel="x", ylabel="y", title="imagined plans vs the real path")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def sweep_plot(
    lines: dict[str, list[Point]],
    x_key: str | None,
    y_label: str,
    path: Path,
    title: str,
) -> Path:
    """Mean with its 95% interval per cell: a line per group along a numeric key, or bars."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    if x_key is None:
        (points,) = lines.values()
        labels = [str(x) for x, *_ in points]
        means = np.array([mean for _, mean, _, _ in points])
        low = means - np.array([lo for _, _, lo, _ in points])
        high = np.array([hi for *_, hi in points]) - means
        ax.bar(range(len(points)), means, yerr=[low, high], capsize=4, color="tab:blue")
        ax.set_xticks(range(len(points)), labels, rotation=20, ha="right", fontsize=7)
    else:
        for label, points in lines.items():
            points = sorted(points, key=lambda p: p[0])
            xs = np.array([x for x, *_ in points], dtype=float)
            means = np.array([mean for _, mean, _, _ in points])
            ax.plot(xs, means, marker="o", label=label or y_label)
            ax.fill_between(
                xs, [lo for _, _, lo, _ in points], [hi for *_, hi in points], alpha=0.2
            )
        ax.set_xlabel(x_key)
        ax.legend(fontsize=7)
    ax.set(ylabel=y_label, title=title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
