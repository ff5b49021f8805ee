"""End to end against a real sqlite MLflow store: runs, nesting, params, tags, artifacts."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import mlflow
import numpy as np
import pytest

from mbrl_cli.data import Episodes
from mbrl_cli.stages import STAGES
from mbrl_cli.tracking.compare import is_timing_metric
from tests.conftest import RANDOM, TINY, client_beside, running_runs, wait_for_runs


def _children(client, run) -> list:
    return client.search_runs(
        [run.info.experiment_id], filter_string=f"tags.mlflow.parentRunId = '{run.info.run_id}'"
    )


def _finished_stage_runs(client, result, stage: str) -> list:
    """The nested runs of one stage, once the pipeline run printed by --json FINISHED."""
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["status"] == "FINISHED"
    children = _children(client, client.get_run(summary["run_id"]))
    return [r for r in children if r.data.tags.get("mbrl.stage") == stage]


def test_quickstart_parent_nested_params_metrics_tags(cli, client, tracking_uri) -> None:
    result = cli("run", "quickstart", *TINY, "--json", "--experiment", "qs-test")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["status"] == "FINISHED"
    parent = client.get_run(summary["run_id"])
    assert parent.info.status == "FINISHED"
    children = _children(client, parent)
    assert sorted(c.data.tags["mbrl.stage"] for c in children) == [
        "collect",
        "evaluate",
        "fit-model",
    ]
    assert all(c.info.status == "FINISHED" for c in children)

    assert parent.data.params["env.id"] == "Pendulum-v1"
    assert parent.data.params["collect.seed_steps"] == "200"
    assert parent.data.params["plan.method"] == "mppi"
    tags = parent.data.tags
    for key in ("mbrl.config_hash", "mbrl.preset", "mbrl.version.torch", "mbrl.version.mujoco",
                "mbrl.version.mlflow", "mbrl.version.gymnasium", "mbrl.version",
                "mbrl.cpu"):  # fmt: skip
        assert tags.get(key), key
    assert tags["mbrl.preset"] == "quickstart"

    evaluate = next(c for c in children if c.data.tags["mbrl.stage"] == "evaluate")
    history = client.get_metric_history(evaluate.info.run_id, "eval/return_mean")
    assert len(history) == 1 and history[0].step == 200  # step = real env steps
    assert "final/eval_return_mean" in parent.data.metrics

    config_path = mlflow.artifacts.download_artifacts(
        run_id=parent.info.run_id, artifact_path="config.yaml", tracking_uri=tracking_uri
    )
    assert "Pendulum-v1" in Path(config_path).read_text()

    dataset_uri = summary["artifacts"]["dataset"]
    local = mlflow.artifacts.download_artifacts(artifact_uri=dataset_uri, tracking_uri=tracking_uri)
    episodes = Episodes.load(local)
    assert episodes.num_transitions == 200
    assert episodes[0]["observations"].shape == (201, 3)


def test_collect_stage_chains_through_a_dataset_uri(cli, client, tracking_uri) -> None:
    first = json.loads(cli("collect", "quickstart", *RANDOM, "collect.steps=150", "--json").stdout)
    uri = first["artifacts"]["dataset"]
    assert uri == f"runs:/{first['run_id']}/dataset"
    second = cli("collect", "quickstart", *RANDOM, "collect.steps=100", "--dataset", uri, "--json")
    assert second.exit_code == 0, second.output
    grown = json.loads(second.stdout)
    run = client.get_run(grown["run_id"])
    assert run.data.tags["mbrl.input.dataset"] == uri
    local = mlflow.artifacts.download_artifacts(
        artifact_uri=grown["artifacts"]["dataset"], tracking_uri=tracking_uri
    )
    assert Episodes.load(local).num_transitions == 250


def test_evaluate_on_its_own_logs_a_gif_and_success_rate(cli, client) -> None:
    result = cli(
        "evaluate", "quickstart", *RANDOM, "env.id=FetchReach-v4", "evaluate.episodes=2",
        "evaluate.video=true", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    run = client.get_run(json.loads(result.stdout)["run_id"])
    assert 0.0 <= run.data.metrics["eval/success_rate"] <= 1.0
    assert "eval/return_std" in run.data.metrics
    videos = client.list_artifacts(run.info.run_id, "videos")
    assert videos and videos[0].path.endswith(".gif")


def test_fetchreach_preset_fits_on_hindsight_goals_end_to_end(cli, client) -> None:
    """The preset's relabeling runs inside the pipeline, new goals scored by the task."""
    result = cli(
        "run", "fetchreach-tdmpc", "collect.seed_steps=100", "collect.steps=50",
        "loop.env_steps=150", "model.updates=20", "model.hidden=32", "model.latent_dim=16",
        "plan.samples=16", "plan.elites=4", "plan.iterations=1", "evaluate.episodes=1", "--json",
    )  # fmt: skip
    fits = _finished_stage_runs(client, result, "fit-model")
    assert fits and all(np.isfinite(r.data.metrics["model/reward_loss"]) for r in fits)


