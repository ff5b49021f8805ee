"""Planners and the actor-critic on world models whose answers we know."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbrl_cli.actor_critic.dreamer import ActorCritic
from mbrl_cli.actor_critic.returns import lambda_returns, truncated_returns
from mbrl_cli.config.schema import ActorConfig, ModelConfig, PlanConfig
from mbrl_cli.data import Episodes
from mbrl_cli.models import build_model
from mbrl_cli.planning import Planner, TrajectoryScorer
from mbrl_cli.policies import latent as latent_policies
from mbrl_cli.policies.latent import PlanningPolicy
from tests.systems import KnownModel, linear_episodes, linear_spec

GOAL = torch.tensor([0.3, -0.2])


def quadratic_reward(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    return -((x - GOAL) ** 2).sum(-1) - 0.1 * (u**2).sum(-1)


def _optimum(
    model: KnownModel, start: torch.Tensor, horizon: int, scorer: TrajectoryScorer | None = None
) -> tuple[torch.Tensor, float]:
    """The known optimum of a scorer (by default the quadratic cost's undiscounted reward
    sum), by gradient descent on the actions."""
    actions = torch.zeros(horizon, 1, model.action_dim, requires_grad=True)
    optimizer = torch.optim.LBFGS([actions], max_iter=200, line_search_fn="strong_wolfe")
    scorer = scorer or TrajectoryScorer(model, 1.0, None, use_value=False)

    def closure():
        optimizer.zero_grad()
        loss = -scorer(start, actions).total.sum()
        loss.backward()
        return loss

    optimizer.step(closure)
    with torch.no_grad():
        return actions[:, 0].detach(), float(scorer(start, actions).total[0])


@pytest.mark.parametrize("method", ["mppi", "cem"])
def test_planner_finds_the_optimum_of_a_quadratic_cost(method: str) -> None:
    torch.manual_seed(0)
    model = KnownModel(2, quadratic_reward)
    start = torch.zeros(2)
    best_actions, best_score = _optimum(model, start, horizon=3)
    assert best_actions.abs().max() < 1  # an interior optimum
    cfg = PlanConfig(method=method, horizon=3, iterations=12, samples=512, elites=32,
                     policy_samples=0, discount=1.0, min_std=0.01)  # fmt: skip
    plan = Planner(cfg, TrajectoryScorer(model, 1.0, None, False), None, 2).plan(start)
    torch.testing.assert_close(plan.actions[0], best_actions[0], atol=0.05, rtol=0)
    assert plan.imagined_return == pytest.approx(best_score, abs=0.01)


@pytest.mark.parametrize("method", ["mppi", "cem"])
def test_warm_start_reduces_the_iterations_needed(method: str) -> None:
    drift = torch.tensor([0.8, -0.6])  # the optimum keeps pushing the same way

    def reward(x, u):
        return -((u - drift) ** 2).sum(-1)

    model = KnownModel(2, reward)
    # Sampling narrower than the distance to the optimum: a cold start must travel there.
    cfg = PlanConfig(method=method, horizon=3, iterations=10, samples=256, elites=32,
                     policy_samples=0, discount=1.0, min_std=0.01, max_std=0.3)  # fmt: skip

    def iterations_needed(warm: bool, seed: int) -> int:
        for iterations in range(1, 11):
            torch.manual_seed(seed)
            planner = Planner(cfg, TrajectoryScorer(model, 1.0, None, False), None, 2)
            state = torch.zeros(2)
            if warm:  # the plan of the step before, shifted by one
                first = planner.plan(state)
                state = state + 0.5 * first.actions[0]
            plan = planner.plan(state, iterations=iterations)
            if (plan.actions[0] - drift).abs().max() < 0.05:
                return iterations
        return 11

    cold = np.mean([iterations_needed(False, seed) for seed in range(6)])
    warm = np.mean([iterations_needed(True, seed) for seed in range(6)])
    assert warm < 0.6 * cold


def test_policy_prior_candidates_are_scored_once_and_kept_in_every_iteration() -> None:
    """A prior that proposes the optimum wins where narrow sampling cannot reach it; its
    sequences do not change through the iterations, so they cost one scoring."""
    drift = torch.tensor([0.8, -0.6])

    def reward(x, u):
        return -((u - drift) ** 2).sum(-1)

    model = KnownModel(2, reward)
    cfg = PlanConfig(method="cem", horizon=3, iterations=3, samples=64, elites=8,
                     policy_samples=4, discount=1.0, max_std=0.1)  # fmt: skip
    prior = lambda z: drift.expand(z.shape[0], -1)  # noqa: E731
    torch.manual_seed(0)
    plan = Planner(cfg, TrajectoryScorer(model, 1.0, None, False), prior, 2).plan(torch.zeros(2))
    torch.testing.assert_close(plan.actions, drift.expand(3, -1))
    # the prior's rollout (which scores it) + 3 x (59 sampled + the mean); CEM's chosen
    # plan is the best it scored, so it costs no scoring of its own
    assert plan.model_evaluations == (4 + 3 * 60) * 3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mppi_commits_to_one_of_two_equal_optima_by_acting_on_an_elite(seed: int) -> None:
    """Pushing left or right are equally good (a pendulum at the bottom of its swing): the
    elites split between them, so their weighted mean lies near neither and does nothing,
    while one elite, drawn with the weights as TD-MPC2 does, is one of the two pushes."""
    push = 0.6

    def reward(x, u):
        return -torch.minimum((u - push) ** 2, (u + push) ** 2).sum(-1)

    model = KnownModel(1, reward)
    first_actions = {}
    for choice in ("elite", "mean"):
        cfg = PlanConfig(method="mppi", horizon=2, iterations=3, samples=512, elites=64,
                         policy_samples=0, discount=1.0, temperature=2.0, max_std=1.0,
                         mppi_action=choice)  # fmt: skip
        torch.manual_seed(seed)
        planner = Planner(cfg, TrajectoryScorer(model, 1.0, None, False), None, 1)
        first_actions[choice] = float(planner.plan(torch.zeros(1)).actions[0, 0])
    assert abs(abs(first_actions["elite"]) - push) < 0.25
    assert abs(first_actions["mean"]) < push - 0.3


def test_a_policy_rollout_scores_its_sequences_as_scoring_them_afterwards_would() -> None:
    """The planner scores the prior's sequences in the rollout that draws them, with the
    first iteration's sampled sequences carried along in the same model calls."""
    torch.manual_seed(0)
    model = KnownModel(2, quadratic_reward, lambda x: -(x**2).sum(-1))
    scorer = TrajectoryScorer(model, 0.9, model.value, use_value=True)
    starts = torch.randn(3, 2)
    policy = lambda z: torch.tanh(torch.randn_like(z) - z)  # noqa: E731 (state-dependent)
    actions, scored = scorer.score_policy(starts, 5, 4, policy)
    assert actions.shape == (4, 3, 5, 2)
    again = scorer.score_batch(starts, actions)
    torch.testing.assert_close(scored.total, again.total)
    torch.testing.assert_close(scored.rewards, again.rewards)
    assert not torch.allclose(scored.total, scorer.score_batch(starts, actions.flip(0)).total)

    fixed = torch.rand(4, 3, 7, 2) * 2 - 1
    actions, both = scorer.score_policy(starts, 5, 4, policy, beside=fixed)
    assert both.total.shape == (3, 5 + 7)
    torch.testing.assert_close(both.total[:, :5], scorer.score_batch(starts, actions).total)
    torch.testing.assert_close(both.total[:, 5:], scorer.score_batch(starts, fixed).total)
    torch.testing.assert_close(both.rewards[:, 5:], scorer.score_batch(starts, fixed).rewards)


