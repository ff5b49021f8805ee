"""`mbrl sweep --search`: sampled points as child runs, a study that survives a kill."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mbrl_cli.errors import UserError
from mbrl_cli.sweep.search import split_space
from tests.conftest import TINY

FAST = [w for w in TINY if not w.startswith("plan.horizon=")] + [
    "collect.policy=random", "system_metrics=false"]  # fmt: skip
SPACE = ["plan.horizon=range(2,8)", "plan.method=choice(mppi,cem)", "seed=0"]


def test_search_words_parse_and_bad_ones_are_refused() -> None:
    space, rest = split_space(["a.b=range(1,16)", "c=loguniform(1e-4,1e-2)", "d=choice(x,y)",
                               "seed=0,1"])  # fmt: skip
    assert [(d.key, d.form) for d in space] == [("a.b", "range"), ("c", "loguniform"),
                                                ("d", "choice")]  # fmt: skip
    assert rest == ["seed=0,1"]
    for bad in ("a=range(5,5)", "a=loguniform(0,1)", "a=choice(x)", "a=uniform(x,2)"):
        with pytest.raises(UserError):
            split_space([bad])


def test_dry_run_shows_the_space_and_opens_nothing(cli, tmp_path) -> None:
    uri = f"sqlite:///{tmp_path / 'never.db'}"
    result = cli("sweep", "quickstart", *FAST, *SPACE, "--search", "random", "--trials", "4",
                 "--dry-run", "--tracking-uri", uri, store=False)  # fmt: skip
    assert result.exit_code == 0, result.stderr
    assert "random search of quickstart: 4 points x 1 trials" in result.stdout
    assert "plan.horizon = range(2, 8)" in result.stdout
    assert not (tmp_path / "never.db").exists()


def test_an_optuna_search_continues_after_a_kill(cli, client, tmp_path) -> None:
    import optuna

    db = tmp_path / "search.db"
    uri = f"sqlite:///{db}"
    words = [*FAST, *SPACE, "--search", "optuna", "--tracking-uri", uri, "--json"]
    first = cli("sweep", "quickstart", *words, "--trials", "2", store=False)
    assert first.exit_code == 0, first.stderr
    sweep_id = json.loads(first.stdout)["run_id"]
    # a kill in the middle of a point leaves a RUNNING trial in the study
    study = optuna.load_study(study_name=f"mbrl-sweep-{sweep_id}",
                              storage=f"sqlite:///{tmp_path / 'optuna.db'}")  # fmt: skip
    study.ask()
    again = cli("sweep", "quickstart", *words, "--trials", "3", "--resume", sweep_id[:8],
                store=False)  # fmt: skip
    assert again.exit_code == 0, again.stderr
    assert json.loads(again.stdout)["run_id"] == sweep_id  # the same sweep run goes on
    states = [t.state.name for t in study.get_trials()]
    assert states.count("COMPLETE") == 3 and states.count("FAIL") == 1
    from mlflow.tracking import MlflowClient

    store = MlflowClient(tracking_uri=uri)
    parent = store.get_run(sweep_id)
    trials = store.search_runs([parent.info.experiment_id],
                               f"tags.`mlflow.parentRunId` = '{sweep_id}'")  # fmt: skip
    assert sorted(int(t.data.tags["mbrl.sweep_trial"]) for t in trials) == [0, 1, 2]
    assert all(t.info.status == "FINISHED" for t in trials)
    values = [t.data.metrics["final/eval_return_mean"] for t in trials]
    assert sorted(values) == sorted(c.value for c in study.get_trials() if c.value is not None)
    assert parent.info.status == "FINISHED" and Path(tmp_path / "optuna.db").is_file()
