"""Settings that depend on the task, derived from it in one place, at resolution time.

A preset or an override writes `auto` at one of the addresses in `RULES`; the value is
computed from facts about the task (its episode length, whether its episodes can end,
whether it has goals) and written into the config tree before validation, so the config
object is built once, complete, and never changed after. `mbrl config show` prints what
was derived and why; the values are logged as params like every other value, and any of
them can be set instead (`model.discount=0.99`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mbrl_cli.config.resolve import config_tree, validate_tree
from mbrl_cli.config.schema import EnvConfig, RunConfig
from mbrl_cli.errors import UserError

AUTO = "auto"
# Keys whose `auto` is decided when the run starts, from the machine, not from the task.
DECIDED_AT_LAUNCH = ("device", "evaluate.overlap")
PROBE_EPISODES = 3  # random episodes that look for a termination
PROBE_STEPS = 1000  # random steps whose observations show each feature's spread
# Standardize state features when their spreads under random actions differ by more than
# this: Reacher (139x by this probe), InvertedPendulum (31x) learned only with it; Pendulum
# (6x) reached -200 one evaluation later with it on each of 3 seeds (docs/history.md).
SPREAD_RATIO = 10.0
# One agent action per this many seconds of the task: Reacher (0.02 s raw steps) was
# measured with an action repeat of 2 (8x fewer steps than SAC); InvertedPendulum (0.04 s)
# fell at once with 2 (docs/history.md). dm_control's 0.01-0.02 s steps get 4 and 2.
CONTROL_PERIOD = 0.04
KINDS_WITH_ACTION_VALUE = ("tdmpc",)  # model kinds that learn Q(z, a)


@dataclass(frozen=True)
class TaskFacts:
    env_id: str
    episode_steps: int  # agent steps of a full episode (action repeat applied)
    terminates: bool  # a random episode ended by termination, not by the time limit
    spread_ratio: float  # largest over smallest std of a state feature under random actions
    raw_dt: float | None  # seconds of one raw env step, where the task states it
    goal_task: bool
    pixels: bool


@dataclass(frozen=True)
class Derived:
    address: str
    value: Any
    reason: str


def td_mpc2_discount(episode_steps: int) -> float:
    """TD-MPC2's rule: longer episodes look further ahead; (T/5 - 1)/(T/5) in [0.95, 0.995]."""
    frac = episode_steps / 5
    return float(np.clip((frac - 1) / frac, 0.95, 0.995))


def _action_repeat(facts: TaskFacts, tree: dict[str, Any]) -> tuple[Any, str]:
    if facts.raw_dt is None:
        return 1, "the task states no step duration"
    repeat = max(1, round(CONTROL_PERIOD / facts.raw_dt))
    return repeat, (f"raw steps of {facts.raw_dt:g} s: {repeat} per action, the nearest to "
                    f"one action per {CONTROL_PERIOD:g} s")  # fmt: skip


def _discount(facts: TaskFacts, tree: dict[str, Any]) -> tuple[Any, str]:
    value = round(td_mpc2_discount(facts.episode_steps), 4)
    return value, f"episodes of {facts.episode_steps} steps (TD-MPC2's rule)"


def _plan_discount(facts: TaskFacts, tree: dict[str, Any]) -> tuple[Any, str]:
    """Plans score their end with the model's value, so they discount as it does."""
    model = (tree.get("model") or {}).get("discount")
    if isinstance(model, (int, float)):
        return model, "model.discount's (the plans' end value was learned with it)"
    return _discount(facts, tree)


def _episodic(facts: TaskFacts, tree: dict[str, Any]) -> tuple[Any, str]:
    seen = "ended" if facts.terminates else "never ended"
    return facts.terminates, f"random episodes {seen} before the time limit"


def _value_at(facts: TaskFacts, tree: dict[str, Any]) -> tuple[Any, str]:
    """Where episodes end, the value at a plan's end over-rates states just short of an end
    (InvertedPendulum's cart at the rail's end); the mean of the n-step estimates leans on
    Q near the real state. Measured on that task only, so the others plan as they were."""
    # By name: envs sits below models (tests/test_layers.py); a test holds this set equal to
    # the kinds whose `has_action_value` is true.
    if (tree.get("model") or {}).get("kind") not in KINDS_WITH_ACTION_VALUE:
        return "end", "no Q(z, a) in a model of this kind"
    if (tree.get("plan") or {}).get("use_value") is False:
        return "end", "the value is off"
    ends, reason = _episodic(facts, tree)
    return ("every_step" if ends else "end"), reason


def _normalize_obs(facts: TaskFacts, tree: dict[str, Any]) -> tuple[Any, str]:
    wide = facts.spread_ratio > SPREAD_RATIO
    verdict = "over" if wide else "within"
    return wide, (f"state features' spreads differ {facts.spread_ratio:.0f}x under random "
                  f"actions, {verdict} {SPREAD_RATIO:.0f}x")  # fmt: skip


def _goal_relabel(facts: TaskFacts, tree: dict[str, Any]) -> tuple[Any, str]:
    if facts.goal_task and not facts.pixels:
        return 0.8, "a goal task: HER's future goals on 80% of windows"
    return 0.0, "not a goal task with state observations"