@pytest.mark.parametrize("pending_rows", [1024, 2])
def test_mppi_choices_scored_later_in_one_batch_score_as_at_each_step(
    pending_rows: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The planning policy does not hold a decision up to score MPPI's refitted mean (when
    it acts on the mean): it scores them together later (or every `PENDING_ROWS`
    decisions), with the same result."""
    monkeypatch.setattr(latent_policies, "PENDING_ROWS", pending_rows)
    model = KnownModel(2, quadratic_reward, lambda x: -(x**2).sum(-1))
    cfg = PlanConfig(method="mppi", horizon=3, iterations=2, samples=32, elites=8,
                     policy_samples=0, use_value=True, discount=0.9,
                     mppi_action="mean")  # fmt: skip
    states = [np.array([0.1 * i, -0.05 * i], dtype=np.float32) for i in range(7)]
    torch.manual_seed(0)
    policy = PlanningPolicy(model, cfg, None, np.random.default_rng(0))
    policy.reset()
    for state in states:
        policy.act(state, {}, explore=False)
    later = policy.imagined_rewards()
    torch.manual_seed(0)
    planner = Planner(cfg, TrajectoryScorer(model, 0.9, model.value, True), None, 2)
    at_each_step = [planner.plan(torch.as_tensor(s)).imagined_rewards for s in states]
    assert not np.isnan(later).any()
    np.testing.assert_allclose(later, at_each_step, rtol=1e-6, atol=1e-6)
    assert policy.metrics()["plan/imagined_return"] == pytest.approx(np.mean(at_each_step))


def _run_closed_loop(model: KnownModel, use_value: bool, steps: int = 12) -> float:
    torch.manual_seed(0)
    cfg = PlanConfig(horizon=3, iterations=6, samples=256, elites=32, policy_samples=0,
                     use_value=use_value, discount=0.95)  # fmt: skip
    scorer = TrajectoryScorer(model, cfg.discount, model.value if use_value else None, use_value)
    planner = Planner(cfg, scorer, None, 1)
    x = torch.zeros(1)
    for _ in range(steps):
        x = x + model.step * planner.plan(x).actions[0]
    return float(x[0])


def test_value_sees_the_reward_past_the_horizon() -> None:
    # Reward only at x >= 2.5; three steps of at most 0.5 reach 1.5, so the goal lies
    # past the horizon. The value (distance-to-goal shaped) covers what lies beyond.
    def reward(x, u):
        return (x[:, 0] >= 2.5).float() - 0.05 * (u**2).sum(-1)

    def value(x):
        return -torch.clamp(2.5 - x[:, 0], min=0.0) * 2

    model = KnownModel(1, reward, value)
    assert _run_closed_loop(model, use_value=True) >= 2.5
    assert _run_closed_loop(model, use_value=False) < 1.0


class _EndingModel(KnownModel):
    """The known system with a continue head: the episode goes on with probability
    exp(-|x|), so a plan's later steps count less the further it strays."""

    has_continue = True

    def continue_prob(self, latent: torch.Tensor) -> torch.Tensor:
        return torch.exp(-latent.abs().sum(-1))


