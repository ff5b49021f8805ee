"""A run id may be given as a unique prefix of 6 or more characters, as tables print it."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from mbrl_cli.errors import UserError
from mbrl_cli.tracking import TrackingStore
from tests.conftest import RANDOM


@pytest.fixture(scope="module")
def collected(tracking_uri) -> dict:
    from typer.testing import CliRunner

    from mbrl_cli.cli import app

    result = CliRunner().invoke(app, ["collect", "quickstart", *RANDOM, "collect.steps=50",
                                      "--json", "--tracking-uri", tracking_uri])  # fmt: skip
    return json.loads(result.stdout)


def test_a_unique_prefix_names_the_run_and_its_artifacts(cli, client, collected) -> None:
    run_id = collected["run_id"]
    result = cli("fit-model", "quickstart", "model.mlp.max_epochs=1",
                 "--dataset", f"runs:/{run_id[:8]}/dataset", "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    fit = client.get_run(json.loads(result.stdout)["run_id"])
    assert fit.data.tags["mbrl.input.dataset"] == f"runs:/{run_id}/dataset"  # the full id


def test_prefixes_resolve_when_unique_and_are_refused_short_or_unknown(tracking_uri, collected):
    store = TrackingStore(tracking_uri)
    run_id = collected["run_id"]
    assert store.resolve_run_id(run_id[:6]) == run_id
    assert store.get_run(run_id[:10]).run_id == run_id
    assert store.resolve_uri(f"runs:/{run_id[:7]}/dataset") == f"runs:/{run_id}/dataset"
    with pytest.raises(UserError, match="too short: give at least 6 characters"):
        store.resolve_run_id(run_id[:5])
    with pytest.raises(UserError, match="run ffffff0000 not found"):
        store.resolve_run_id("ffffff0000")
    store.close()


def test_an_ambiguous_prefix_is_refused_naming_the_candidates(tracking_uri, monkeypatch) -> None:
    store = TrackingStore(tracking_uri)
    ids = ["abcdef" + "0" * 26, "abcdef" + "1" * 26, "123456" + "0" * 26]
    runs = [SimpleNamespace(info=SimpleNamespace(run_id=i)) for i in ids]
    fake = SimpleNamespace(search_experiments=lambda: [SimpleNamespace(experiment_id="0")],
                           search_runs=lambda *a, **k: runs)  # fmt: skip
    monkeypatch.setattr(store, "client", fake)
    with pytest.raises(UserError, match=f"'abcdef' is ambiguous: 2 runs start so \\({ids[0]}"):
        store.resolve_run_id("abcdef")
    assert store.resolve_run_id("123456") == ids[2]
    monkeypatch.undo()
    store.close()


def test_compare_takes_the_short_ids_tables_print(cli, collected, tmp_path) -> None:
    short = collected["run_id"][:8]
    result = cli("compare", short, "--out", str(tmp_path / "cmp"))
    assert result.exit_code == 0, result.output
    assert (tmp_path / "cmp" / "compare.csv").is_file()


def test_mbrl_runs_lists_the_newest_top_level_runs(cli, collected) -> None:
    result = cli("runs", "--limit", "3", "--json")
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert 1 <= len(rows) <= 3
    assert rows == sorted(rows, key=lambda r: r["started"], reverse=True)
    assert all(r["kind"] in ("pipeline", "stage", "sweep") for r in rows)
    assert collected["run_id"] in [r["run_id"] for r in json.loads(cli("runs", "--json").stdout)]
    table = cli("runs", "--limit", "1")
    assert table.exit_code == 0 and "most recent runs" in table.stderr
    unknown = cli("runs", "--experiment", "no-such-experiment")
    assert unknown.exit_code == 2 and "no experiment 'no-such-experiment'" in unknown.output
