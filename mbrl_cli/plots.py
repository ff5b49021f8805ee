"""PNG figures logged as artifacts (matplotlib without a screen)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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