@pytest.mark.parametrize("ends", [False, True])
def test_every_step_scores_are_the_mean_of_the_n_step_estimates(ends: bool) -> None:
    """value_at=every_step: a plan's score is the mean over k < H of R_<k + g^k c_k
    Q(z_k, a_k) and the end's R_H + g^H c_H V(z_H), c_k the chance it is still going."""
    torch.manual_seed(0)
    value = lambda x: -(x**2).sum(-1)  # noqa: E731
    q = lambda x, u: -((x + u) ** 2).sum(-1) + 0.5  # noqa: E731
    model = (_EndingModel if ends else KnownModel)(2, quadratic_reward, value, q_fn=q)
    start, actions, gamma = torch.tensor([0.4, -0.3]), torch.rand(4, 6, 2) * 2 - 1, 0.9
    scorer = TrajectoryScorer(model, gamma, model.value, True, value_at="every_step")
    estimates, x, rewards, alive = [], start.expand(6, 2), torch.zeros(6), torch.ones(6)
    for k in range(4):
        estimates.append(rewards + gamma**k * alive * q(x, actions[k]))
        x, r = model.imagine_step(x, actions[k])
        rewards = rewards + gamma**k * alive * r
        alive = alive * model.continue_prob(x)
    estimates.append(rewards + gamma**4 * alive * value(x))
    scored = scorer(start, actions)
    torch.testing.assert_close(scored.total, torch.stack(estimates).mean(0))
    torch.testing.assert_close(scored.rewards, rewards)
    end = TrajectoryScorer(model, gamma, model.value, True)(start, actions)
    torch.testing.assert_close(end.total, estimates[-1])  # the default: the end's alone


def test_every_step_planning_finds_the_optimum_of_its_score() -> None:
    """The planner searches the mixed score as it does the end one: its plan matches the
    score's known optimum (found by gradient descent on the actions)."""
    torch.manual_seed(0)
    q = lambda x, u: quadratic_reward(x + 0.5 * u, u)  # noqa: E731 (the one-step return)
    model = KnownModel(2, quadratic_reward, lambda x: torch.zeros(x.shape[0]), q_fn=q)
    scorer = TrajectoryScorer(model, 1.0, model.value, True, value_at="every_step")
    start = torch.zeros(2)
    best, _ = _optimum(model, start, 3, scorer)
    cfg = PlanConfig(method="mppi", horizon=3, iterations=12, samples=512, elites=32,
                     policy_samples=0, discount=1.0, min_std=0.01,
                     value_at="every_step")  # fmt: skip
    plan = Planner(cfg, scorer, None, 2).plan(start)
    torch.testing.assert_close(plan.actions[0], best[0], atol=0.05, rtol=0)