def _model_kind(facts: TaskFacts, tree: dict[str, Any]) -> tuple[Any, str]:
    if facts.pixels:
        return "rssm", "pixel observations: a recurrent state-space model"
    return "mlp", "state observations: an mlp ensemble"


def _frame_stack(facts: TaskFacts, tree: dict[str, Any]) -> tuple[Any, str]:
    kind = (tree.get("model") or {}).get("kind")
    if facts.pixels and kind == "tdmpc":
        return 3, "pixels with a memoryless encoder: 3 frames show velocity (TD-MPC2)"
    return 1, "state observations or a recurrent model" if not facts.pixels else "a recurrent model"


# In this order: a rule may read a value an earlier one derived.
RULES: dict[str, Callable[[TaskFacts, dict[str, Any]], tuple[Any, str]]] = {
    "env.action_repeat": _action_repeat,  # first: the facts below are of agent steps
    "model.kind": _model_kind,
    "env.frame_stack": _frame_stack,
    "model.discount": _discount,
    "plan.discount": _plan_discount,
    "plan.value_at": _value_at,
    "actor.discount": _discount,
    "model.tdmpc.episodic": _episodic,
    "model.mlp.episodic": _episodic,
    "model.tdmpc.return_floor": _episodic,  # returns observed to those ends bound Q
    "model.tdmpc.normalize_obs": _normalize_obs,
    "model.goal_relabel": _goal_relabel,
}


@functools.lru_cache(maxsize=16)
def _facts_of(env_json: str) -> TaskFacts:
    from mbrl_cli.envs.factory import describe_env, make_env

    cfg = EnvConfig.model_validate_json(env_json)
    spec = describe_env(cfg)
    # whether episodes can end: random actions on the state version of the task
    state_cfg = cfg.model_copy(update={"obs": "state", "frame_stack": 1})
    rng = np.random.default_rng(0)
    terminates = False
    with make_env(state_cfg) as env:
        raw_dt = env.raw_dt
        for episode in range(PROBE_EPISODES):
            env.reset(seed=episode)
            while True:
                action = rng.uniform(-1.0, 1.0, spec.action_dim)
                _, _, terminated, truncated, _ = env.step(action)
                if terminated:
                    terminates = True
                if terminated or truncated:
                    break
            if terminates:
                break
        seen = [env.reset(seed=PROBE_EPISODES)[0]]
        while len(seen) < PROBE_STEPS:
            obs, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, spec.action_dim))
            seen.append(obs)
            if terminated or truncated:
                seen.append(env.reset(seed=PROBE_EPISODES + len(seen))[0])
    spreads = np.asarray(seen, dtype=np.float64).reshape(len(seen), -1).std(0)
    spreads = spreads[spreads > 1e-6]  # constant features carry nothing to weigh
    ratio = float(spreads.max() / spreads.min()) if len(spreads) else 1.0
    return TaskFacts(spec.env_id, spec.max_episode_steps, terminates, ratio, raw_dt,
                     spec.is_goal_task, spec.is_pixels)  # fmt: skip


def task_facts(env: EnvConfig) -> TaskFacts:
    """The task's facts, found once per process for each env config."""
    return _facts_of(env.model_dump_json())


def _autos(tree: dict[str, Any], prefix: str = "") -> list[str]:
    found = []
    for key, value in tree.items():
        address = f"{prefix}{key}"
        if isinstance(value, dict):
            found += _autos(value, f"{address}.")
        elif value == AUTO and address not in DECIDED_AT_LAUNCH:
            found.append(address)
    return found


def _set(tree: dict[str, Any], address: str, value: Any) -> dict[str, Any]:
    head, _, rest = address.partition(".")
    copy = dict(tree)
    copy[head] = _set(dict(copy.get(head) or {}), rest, value) if rest else value
    return copy


def derive_tree(tree: dict[str, Any]) -> tuple[dict[str, Any], list[Derived]]:
    """The tree with every `auto` replaced by its derived value (the task is built only when
    there is one), and what was derived."""
    autos = _autos(tree)
    if not autos:
        return tree, []
    unknown = [a for a in autos if a not in RULES]
    if unknown:
        raise UserError(
            f"{unknown[0]}: 'auto' is not derived for this key (derived: {', '.join(RULES)})"
        )
    given = {k: v for k, v in (tree.get("env") or {}).items() if v != AUTO}
    try:
        env = EnvConfig.model_validate(given)
    except Exception:
        return tree, []  # validation names the env's bad key
    facts = task_facts(env)
    derived = []
    for address in [a for a in RULES if a in autos]:
        value, reason = RULES[address](facts, tree)
        tree = _set(tree, address, value)
        derived.append(Derived(address, value, reason))
        if address == "env.action_repeat" and value != env.action_repeat:
            env = env.model_copy(update={"action_repeat": value})
            facts = task_facts(env)  # episode length and probes in agent steps
    return tree, derived


def resolve_task_config(
    preset: str, overrides: list[str] | tuple[str, ...] = ()
) -> tuple[RunConfig, list[Derived]]:
    """`resolve_config`, with the `auto` values derived from the task first."""
    tree, derived = derive_tree(config_tree(preset, overrides))
    return validate_tree(tree), derived