def test_rssm_dreamer_preset_runs_on_padded_windows_end_to_end(cli, client) -> None:
    """The pixel Dreamer preset's pipeline on state (a tiny RSSM): random InvertedPendulum
    episodes are shorter than its 32-step windows, so both the fit and train-actor's start
    latents come from padded windows."""
    result = cli(
        "run", "invpendulum-pixels-dreamer", "env.obs=state", "collect.seed_steps=100",
        "collect.steps=50", "loop.env_steps=150", "model.updates=5", "model.hidden=32",
        "model.rssm.deter=32", "model.rssm.stoch=4", "model.rssm.classes=4",
        "actor.updates=5", "actor.batch_size=64", "actor.hidden=32", "evaluate.episodes=1",
        "--json",
    )  # fmt: skip
    actors = _finished_stage_runs(client, result, "train-actor")
    assert actors and all(np.isfinite(r.data.metrics["actor/critic_loss"]) for r in actors)


def test_pixel_collect_keeps_uint8_frames_and_states(cli, tracking_uri) -> None:
    result = cli(
        "collect", "quickstart", *RANDOM, "env.id=InvertedPendulum-v5", "env.obs=pixels",
        "collect.steps=30", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    local = mlflow.artifacts.download_artifacts(
        artifact_uri=json.loads(result.stdout)["artifacts"]["dataset"], tracking_uri=tracking_uri
    )
    flat = Episodes.load(local).flat()
    assert flat["observations"].dtype == np.uint8
    assert flat["observations"].shape[1:] == (64, 64, 3)
    assert flat["states"].shape[1] == 4


def test_a_crash_marks_runs_failed_keeps_metrics_and_exits_1(cli, client, monkeypatch) -> None:
    def explode(ctx) -> None:
        raise RuntimeError("simulated crash")

    monkeypatch.setitem(STAGES, "evaluate", STAGES["evaluate"].__class__(
        "evaluate", explode, "boom"))  # fmt: skip
    result = cli("run", "quickstart", *TINY, "--experiment", "crash-test")
    assert result.exit_code == 1
    assert "simulated crash" in result.stderr
    experiment = client.get_experiment_by_name("crash-test")
    runs = client.search_runs([experiment.experiment_id])
    assert {r.info.status for r in runs} == {"FAILED"}
    collect = next(r for r in runs if r.data.tags.get("mbrl.stage") == "collect")
    assert "collect/return_mean" in collect.data.metrics  # what was logged is kept
    failing = next(r for r in runs if r.data.tags.get("mbrl.stage") == "evaluate")
    assert "simulated crash" in failing.data.tags["mbrl.error"]


def test_sigterm_marks_runs_killed(tmp_path: Path) -> None:
    """A scheduler stops jobs with SIGTERM: the runs must not stay RUNNING in the store."""
    tracking_uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    longer = [w for w in TINY if not w.startswith("loop.env_steps")] + ["loop.env_steps=5000"]
    job = subprocess.Popen(
        [sys.executable, "-m", "mbrl_cli", "run", "quickstart", *longer,
         "--tracking-uri", tracking_uri, "--experiment", "sigterm-test"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    client = client_beside(tracking_uri)
    fitting = lambda runs: any(r.data.tags.get("mbrl.stage") == "fit-model" for r in runs)  # noqa: E731
    experiment = wait_for_runs(client, "sigterm-test", fitting, job)
    job.send_signal(signal.SIGTERM)
    _, err = job.communicate(timeout=120)
    assert job.returncode == 130, err[-2500:]
    runs = client.search_runs([experiment.experiment_id])
    assert runs and {r.info.status for r in runs} == {"KILLED"}


def test_ctrl_c_marks_runs_killed(cli, client, monkeypatch) -> None:
    def interrupt(ctx) -> None:
        raise KeyboardInterrupt

    monkeypatch.setitem(STAGES, "evaluate", STAGES["evaluate"].__class__(
        "evaluate", interrupt, "interrupt"))  # fmt: skip
    result = cli("run", "quickstart", *TINY, "--experiment", "kill-test")
    assert result.exit_code == 130
    experiment = client.get_experiment_by_name("kill-test")
    assert {r.info.status for r in client.search_runs([experiment.experiment_id])} == {"KILLED"}
    assert running_runs(client) == []


@pytest.mark.parametrize("seed", [0])
def test_same_seed_gives_identical_metrics(cli, client, seed) -> None:
    first = json.loads(cli("run", "quickstart", *TINY, f"seed={seed}", "--json").stdout)
    second = json.loads(cli("run", "quickstart", *TINY, f"seed={seed}", "--json").stdout)

    def measured(summary: dict) -> dict:
        return {k: v for k, v in summary["metrics"].items() if not is_timing_metric(k)}

    assert measured(first) == measured(second)


def test_quickstart_evaluates_only_after_its_loop(cli, client) -> None:
    """`evaluate.in_loop=false`: no evaluation in the loop's passes (at 200 and 300 real
    steps), only the final one; what the demo spends its minutes on is learning."""
    result = cli(
        "run", "quickstart", *TINY, "loop.env_steps=400", "collect.steps=100", "--json"
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    parent = client.get_run(json.loads(result.stdout)["run_id"])
    evaluate = next(c for c in _children(client, parent) if c.data.tags["mbrl.stage"] == "evaluate")
    history = client.get_metric_history(evaluate.info.run_id, "eval/return_mean")
    assert [m.step for m in history] == [400]
    assert parent.data.metrics["final/real_steps"] == 400


def test_collect_logs_the_returns_of_whole_episodes_across_passes(
    cli, client, tracking_uri
) -> None:
    """Passes of 150 raw steps on Pendulum's 200-step episodes: the first pass ends no
    episode and logs no return; the others each end one, whose return counts the steps
    the pass before gathered too (the dataset's pieces, stitched back, give the same)."""
    result = cli(
        "run", "quickstart", *TINY, *RANDOM, "collect.seed_steps=150", "collect.steps=150",
        "loop.env_steps=450", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    parent = client.get_run(summary["run_id"])
    collect = next(c for c in _children(client, parent) if c.data.tags["mbrl.stage"] == "collect")
    history = client.get_metric_history(collect.info.run_id, "collect/return_mean")
    assert [m.step for m in history] == [300, 450]
    ended = client.get_metric_history(collect.info.run_id, "collect/episodes")
    assert [(m.step, m.value) for m in ended] == [(150, 0.0), (300, 1.0), (450, 1.0)]
    local = mlflow.artifacts.download_artifacts(
        artifact_uri=summary["artifacts"]["dataset"], tracking_uri=tracking_uri
    )
    dataset = Episodes.load(local)
    rewards = np.concatenate([episode["rewards"] for episode in dataset]).astype(np.float64)
    whole = [rewards[:200].sum(), rewards[200:400].sum()]
    assert [m.value for m in history] == pytest.approx(whole, rel=1e-5)
    assert whole[0] < -300  # 200 random steps, not a 50-step piece


def test_stop_at_target_ends_the_loop_at_the_first_reach(cli, client) -> None:
    """A benchmark spends nothing past the target: evaluated every pass against a target
    any policy reaches, the loop stops after its first pass (200 seed + 100 loop steps of
    a 1,000-step budget), and the steps to target are the same as without stopping."""
    result = cli(
        "run", "quickstart", *TINY, "loop.env_steps=1000", "collect.steps=100",
        "evaluate.every=1", "evaluate.in_loop=true", "target_return=-100000",
        "loop.stop_at_target=true", "--json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    parent = client.get_run(json.loads(result.stdout)["run_id"])
    assert parent.data.metrics["real_steps_to_target"] == 200
    assert parent.data.metrics["final/real_steps"] == 300


def test_pixel_tdmpc_preset_runs_end_to_end(cli, client) -> None:
    """The pixel TD-MPC preset's own encoder, frame stack and planner at a tiny size."""
    result = cli(
        "run", "invpendulum-pixels-tdmpc", "collect.seed_steps=60", "collect.steps=30",
        "loop.env_steps=90", "model.updates=3", "model.hidden=32", "model.batch_size=8",
        "plan.samples=16", "plan.elites=4", "plan.iterations=1", "evaluate.episodes=1",
        "--json",
    )  # fmt: skip
    fits = _finished_stage_runs(client, result, "fit-model")
    assert fits and all(np.isfinite(r.data.metrics["model/value_loss"]) for r in fits)


def test_runs_carry_mlflows_note_and_source_and_monotone_fit_curves(cli, client) -> None:
    result = cli("run", "quickstart", *TINY, "loop.env_steps=400", "collect.steps=100",
                 "--json")  # fmt: skip
    assert result.exit_code == 0, result.output
    parent = client.get_run(json.loads(result.stdout)["run_id"])
    assert parent.data.tags["mlflow.note.content"].startswith("Pendulum")
    assert parent.data.tags["mlflow.source.name"] == "mbrl run quickstart"
    assert "description" not in parent.data.params
    fit = next(c for c in _children(client, parent) if c.data.tags["mbrl.stage"] == "fit-model")
    steps = [m.step for m in client.get_metric_history(fit.info.run_id, "model/epoch_val_loss")]
    assert len(steps) > 3 and steps == sorted(steps) and len(set(steps)) == len(steps)


def test_a_stop_inside_an_import_waits_for_the_import_to_finish(
    tmp_path: Path, monkeypatch
) -> None:
    """A KeyboardInterrupt raised inside importlib can leave the import lock held and hang
    the run's stop (MLflow's monitor thread imports): the handler must ask again later."""
    from mbrl_cli.cli import _inside_import

    (tmp_path / "frame_during_import.py").write_text("import sys\nFRAME = sys._getframe()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import frame_during_import

    assert _inside_import(frame_during_import.FRAME)
    assert not _inside_import(sys._getframe())