def test_every_step_needs_a_model_with_an_action_value() -> None:
    model = KnownModel(1, quadratic_reward, lambda x: -(x**2).sum(-1))
    with pytest.raises(ValueError, match="Q"):
        TrajectoryScorer(model, 0.99, model.value, True, value_at="every_step")


def test_planner_without_value_is_rejected_when_value_asked() -> None:
    with pytest.raises(ValueError, match="use_value"):
        TrajectoryScorer(KnownModel(1, quadratic_reward), 0.99, None, use_value=True)


def test_truncated_targets_ignore_the_value_and_lambda_returns_use_it() -> None:
    rewards = torch.ones(3, 1)
    continues = torch.ones(3, 1)
    values = torch.full((4, 1), 10.0)
    truncated = truncated_returns(rewards, continues, 0.5)
    torch.testing.assert_close(truncated[:, 0], torch.tensor([1.75, 1.5, 1.0]))
    full = lambda_returns(rewards, values, continues, 0.5, 1.0)  # lambda=1: sum + gamma^H v
    torch.testing.assert_close(full[0, 0], torch.tensor(1.75 + 0.125 * 10))

    model = KnownModel(1, lambda x, u: -(x[:, 0] ** 2))
    for use_value, expect_value in ((True, True), (False, False)):
        agent = ActorCritic(ActorConfig(horizon=3, use_value=use_value), 1, 1, torch.device("cpu"))
        imagined = agent.imagine(model, torch.ones(4, 1))
        targets = agent.targets(imagined, torch.full((4, 4), 100.0))
        assert bool(targets.mean() > 50) is expect_value


def test_returns_cut_per_row_are_those_of_the_shorter_rollout() -> None:
    torch.manual_seed(0)
    rewards, continues = torch.randn(6, 2), torch.rand(6, 2)
    values = torch.randn(7, 2)
    cut = torch.tensor([2.0, 6.0])
    for steps, row in ((2, 0), (6, 1)):
        short = lambda_returns(rewards[:steps], values[: steps + 1], continues[:steps], 0.9, 0.8)
        cut_returns = lambda_returns(rewards, values, continues, 0.9, 0.8, cut)
        torch.testing.assert_close(cut_returns[:steps, row], short[:, row])
        myopic = truncated_returns(rewards[:steps], continues[:steps], 0.9)
        torch.testing.assert_close(
            truncated_returns(rewards, continues, 0.9, cut)[:steps, row], myopic[:, row]
        )


def test_actor_critic_improves_its_imagined_return() -> None:
    torch.manual_seed(0)
    goal = 1.0
    model = KnownModel(1, lambda x, u: -((x[:, 0] - goal) ** 2), step=0.3)
    agent = ActorCritic(ActorConfig(horizon=10, updates=0, actor_lr=1e-3, critic_lr=1e-3),
                        1, 1, torch.device("cpu"))  # fmt: skip
    starts = torch.linspace(-1.5, 1.5, 128)[:, None]

    def imagined_return() -> float:
        with torch.no_grad():
            return float(agent.imagine(model, starts).rewards.sum(0).mean())

    before = imagined_return()
    for _ in range(300):
        agent.update(model, starts)
    after = imagined_return()
    assert after > before + 0.5 * abs(before)


class UnstableModel(KnownModel):
    """x' = 1.5 x + 0.3 u: a pole's shape, where a gradient through 15 steps grows 1.5^15."""

    def imagine_step(self, latent, action):
        nxt = 1.5 * latent + 0.3 * action
        return nxt, -(nxt[:, 0] ** 2)


