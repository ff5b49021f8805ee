"""Method presets on any task: what depends on the task is derived from it at resolution
time (`auto`), shown by `config show`, logged as params, and overridable."""

from __future__ import annotations

import json

import pytest

from mbrl_cli.envs.derive import (
    KINDS_WITH_ACTION_VALUE,
    RULES,
    TaskFacts,
    resolve_task_config,
    td_mpc2_discount,
)
from tests.conftest import TINY


def test_td_mpc2_discount_rule() -> None:
    assert td_mpc2_discount(200) == pytest.approx(0.975)
    assert td_mpc2_discount(1000) == pytest.approx(0.995)
    assert td_mpc2_discount(50) == pytest.approx(0.95)  # clipped below
    assert td_mpc2_discount(100_000) == pytest.approx(0.995)  # clipped above


@pytest.mark.parametrize(
    ("raw_dt", "repeat"), [(0.05, 1), (0.04, 1), (0.02, 2), (0.01, 4), (0.0025, 16), (None, 1)]
)
def test_the_action_repeat_rule_controls_at_about_25_hz(raw_dt, repeat) -> None:
    facts = TaskFacts("task", 1000, False, 1.0, raw_dt, goal_task=False, pixels=False)
    assert RULES["env.action_repeat"](facts, {})[0] == repeat


@pytest.mark.parametrize(
    ("env_id", "expected"),
    [
        ("Pendulum-v1", {"env.action_repeat": 1, "model.discount": 0.975,
                         "model.tdmpc.episodic": False, "model.goal_relabel": 0.0,
                         "model.tdmpc.normalize_obs": False, "plan.value_at": "end"}),
        ("InvertedPendulum-v5", {"model.discount": 0.995, "model.tdmpc.episodic": True,
                                 "model.tdmpc.normalize_obs": True,
                                 "plan.value_at": "every_step"}),
        ("Reacher-v5", {"env.action_repeat": 2, "model.discount": 0.95,
                        "model.tdmpc.episodic": False,
                        "model.tdmpc.normalize_obs": True}),  # joint speeds beside offsets
        ("FetchReach-v4", {"model.discount": 0.95, "model.goal_relabel": 0.8,
                           "model.tdmpc.episodic": False}),
        # 0.01 s physics steps: 4 per action, so 1,000 raw steps are 250 agent steps
        ("dm_control/cartpole-swingup-v0", {"env.action_repeat": 4, "model.discount": 0.98,
                                            "model.tdmpc.episodic": False}),
    ],
)  # fmt: skip
def test_the_tdmpc_preset_derives_its_task_settings(env_id, expected) -> None:
    config, derived = resolve_task_config("tdmpc", [f"env.id={env_id}"])
    values = {d.address: d.value for d in derived}
    for address, value in expected.items():
        assert values[address] == value, address
    assert config.plan.discount == config.model.discount  # plans end on the model's value
    assert config.model.tdmpc.episodic is expected["model.tdmpc.episodic"]


@pytest.mark.parametrize(
    ("env_id", "floored"), [("InvertedPendulum-v5", True), ("Pendulum-v1", False)]
)
def test_return_floor_auto_is_on_where_random_episodes_end(env_id, floored) -> None:
    config, derived = resolve_task_config(
        "tdmpc", [f"env.id={env_id}", "model.tdmpc.return_floor=auto"]
    )
    assert config.model.tdmpc.return_floor is floored
    assert {d.address: d.value for d in derived}["model.tdmpc.return_floor"] is floored


@pytest.mark.parametrize(
    ("preset", "env_id", "extra", "value_at"),
    [
        ("tdmpc", "InvertedPendulum-v5", [], "every_step"),
        ("tdmpc", "Pendulum-v1", [], "end"),
        ("tdmpc", "InvertedPendulum-v5", ["plan.use_value=false"], "end"),
        ("pets", "InvertedPendulum-v5", [], "end"),  # an mlp ensemble has no Q(z, a)
    ],
)
def test_value_at_auto_scores_every_step_where_a_tdmpc_task_ends(
    preset, env_id, extra, value_at
) -> None:
    config, derived = resolve_task_config(
        preset, [f"env.id={env_id}", "plan.value_at=auto", *extra]
    )
    assert config.plan.value_at == value_at
    assert {d.address: d.value for d in derived}["plan.value_at"] == value_at


def test_the_value_at_rule_names_every_model_kind_that_learns_q() -> None:
    """The rule names kinds (envs sits below models); this keeps the names true."""
    from mbrl_cli.models import MODEL_KINDS

    with_q = {name for name, kind in MODEL_KINDS.items() if kind.has_action_value}
    assert set(KINDS_WITH_ACTION_VALUE) == with_q


@pytest.mark.parametrize("preset", ["pets", "dreamer"])
@pytest.mark.parametrize(
    ("env_id", "ends"), [("InvertedPendulum-v5", True), ("Pendulum-v1", False)]
)
def test_the_mlp_method_presets_learn_ends_where_random_episodes_end(preset, env_id, ends) -> None:
    config, derived = resolve_task_config(preset, [f"env.id={env_id}"])
    assert config.model.kind == "mlp" and config.model.mlp.episodic is ends
    assert {d.address: d.value for d in derived}["model.mlp.episodic"] is ends


def test_a_given_value_wins_and_plans_follow_the_models_discount() -> None:
    config, derived = resolve_task_config("tdmpc", ["model.discount=0.99"])
    assert "model.discount" not in {d.address for d in derived}
    assert config.model.discount == config.plan.discount == 0.99


def test_pixels_derive_the_model_kind_and_frame_stack() -> None:
    dreamer, _ = resolve_task_config("dreamer", ["env.id=InvertedPendulum-v5", "env.obs=pixels"])
    assert dreamer.model.kind == "rssm" and dreamer.env.frame_stack == 1
    tdmpc, _ = resolve_task_config("tdmpc", ["env.id=InvertedPendulum-v5", "env.obs=pixels"])
    assert tdmpc.env.frame_stack == 3
    assert resolve_task_config("dreamer")[0].model.kind == "mlp"


def test_config_show_says_what_was_derived_and_why(cli) -> None:
    result = cli("config", "show", "tdmpc", "env.id=InvertedPendulum-v5", store=False)
    assert result.exit_code == 0, result.stderr
    assert "# derived from InvertedPendulum-v5: model.tdmpc.episodic = True" in result.stdout
    assert "  discount: 0.995" in result.stdout


def test_auto_where_nothing_is_derived_exits_2_naming_the_key(cli) -> None:
    result = cli("config", "show", "tdmpc", "plan.horizon=auto", store=False)
    assert result.exit_code == 2
    assert "plan.horizon: 'auto' is not derived" in result.stderr


def test_a_method_preset_runs_on_a_task_nobody_tuned_it_for(cli, client) -> None:
    """`mbrl run tdmpc env.id=...` with no other key than tiny sizes: derived values are
    params like every other, and the run says which were derived."""
    result = cli("run", "tdmpc", "env.id=examples.point_mass:PointMass-v0", *TINY,
                 "model.updates=40", "evaluate.every=0", "--json")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    run = client.get_run(json.loads(result.stdout)["run_id"])
    assert run.data.params["model.discount"] == "0.95"  # episodes of 100 steps
    assert run.data.params["model.tdmpc.episodic"] == "false"
    assert "model.discount" in run.data.tags["mbrl.derived"].split()
    assert run.data.metrics["final/eval_return_mean"] < 0
