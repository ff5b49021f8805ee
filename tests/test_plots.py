"""Figures a person can read: seeds as points with the labelled interval and the target;
GIFs at a watchable size with the return written on them."""

from __future__ import annotations

import imageio.v2 as imageio
import numpy as np

from mbrl_cli.sweep.summary import TrialResult, plot, summarize
from mbrl_cli.video import SIDE, save_gif


def _cells(numeric: bool):
    trials = [
        TrialResult(f"{h}{s}", {"plan.horizon": str(h) if numeric else f"h{h}"}, str(s),
                    "FINISHED", final_return=-500.0 + 50 * h + s)
        for h in (1, 3, 5) for s in range(3)
    ]  # fmt: skip
    return summarize(trials)


def test_sweep_plots_show_seeds_interval_and_target(tmp_path, monkeypatch) -> None:
    import matplotlib.axes

    drawn: dict[str, list] = {"labels": [], "hlines": []}
    original_legend, original_axhline = matplotlib.axes.Axes.legend, matplotlib.axes.Axes.axhline

    def legend(self, *args, **kwargs):
        drawn["labels"] += [t for t in self.get_legend_handles_labels()[1]]
        return original_legend(self, *args, **kwargs)

    def axhline(self, y=0, *args, **kwargs):
        drawn["hlines"].append(y)
        return original_axhline(self, y, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "legend", legend)
    monkeypatch.setattr(matplotlib.axes.Axes, "axhline", axhline)
    for numeric in (True, False):
        path = plot(_cells(numeric), tmp_path / f"{numeric}.png", "t", target=-200.0)
        assert imageio.imread(path).shape[0] > 300
    assert drawn["hlines"] == [-200.0, -200.0]
    assert any("95% bootstrap interval over seeds" in label for label in drawn["labels"])
    assert "one seed" in drawn["labels"]


def test_gifs_are_watchable_and_carry_their_caption(tmp_path) -> None:
    small = [np.full((64, 64, 3), 40, np.uint8) for _ in range(3)]
    path = save_gif(small, tmp_path / "a.gif", 10, ["return 0.0", "return -1.0", "return -2.5"])
    frames = imageio.mimread(path)
    assert frames[0].shape[:2] == (SIDE, SIDE)  # 64 px frames scaled up 4x
    assert frames[0][:12, :60].max() > 200  # white caption text in the corner (GIF palette)
    big = [np.zeros((500, 500, 3), np.uint8)]
    assert imageio.mimread(save_gif(big, tmp_path / "b.gif", 10))[0].shape[0] <= SIDE