def test_an_exploding_rollout_moves_the_actor_by_a_clipped_step_and_the_critic_by_its_own() -> None:
    """One start far from balance makes the actor's gradient thousands of times its usual
    size; the actor steps on it clipped to actor.actor_grad_clip, the critic to grad_clip."""
    torch.manual_seed(0)
    agent = ActorCritic(ActorConfig(horizon=15, hidden=32), 1, 1, torch.device("cpu"))
    starts = torch.cat([torch.linspace(-0.05, 0.05, 63)[:, None], torch.full((1, 1), 3.0)])
    figures = agent.update(UnstableModel(1, None), starts)

    def grad_norm(net: torch.nn.Module) -> float:
        return float(
            torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in net.parameters()]))
        )

    assert float(figures["actor/actor_grad_norm"]) > 100 * agent.cfg.actor_grad_clip
    assert grad_norm(agent.actor) == pytest.approx(agent.cfg.actor_grad_clip, rel=1e-4)
    assert grad_norm(agent.critic) == pytest.approx(agent.cfg.grad_clip, rel=1e-4)


def test_a_shorter_gradient_horizon_bounds_the_actors_gradient_through_an_unstable_model() -> None:
    """The start that makes the 15-step gradient thousands of times its size (above): with
    the actor's returns stopped at step 5 on the critic, the gradient crosses 5 model steps
    and is ~1.5^10 smaller, while the critic still learns from all 15."""
    starts = torch.cat([torch.linspace(-0.05, 0.05, 63)[:, None], torch.full((1, 1), 3.0)])
    norms, critic_losses = {}, {}
    for steps in (None, 5):
        torch.manual_seed(0)
        agent = ActorCritic(ActorConfig(horizon=15, gradient_horizon=steps, hidden=32), 1, 1,
                            torch.device("cpu"))  # fmt: skip
        figures = agent.update(UnstableModel(1, None), starts)
        norms[steps], critic_losses[steps] = (
            float(figures["actor/actor_grad_norm"]),
            float(figures["actor/critic_loss"]),
        )
    assert norms[None] > 20 * norms[5]
    assert critic_losses[5] == pytest.approx(critic_losses[None])  # the same 15-step targets

    with pytest.raises(ValueError, match="gradient_horizon"):
        ActorConfig(horizon=5, gradient_horizon=6)


class HalfUnstableModel(KnownModel):
    """x' = 1.5 x where x > 0 (a pole falling), 0.5 x where x < 0 (a damped system)."""

    def imagine_step(self, latent, action):
        nxt = torch.where(latent > 0, 1.5, 0.5) * latent + 0.01 * action
        return nxt, -(nxt[:, 0] ** 2)


def test_the_actors_gradient_stops_where_its_own_path_grows_past_the_bound() -> None:
    """A probe's change grows 1.5x a step on the unstable half and shrinks on the other:
    with a bound of 10 the unstable rows' returns stop after 5 steps (1.5^5 = 7.6), the
    stable rows' run all 15, and the rollout keeps the draws it has without the probe."""
    starts = torch.cat([torch.ones(32, 1), -torch.ones(32, 1)])
    runs = {}
    for growth in (None, 10.0):
        torch.manual_seed(0)
        agent = ActorCritic(ActorConfig(horizon=15, gradient_growth=growth, hidden=32), 1, 1,
                            torch.device("cpu"))  # fmt: skip
        model = HalfUnstableModel(1, None)
        moved = agent.probe(model, starts)
        imagined = agent.imagine(model, starts)
        runs[growth] = (imagined, agent.gradient_cut(imagined, moved), torch.rand(1))
    (plain, no_cut, after), (probed, cut, after_probe) = runs[None], runs[10.0]
    assert no_cut is None
    torch.testing.assert_close(probed.latents, plain.latents)  # the same draws
    torch.testing.assert_close(after_probe, after)
    assert cut[:32].tolist() == [5.0] * 32 and cut[32:].tolist() == [15.0] * 32

    torch.manual_seed(0)
    agent = ActorCritic(ActorConfig(horizon=15, gradient_growth=10.0, hidden=32), 1, 1,
                        torch.device("cpu"))  # fmt: skip
    figures = agent.update(HalfUnstableModel(1, None), starts)
    assert float(figures["actor/gradient_steps"]) == pytest.approx(10.0)


def _in_units(episodes: Episodes, scale: np.ndarray) -> Episodes:
    scaled = Episodes()
    for episode in episodes:
        scaled.add(
            {**episode, "observations": (episode["observations"] * scale).astype(np.float32)}
        )
    return scaled


def test_an_actor_on_a_state_model_acts_alike_whatever_the_units_of_the_state() -> None:
    """Reacher's velocities are 60x its goal offsets: an actor reading raw states hears
    the velocities only. On the mlp model's standardized state, a task observed in other
    units (x1000 one feature, x0.001 the other) gets the same actions and values."""
    scale = np.array([1000.0, 0.001], dtype=np.float32)
    episodes = linear_episodes(8, 30)
    outputs = []
    for data, units in ((episodes, np.ones(2, np.float32)), (_in_units(episodes, scale), scale)):
        model = build_model(ModelConfig(kind="mlp", hidden=16, layers=1), linear_spec())
        model.prepare_fit(data)
        torch.manual_seed(0)
        agent = ActorCritic(ActorConfig(hidden=32), 2, 1, torch.device("cpu"))
        states = torch.as_tensor(np.concatenate([e["observations"] for e in episodes]) * units)
        with torch.no_grad():
            outputs.append((agent.act(model, states, sample=False)[0], agent.value(model, states)))
    torch.testing.assert_close(outputs[0], outputs[1], atol=1e-4, rtol=1e-4)
    assert outputs[0][0].std() > 0.01  # the actions do depend on the state


def test_an_actor_saved_before_head_inputs_still_reads_raw_latents() -> None:
    model = build_model(ModelConfig(kind="mlp", hidden=16, layers=1), linear_spec())
    model.prepare_fit(_in_units(linear_episodes(4, 30), np.array([50.0, 0.02], np.float32)))
    agent = ActorCritic(ActorConfig(hidden=32), 2, 1, torch.device("cpu"))
    old = agent.state_dict()
    del old["reads_head_inputs"]
    restored = ActorCritic(ActorConfig(hidden=32), 2, 1, torch.device("cpu"))
    restored.load_state_dict(old)
    states = torch.tensor([[20.0, 0.01], [-30.0, -0.02]])
    with torch.no_grad():
        raw = agent.actor(states, sample=False)[0]
        torch.testing.assert_close(restored.act(model, states, sample=False)[0], raw)
        assert not torch.allclose(agent.act(model, states, sample=False)[0], raw)


@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_an_actor_collects_with_its_exploration_noise_and_is_evaluated_without(
    noise: float,
) -> None:
    """An actor's own std shrinks within a few fits (here: at its floor, ~0.007), so
    collecting it adds collect.exploration_noise; evaluated, it acts on its mean."""
    from mbrl_cli.actor_critic.checkpoint import ActorCheckpoint
    from mbrl_cli.models.checkpoint import ModelCheckpoint
    from mbrl_cli.policies.latent import ActorPolicy

    torch.manual_seed(0)
    world = ModelCheckpoint.fresh(ModelConfig(kind="mlp", hidden=16), linear_spec(), "cpu")
    actor = ActorCheckpoint.fresh(ActorConfig(hidden=32), world, torch.device("cpu"))
    with torch.no_grad():
        head = actor.agent.actor.net[-1]
        head.weight.zero_()
        head.bias.copy_(torch.tensor([0.0, -100.0]))  # mean action 0, least std
    policy = ActorPolicy(actor, np.random.default_rng(0), exploration_noise=noise)
    obs = np.random.default_rng(1).normal(size=(4000, 2)).astype(np.float32)
    policy.reset()
    assert np.array_equal(policy.act_batch(obs, explore=False), np.zeros((4000, 1)))
    spread = float(policy.act_batch(obs, explore=True).std())
    assert spread == pytest.approx(max(noise, 0.0067), rel=0.05), spread


def test_symlog_critic_learns_a_value_of_100_in_reward_units() -> None:
    """Reward 10 forever at discount 0.9: V = 100. Regressing symlog(return), the critic
    (read back in reward units, as planners read it) gets there in 400 updates; regressing
    raw returns, it is still short of 90."""
    values = {}
    for symlog_critic in (False, True):
        torch.manual_seed(0)
        model = KnownModel(1, lambda x, u: torch.full_like(x[:, 0], 10.0), step=0.0)
        cfg = ActorConfig(horizon=5, discount=0.9, critic_symlog=symlog_critic,
                          critic_lr=3e-3, slow_critic_tau=0.1, hidden=32)  # fmt: skip
        agent = ActorCritic(cfg, 1, 1, torch.device("cpu"))
        starts = torch.linspace(-1, 1, 64)[:, None]
        for _ in range(400):
            agent.update(model, starts)
        with torch.no_grad():
            values[symlog_critic] = float(agent.critic(starts).mean())
    assert values[True] == pytest.approx(100.0, rel=0.03) and values[False] < 90, values


def test_a_batch_of_starts_gets_each_start_its_own_optimum() -> None:
    """Episodes side by side: one batched plan, one sampling distribution per row."""
    model = KnownModel(2, quadratic_reward)
    starts = torch.tensor([[0.0, 0.0], [0.5, 0.2], [0.1, -0.5]])
    optima = [_optimum(model, start, horizon=3) for start in starts]
    assert all(actions.abs().max() < 1 for actions, _ in optima)  # interior optima
    assert (optima[1][0][0] - optima[2][0][0]).abs().min() > 0.3  # the rows really differ
    cfg = PlanConfig(method="mppi", horizon=3, iterations=12, samples=512, elites=32,
                     policy_samples=0, discount=1.0, min_std=0.01)  # fmt: skip
    torch.manual_seed(0)
    planner = Planner(cfg, TrajectoryScorer(model, 1.0, None, False), None, 2)
    plans = planner.plan_batch(starts)
    for plan, (best_actions, best_score) in zip(plans, optima, strict=True):
        torch.testing.assert_close(plan.actions[0], best_actions[0], atol=0.05, rtol=0)
        assert plan.imagined_return == pytest.approx(best_score, abs=0.01)


def test_rows_kept_after_episodes_end_keep_their_own_warm_start() -> None:
    """Rows whose optima point opposite ways; after the middle episode ends, the two left
    warm-start from their own previous plans: one narrow iteration then suffices."""
    drift = torch.tensor([0.8, -0.6])

    def reward(x, u):  # the optimum is +drift where x0 > 0 and -drift where x0 < 0
        side = torch.sign(x[:, :1])
        return -((u - side * drift) ** 2).sum(-1)

    model = KnownModel(2, reward)
    # acting on the mean, which the warm start carries (an elite lies within std of it)
    cfg = PlanConfig(method="mppi", horizon=3, iterations=10, samples=256, elites=32,
                     policy_samples=0, discount=1.0, min_std=0.01, max_std=0.3,
                     mppi_action="mean")  # fmt: skip
    torch.manual_seed(0)
    planner = Planner(cfg, TrajectoryScorer(model, 1.0, None, False), None, 2)
    starts = torch.tensor([[1.0, 0.0], [2.0, 0.0], [-1.0, 0.0]])
    planner.plan_batch(starts)
    planner.keep(torch.tensor([0, 2]))
    plans = planner.plan_batch(starts[[0, 2]], iterations=1)
    torch.testing.assert_close(plans[0].actions[0], drift, atol=0.1, rtol=0)
    torch.testing.assert_close(plans[1].actions[0], -drift, atol=0.1, rtol=0)
    planner.reset()  # cold, the same single iteration stays far from the optimum
    cold = planner.plan_batch(starts[[0, 2]], iterations=1)
    assert (cold[0].actions[0] - drift).abs().max() > 0.3


def _two_members(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Pushing past 0.5 pays 1 on the second half of the rows (one member of an ensemble,
    as the mlp kind lays its members out in blocks) and costs 4 on the first."""
    second = torch.arange(u.shape[0]) >= -(-u.shape[0] // 2)
    pushed = u[:, 0] > 0.5
    bonus = torch.where(second, 1.0, -4.0) * pushed
    return bonus - (u**2).sum(-1)


def test_particles_score_a_plan_by_what_the_members_agree_on() -> None:
    """One particle a candidate: CEM's best is a push that only the optimistic member
    rates. Two, one per member: the mean says pushing costs, and the plan stays near 0."""
    model = KnownModel(1, _two_members)
    chosen = {}
    for particles in (1, 2):
        torch.manual_seed(0)
        cfg = PlanConfig(method="cem", horizon=1, iterations=3, samples=200, elites=20,
                         policy_samples=0, discount=1.0, particles=particles)  # fmt: skip
        scorer = TrajectoryScorer(model, 1.0, None, False, particles=particles)
        plan = Planner(cfg, scorer, None, 1).plan(torch.zeros(1))
        chosen[particles] = (float(plan.actions[0, 0]), plan.imagined_return)
    assert chosen[1][0] > 0.5 and chosen[1][1] > 0.5, chosen
    assert abs(chosen[2][0]) < 0.3 and chosen[2][1] == pytest.approx(0.0, abs=0.1), chosen


def test_particles_with_policy_samples_is_a_config_error() -> None:
    with pytest.raises(ValueError, match="plan.particles > 1 needs plan.policy_samples: 0"):
        PlanConfig(particles=5, policy_samples=24)
