"""World models learn known systems, measure compounding error, and save/load exactly."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mbrl_cli.config.schema import EnvConfig, ModelConfig, PlanConfig
from mbrl_cli.data import Episodes
from mbrl_cli.data.sequences import SequenceSampler, observed_returns
from mbrl_cli.envs import describe_env, make_env
from mbrl_cli.errors import UserError
from mbrl_cli.models.checkpoint import ModelCheckpoint
from mbrl_cli.models.layers import ShiftedConvEncoder, SimNorm, bin_values, bins_mean, two_hot
from mbrl_cli.planning import Planner, TrajectoryScorer
from mbrl_cli.policies import RandomPolicy
from mbrl_cli.policies.rollout import collect_steps
from mbrl_cli.stages.dream import open_loop_errors
from mbrl_cli.stages.fit_model import value_calibration
from tests.conftest import TINY
from tests.systems import linear_episodes, linear_spec, walled_episodes, walled_spec

CPU = torch.device("cpu")


def _fit(cfg: ModelConfig, spec, episodes, seed: int = 0) -> ModelCheckpoint:
    torch.manual_seed(seed)
    checkpoint = ModelCheckpoint.fresh(cfg, spec, CPU)
    checkpoint.trainer.fit(episodes, np.random.default_rng(seed), lambda m, s: None)
    return checkpoint


def _errors(checkpoint, episodes, horizon: int, seed: int = 1) -> np.ndarray:
    sampler = SequenceSampler(episodes, horizon, CPU)
    batch = sampler.sample(128, np.random.default_rng(seed))
    checkpoint.model.eval()
    with torch.no_grad():
        errors, _, _ = open_loop_errors(checkpoint.model, batch, 1, horizon, pixels=False)
    return errors


def _alive_after_pushes(model) -> np.ndarray:
    """Continue probabilities of six walled-system steps: two through a wall, four inside."""
    xs = torch.tensor([[-1.0], [1.0], [0.0], [0.0], [0.5], [-0.5]])
    push = torch.tensor([[-1.0], [1.0], [1.0], [-1.0], [-1.0], [1.0]])  # out, out, then in
    with torch.no_grad():
        z, _ = model.imagine_step(model.initial_latent(xs), push)
        return model.continue_prob(z).numpy()


@pytest.fixture(scope="module")
def pendulum_data():
    cfg = EnvConfig(id="Pendulum-v1")
    spec = describe_env(cfg)
    rng = np.random.default_rng(0)
    with make_env(cfg) as env:
        episodes, _ = collect_steps(env, RandomPolicy(spec.action_dim, rng), 4000, rng)
    return spec, episodes


def test_mlp_learns_a_known_linear_system() -> None:
    episodes = linear_episodes(40, 50)
    cfg = ModelConfig(kind="mlp", hidden=64, layers=2, lr=3e-3, mlp={"max_epochs": 60})
    checkpoint = _fit(cfg, linear_spec(), episodes)
    errors = _errors(checkpoint, linear_episodes(10, 50, seed=5), horizon=10)
    state_var = np.var(episodes.flat()["observations"], axis=0).mean()
    assert errors[0] < 1e-3 * state_var  # one step: near zero
    assert errors[9] < 2e-2 * state_var  # ten steps open loop: still small


def test_open_loop_error_grows_with_k_and_training_helps(pendulum_data) -> None:
    spec, episodes = pendulum_data
    cfg = ModelConfig(kind="mlp", hidden=128, layers=2, lr=2e-3, mlp={"max_epochs": 20})
    untrained = ModelCheckpoint.fresh(cfg, spec, CPU)
    untrained.model.fit_normalizer(SequenceSampler(episodes, 1, CPU).batch(np.arange(2000)))
    trained = _fit(cfg, spec, episodes)
    errors = _errors(trained, episodes, horizon=20)
    assert errors[19] > 3 * errors[0]  # compounding
    assert np.all(np.diff(errors[::5]) > 0)
    assert errors[0] * 20 < _errors(untrained, episodes, horizon=1)[0]


def test_spectral_norm_lowers_the_smoothness_figure(pendulum_data) -> None:
    spec, episodes = pendulum_data
    batch = SequenceSampler(episodes, 1, CPU).batch(np.arange(256))
    figures = {}
    for spectral in (False, True):
        cfg = ModelConfig(kind="mlp", hidden=128, layers=2, lr=2e-3,
                          mlp={"max_epochs": 10, "spectral_norm": spectral})  # fmt: skip
        model = _fit(cfg, spec, episodes).model
        figures[spectral] = model.jacobian_spectral_norm(batch["obs"][:, 0], batch["actions"][:, 0])
    assert figures[True] < figures[False]


def test_smoothness_figure_is_the_mean_largest_singular_value_of_each_jacobian() -> None:
    """Against torch's own Jacobian, sample by sample and member by member."""
    torch.manual_seed(0)
    cfg = ModelConfig(kind="mlp", hidden=32, layers=2, mlp={"ensemble": 3})
    model = ModelCheckpoint.fresh(cfg, linear_spec(), CPU).model
    states, actions = torch.randn(4, 2), torch.rand(4, 1) * 2 - 1
    expected = []
    for x in model._inputs(states, actions):
        for member in range(3):
            jac = torch.autograd.functional.jacobian(
                lambda v, m=member: model.net(v.expand(3, 1, -1))[m, 0, :-1], x
            )
            expected.append(torch.linalg.matrix_norm(jac, ord=2))
    figure = model.jacobian_spectral_norm(states, actions)
    assert figure == pytest.approx(float(torch.stack(expected).mean()), rel=1e-5)


def test_tdmpc_consistency_loss_falls(pendulum_data) -> None:
    spec, episodes = pendulum_data
    torch.manual_seed(0)
    cfg = ModelConfig(kind="tdmpc", hidden=64, layers=2, latent_dim=32, lr=3e-4, batch_size=64)
    checkpoint = ModelCheckpoint.fresh(cfg, spec, CPU)
    sampler = SequenceSampler(episodes, 3, CPU)
    rng = np.random.default_rng(0)
    probe = sampler.sample(256, rng)
    with torch.no_grad():
        before = checkpoint.model.loss(probe)[1]
    for update in range(400):
        checkpoint.trainer._step(sampler.sample(64, rng))
        if update == 99:
            with torch.no_grad():
                early = checkpoint.model.loss(probe)[1]
    with torch.no_grad():
        after = checkpoint.model.loss(probe)[1]
    assert early["consistency_loss"] < 0.5 * before["consistency_loss"]
    # Relative to the spread of the latents (which grows as reward and value shape them),
    # the dynamics' prediction error keeps falling.
    assert after["consistency_relative"] < 0.25 * before["consistency_relative"]


def test_tdmpc_td_targets_stay_within_what_the_rewards_allow() -> None:
    """A target Q gone wild (5e8) cannot pull Q past the returns rewards of [lo, 0] allow."""
    torch.manual_seed(0)
    cfg = ModelConfig(kind="tdmpc", hidden=32, latent_dim=16, discount=0.9)
    model = ModelCheckpoint.fresh(cfg, linear_spec(), CPU).model.train()
    batch = SequenceSampler(linear_episodes(10, 20), 3, CPU).sample(64, np.random.default_rng(0))
    with torch.no_grad():
        model.q_target.layers[-1].bias.fill_(20.0)  # symexp(20): about 5e8
        _, parts = model.loss(batch)
    lowest = float(batch["rewards"].min()) / (1 - cfg.discount)
    assert model.reward_high <= 0 and model.reward_low == pytest.approx(
        float(batch["rewards"].min())
    )
    # Q starts near 0 in symlog space, so its error is at most symlog(lowest)^2.
    assert parts["value_loss"] <= float(np.log1p(-lowest)) ** 2


@pytest.mark.parametrize("bins", [0, 101])
def test_tdmpc_action_value_is_the_mean_of_its_first_two_q_heads(bins: int) -> None:
    """The planner's in-horizon estimates run two Q heads, not five: the same numbers the
    whole ensemble gives for those heads, and at the prior's action near the value."""
    torch.manual_seed(0)
    cfg = ModelConfig(kind="tdmpc", hidden=32, latent_dim=16, tdmpc={"bins": bins})
    spec = linear_spec()
    model = ModelCheckpoint.fresh(cfg, spec, CPU).model.eval()
    with torch.no_grad():
        for layer in model.q.layers:  # heads that differ (a zeroed last layer would not)
            layer.weight.normal_(0, 0.5)
        z = model.initial_latent(torch.randn(7, *spec.obs_shape))
        a = torch.rand(7, spec.action_dim) * 2 - 1
        every_head = model._q_all(z, a)
        torch.testing.assert_close(model.action_value(z, a), every_head[:2].mean(0))
        assert not torch.allclose(every_head[:2].mean(0), every_head.mean(0))
        prior = model.policy_prior(z, sample=False)
        torch.testing.assert_close(model._q_all(z, prior).mean(0), model.value(z))
        # TD targets run only the random pair of target heads they take the least of
        pair = torch.tensor([3, 1])
        torch.testing.assert_close(model._q_all(z, a, heads=pair), every_head[pair])


def test_lambda_returns_span_one_step_targets_to_the_windows_real_rewards() -> None:
    """lam = 0: r + d V'; lam = 1: the window's discounted rewards, then V of its last next
    state once; an episode that ends in the window's last step bootstraps nothing."""
    from mbrl_cli.models.tdmpc import lambda_returns

    rewards = torch.tensor([[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]])
    values = torch.tensor([[10.0, 20.0, 30.0], [5.0, 5.0, 5.0]])
    discounts = torch.tensor([[0.5, 0.5, 0.5], [0.5, 0.5, 0.0]])  # row 1 ends at its last step
    one_step = lambda_returns(rewards, values, discounts, 0.0)
    assert torch.equal(one_step, rewards + discounts * values)
    full = lambda_returns(rewards, values, discounts, 1.0)
    assert full[0].tolist() == [1 + 0.5 * (2 + 0.5 * (3 + 0.5 * 30)), 2 + 0.5 * (3 + 0.5 * 30),
                                3 + 0.5 * 30]  # fmt: skip
    assert full[1].tolist() == [1.75, 1.5, 1.0]
    half = lambda_returns(rewards, values, discounts, 0.5)[0, 1]
    assert half == pytest.approx(2 + 0.5 * (0.5 * 20 + 0.5 * (3 + 0.5 * 30)))


def _rescaled(episodes, scale: np.ndarray):
    """The same system seen through features on very different scales."""
    for episode in episodes:
        episode["observations"] = episode["observations"] * scale.astype(np.float32)
    return episodes


def test_tdmpc_normalized_obs_learn_rewards_of_a_tiny_feature() -> None:
    """x2 observed at 1/1000 of x1's scale (Reacher's offsets beside its joint speeds): with
    the standardizer the reward, -|x|^2, is learned far better in the same updates."""
    scale = np.array([30.0, 0.03])
    errors = {}
    for normalize in (False, True):
        cfg = ModelConfig(
            kind="tdmpc", hidden=64, latent_dim=16, updates=300, tdmpc={"normalize_obs": normalize}
        )
        spec = linear_spec()
        model = _fit(cfg, spec, _rescaled(linear_episodes(40, 20), scale)).model.eval()
        test = SequenceSampler(_rescaled(linear_episodes(10, 20, seed=1), scale), 1, CPU)
        batch = test.sample(512, np.random.default_rng(2))
        with torch.no_grad():
            z = model.initial_latent(batch["obs"][:, 0])
            _, predicted = model.imagine_step(z, batch["actions"][:, 0])
        errors[normalize] = float((predicted - batch["rewards"][:, 0]).abs().mean())
        if normalize:  # fixed by the first fit from the training data, then left alone
            assert model.obs_stats_fixed and model.obs_std[0] > 100 * model.obs_std[1]
            before = model.obs_std.clone()
            model.prepare_fit(_rescaled(linear_episodes(5, 20, seed=3), 10 * scale))
            assert torch.equal(model.obs_std, before)
    assert errors[True] < 0.5 * errors[False], errors


def test_tdmpc_squashed_obs_reach_the_encoder_as_symlogs_of_the_standardized_features() -> None:
    """With `squash_obs`, a feature 20 stds off the first fit's spread reaches the encoder as
    symlog(20) = 3.04, not 20, beside a feature at 1 std (0.69)."""
    torch.manual_seed(0)
    cfg = ModelConfig(kind="tdmpc", hidden=32, latent_dim=16,
                      tdmpc={"normalize_obs": True, "squash_obs": True})  # fmt: skip
    model = ModelCheckpoint.fresh(cfg, linear_spec(), CPU).model.eval()
    model.prepare_fit(linear_episodes(10, 20))
    seen: list[torch.Tensor] = []
    model.encoder.register_forward_pre_hook(lambda module, args: seen.append(args[0]))
    obs = (model.obs_mean + model.obs_std * torch.tensor([20.0, 1.0]))[None]
    with torch.no_grad():
        model.initial_latent(obs)
    torch.testing.assert_close(seen[0], torch.log1p(torch.tensor([[20.0, 1.0]])))


def test_end_windows_are_oversampled() -> None:
    episodes = walled_episodes(40)
    sampler = SequenceSampler(episodes, 3, CPU, end_fraction=0.25)
    batch = sampler.sample(4000, np.random.default_rng(0))
    share = batch["terminated"][:, -1].float().mean().item()
    plain = SequenceSampler(episodes, 3, CPU).sample(4000, np.random.default_rng(0))
    base = plain["terminated"][:, -1].float().mean().item()
    assert base < 0.2 and share == pytest.approx(0.25 + 0.75 * base, abs=0.03)


def test_padded_windows_show_episodes_shorter_than_the_window() -> None:
    """Windows of 32 over episodes that mostly end sooner: padded, every terminated episode
    is seen, each fall in as many windows as its length allows, the rest masked off."""
    episodes = walled_episodes(40)
    plain = SequenceSampler(episodes, 32, CPU)
    padded = SequenceSampler(episodes, 32, CPU, pad_ends=True)
    ended = [len(ep["actions"]) for ep in episodes if ep["terminated"][-1]]
    cut = [len(ep["actions"]) for ep in episodes if not ep["terminated"][-1]]
    assert padded.num_windows == sum(ended) + sum(max(0, n - 31) for n in cut)
    assert plain.num_windows < padded.num_windows / 2 and "mask" not in plain.batch(np.arange(1))
    batch = padded.batch(np.arange(padded.num_windows))
    mask = batch["mask"]
    assert int(batch["terminated"][mask].sum()) == sum(min(n, 32) for n in ended)
    real = mask.sum(1)
    short = int(torch.nonzero(real < 32)[0])  # a window that runs past its episode's end
    n = int(real[short])
    assert torch.equal(batch["obs"][short, n:], batch["obs"][short, n : n + 1].expand(33 - n, -1))


def test_rssm_learns_falls_from_episodes_shorter_than_its_window() -> None:
    """Half the episodes end before 32 steps, the RSSM's window: it still learns where."""
    cfg = ModelConfig(kind="rssm", hidden=64, batch_size=16, updates=300,
                      rssm={"deter": 64, "stoch": 8, "classes": 8, "seq_len": 32})  # fmt: skip
    model = _fit(cfg, walled_spec(), walled_episodes(200)).model.eval()
    alive = _alive_after_pushes(model)
    # Unpadded, this fit reads 0.997-0.998 for all six: it never saw most falls.
    assert alive[:2].mean() < 0.85 and (alive[2:] > 0.98).all(), alive


def test_episodic_tdmpc_learns_where_a_known_system_ends() -> None:
    """Imagined steps that cross a wall at |x| = 1 end; steps that stay inside go on."""
    cfg = ModelConfig(kind="tdmpc", hidden=64, latent_dim=16, updates=600, tdmpc={"episodic": True})
    checkpoint = _fit(cfg, walled_spec(), walled_episodes(200))
    model = checkpoint.model.eval()
    alive = _alive_after_pushes(model)
    assert (alive[:2] < 0.2).all() and (alive[2:] > 0.9).all(), alive
    assert not ModelCheckpoint.fresh(
        ModelConfig(kind="tdmpc"), walled_spec(), CPU
    ).model.has_continue


def test_episodic_mlp_plans_away_from_an_end_its_rewards_do_not_show() -> None:
    """InvertedPendulum's shape: 1 per step, the step that ends included, so only the
    termination head tells a plan through the wall from one that stays inside. CEM over
    PETS' summed rewards, from next to each wall, then pushes inward."""
    episodes = Episodes()
    for episode in walled_episodes(200):
        episodes.add({**episode, "rewards": np.ones_like(episode["rewards"])})
    cfg = ModelConfig(kind="mlp", hidden=64, mlp={"ensemble": 2, "max_epochs": 30,
                                                  "episodic": True})  # fmt: skip
    model = _fit(cfg, walled_spec(), episodes).model.eval()
    alive = _alive_after_pushes(model)
    assert (alive[:2] < 0.2).all() and (alive[2:] > 0.9).all(), alive
    plan_cfg = PlanConfig(method="cem", horizon=3, iterations=3, samples=200, elites=20,
                          policy_samples=0, discount=1.0)  # fmt: skip
    scorer = TrajectoryScorer(model, 1.0, None, False)
    torch.manual_seed(0)
    for x, inward in ((0.9, -1.0), (-0.9, 1.0)):
        plan = Planner(plan_cfg, scorer, None, 1).plan(torch.tensor([x]))
        with torch.no_grad():
            outward = scorer(torch.tensor([x]), torch.full((3, 1, 1), -inward)).total
        # one step out ends it (the first 1 counted, little after); inside, ~1 per step
        assert float(plan.actions[0, 0]) * inward > 0, (x, plan.actions)
        assert plan.imagined_return > 2.5 and float(outward) < 1.5, (x, plan, outward)
    blind = ModelCheckpoint.fresh(ModelConfig(kind="mlp"), walled_spec(), CPU).model
    assert not blind.has_continue and blind.termination_head is None


def test_mlp_imagined_rewards_stay_within_the_rewards_it_saw() -> None:
    """Far off its data an mlp extrapolates without limit; its rewards do not (0 and 1 on
    the walled system). Checkpoints written without the bounds still load, unbounded."""
    cfg = ModelConfig(kind="mlp", hidden=32, mlp={"ensemble": 2, "max_epochs": 5})
    model = _fit(cfg, walled_spec(), walled_episodes(50)).model.eval()
    far = torch.tensor([[-40.0], [25.0], [0.0]])
    with torch.no_grad():
        _, reward = model.imagine_step(far, torch.tensor([[1.0], [-1.0], [0.0]]))
    assert ((reward >= 0.0) & (reward <= 1.0)).all(), reward
    assert (float(model.reward_low), float(model.reward_high)) == (0.0, 1.0)
    older = {k: v for k, v in model.state_dict().items() if not k.startswith("reward_")}
    older |= {"reward_mean": model.reward_mean, "reward_std": model.reward_std}
    model.load_state_dict(older)  # strict: an older checkpoint lacks the two bounds
    assert torch.isinf(model.reward_high) and torch.isinf(model.reward_low)


def test_tdmpc_q_learns_the_step_that_ends_an_episode() -> None:
    """A push through the wall ends the episode with reward 0, so its Q is 0; inside, Q
    is the discounted sum of 1s. Windows must lie inside episodes, so without padding a
    termination is only at a window's last step and Q of an encoded state never sees one
    (this fit read Q 1.4-2.2 at the wall and a continue probability of 0.68 on seed 1)."""
    for seed in (0, 1):
        cfg = ModelConfig(kind="tdmpc", hidden=64, latent_dim=16, updates=400, discount=0.9,
                          tdmpc={"episodic": True})  # fmt: skip
        model = _fit(cfg, walled_spec(), walled_episodes(200, seed=seed), seed=seed).model.eval()
        xs = torch.tensor([[0.9], [-0.9], [0.0], [0.3]])
        push = torch.tensor([[1.0], [-1.0], [0.0], [0.0]])  # out, out, stay, stay
        with torch.no_grad():
            z = model.initial_latent(xs)
            q = model._q_all(z, push).mean(0).numpy()
            alive = model.continue_prob(model.imagine_step(z, push)[0]).numpy()
        assert (np.abs(q[:2]) < 0.6).all() and (q[2:] > 2.5).all(), (seed, q)
        assert (alive[:2] < 0.1).all() and (alive[2:] > 0.95).all(), (seed, alive)


def test_two_hot_encodes_a_target_as_the_mean_of_two_bins() -> None:
    """Each target's weight lies on the two bins around it and averages back to it; targets
    past the range sit on its edge bin."""
    values = bin_values(101)  # steps of 0.2 on [-10, 10]
    targets = torch.tensor([0.0, 0.3, -2.71, 9.95, 14.0, -30.0])
    encoded = two_hot(targets, values)
    assert torch.allclose(encoded.sum(-1), torch.ones(6))
    assert ((encoded > 0).sum(-1) <= 2).all()
    np.testing.assert_allclose((encoded * values).sum(-1), [0.0, 0.3, -2.71, 9.95, 10, -10],
                               atol=1e-5)  # fmt: skip
    logits = torch.log(encoded.clamp_min(1e-12))
    np.testing.assert_allclose(bins_mean(logits, values), (encoded * values).sum(-1), atol=1e-5)


def test_tdmpc_with_discrete_heads_learns_rewards_and_the_end_of_an_episode() -> None:
    """`model.tdmpc.bins`: the walled system of the test above through TD-MPC2's discrete
    regression. Zeroed last layers start every head at 0; the fit learns the rewards (1
    inside, 0 through the wall) closer than the scalar heads' 400 updates do (-0.12 to
    0.95), Q near 0 for a push through the wall and the discounted sum of 1s inside (4.4
    after 800 updates, where the bounded cross-entropy climbs slower than squared error:
    2.0 after 400, against 3.4)."""
    cfg = ModelConfig(kind="tdmpc", hidden=64, latent_dim=16, updates=800, discount=0.9,
                      tdmpc={"episodic": True, "bins": 101})  # fmt: skip
    torch.manual_seed(0)
    fresh = ModelCheckpoint.fresh(cfg, walled_spec(), CPU).model.eval()
    xs = torch.tensor([[0.9], [-0.9], [0.0], [0.3]])
    push = torch.tensor([[1.0], [-1.0], [0.0], [0.0]])  # out, out, stay, stay
    with torch.no_grad():
        z = fresh.initial_latent(xs)
        assert fresh._q_all(z, push).abs().max() < 1e-5
        assert fresh.imagine_step(z, push)[1].abs().max() < 1e-5
    model = _fit(cfg, walled_spec(), walled_episodes(200)).model.eval()
    with torch.no_grad():
        z = model.initial_latent(xs)
        q = model._q_all(z, push).mean(0).numpy()
        reward = model.imagine_step(z, push)[1].numpy()
    assert (np.abs(q[:2]) < 0.3).all() and (q[2:] > 3.5).all(), q
    np.testing.assert_allclose(reward, [0.0, 0.0, 1.0, 1.0], atol=0.05)
    with pytest.raises(ValueError, match="bins"):
        ModelConfig(kind="tdmpc", tdmpc={"bins": 2})


def test_windows_carry_the_return_observed_to_a_termination() -> None:
    """Each transition's discounted return to the end of an episode that terminated; none
    (NaN) in an episode the time limit cut, whose future is unknown."""
    episodes = walled_episodes(40, steps=12)
    sampler = SequenceSampler(episodes, 3, CPU, pad_ends=True, returns_discount=0.9)
    batch = sampler.batch(np.arange(sampler.num_windows))
    assert "returns" not in SequenceSampler(episodes, 3, CPU, pad_ends=True).batch(np.arange(1))
    first, n = 0, 0
    for episode in episodes:
        n = len(episode["actions"])
        rewards = episode["rewards"].astype(np.float64)
        expected = [sum(0.9**k * r for k, r in enumerate(rewards[t:])) for t in range(n)]
        got = sampler.returns[first : first + n]
        if episode["terminated"][-1]:
            np.testing.assert_allclose(got, expected, rtol=1e-5)
        else:
            assert np.isnan(got).all()
        first += n
    assert batch["returns"].shape == batch["rewards"].shape
    ended = batch["terminated"].any(1)
    assert ended.any() and not torch.isnan(batch["returns"][ended]).any()


def test_tdmpc_return_floor_carries_an_end_far_ahead_back_at_once() -> None:
    """Random walks between walls last ~25 steps from the middle. With slow targets (rate
    0.01) 150 updates carry rewards back a step or two: Q of the middle reads 2-3 on
    seeds 0 and 1. Floored by the returns observed to each fall, it reads what was seen."""
    q = {}
    for floor in (False, True):
        cfg = ModelConfig(kind="tdmpc", hidden=32, latent_dim=16, updates=150, discount=0.99,
                          tdmpc={"episodic": True, "return_floor": floor})  # fmt: skip
        model = _fit(cfg, walled_spec(), walled_episodes(200)).model.eval()
        xs, stay = torch.tensor([[0.0], [0.9]]), torch.zeros(2, 1)
        with torch.no_grad():
            q[floor] = model._q_all(model.initial_latent(xs), stay).mean(0).numpy()
    assert q[False][0] < 5.0 and q[True][0] > 12.0, q
    assert q[True][1] < q[True][0] - 5.0, q  # near the wall less is left, and Q knows it


def test_returns_are_observed_where_what_the_data_misses_weighs_little() -> None:
    """Every step of an episode that terminated; of one the time limit cut, the steps at
    least log(0.05)/log(0.5) = 4.3 steps before the cut. Each index names its observation."""
    episodes = walled_episodes(40, steps=12)
    index, returns = observed_returns(episodes, 0.5)
    flat, expected_index, expected = episodes.flat(), [], []
    first = 0
    for episode in episodes:
        n, rewards = len(episode["actions"]), episode["rewards"].astype(np.float64)
        for t in range(n):
            if episode["terminated"][-1] or n - t >= 5:
                expected_index.append(first + t)
                expected.append(sum(0.5**k * r for k, r in enumerate(rewards[t:])))
        first += n + 1
    assert any(not e["terminated"][-1] for e in episodes)
    np.testing.assert_array_equal(index, expected_index)
    np.testing.assert_allclose(returns, expected)
    np.testing.assert_array_equal(flat["observations"][index[:3]], flat["observations"][:3])


def test_value_calibration_shows_a_value_short_of_the_returns_seen() -> None:
    """The slow-target fit of the test above reads a value far under the returns its data
    shows (1.9 against 20.1 on seed 0); the floored fit reads near them (16.8)."""
    episodes, calibrations = walled_episodes(200), {}
    for floor in (False, True):
        cfg = ModelConfig(kind="tdmpc", hidden=32, latent_dim=16, updates=150, discount=0.99,
                          tdmpc={"episodic": True, "return_floor": floor})  # fmt: skip
        model = _fit(cfg, walled_spec(), episodes).model
        calibrations[floor] = value_calibration(model, episodes, 0.99)
    low, floored = calibrations[False], calibrations[True]
    observed = low["model/value_observed_return"]
    assert observed > 10.0 and floored["model/value_observed_return"] == observed
    assert low["model/value_mean"] < 0.25 * observed, calibrations
    assert floored["model/value_mean"] > 0.7 * observed, calibrations
    assert floored["model/value_abs_error"] < low["model/value_abs_error"], calibrations


def test_tdmpc_loss_ignores_what_follows_an_episodes_end() -> None:
    """Padded windows: whatever lies past the end (the last observation repeated) counts
    for nothing, and a batch with nothing padded gives the unpadded loss."""
    cfg = ModelConfig(kind="tdmpc", hidden=32, latent_dim=16, tdmpc={"episodic": True})
    torch.manual_seed(0)
    model = ModelCheckpoint.fresh(cfg, walled_spec(), CPU).model
    assert model.pads_episode_ends
    episodes = walled_episodes(40)
    sampler = SequenceSampler(episodes, 3, CPU, pad_ends=True)
    ends = sampler.batch(sampler.end_windows)
    assert (~ends["mask"]).any() and ends["mask"][:, 0].all()
    changed = {k: v.clone() for k, v in ends.items()}
    past = ~changed["mask"]
    changed["actions"][past] = 0.7
    changed["rewards"][past] = 5.0
    changed["obs"][:, 1:][past] = 3.0
    inside = sampler.batch(np.flatnonzero(sampler.real_steps == 3)[:64])
    assert inside["mask"].all()
    plain = {k: v for k, v in inside.items() if k != "mask"}
    model.eval()  # no running statistics move between the calls

    def loss(batch) -> float:
        torch.manual_seed(1)  # the same draws (next actions, the pair of Q heads) each time
        with torch.no_grad():
            return model.loss(batch)[0].item()

    assert loss(ends) == pytest.approx(loss(changed), rel=1e-6)
    assert loss(inside) == loss(plain)


def test_tdmpc_prior_keeps_a_known_system_inside_its_walls() -> None:
    """Alive reward 1 until |x| > 1: Q must prefer the inward push on either side, and the
    prior learned from it must not step through a wall (any step that stays inside is
    worth as much: with the episode ends in its windows, this fit's prior at x = 0.8 is
    -0.13, short of "inward" but inside: Q is flat over the steps that stay in)."""
    cfg = ModelConfig(kind="tdmpc", hidden=64, latent_dim=16, updates=400, discount=0.95)
    model = _fit(cfg, walled_spec(), walled_episodes(200)).model.eval()
    xs = torch.tensor([[-0.8], [0.8]])
    with torch.no_grad():
        z = model.initial_latent(xs)
        prior = model.policy_prior(z, sample=False)[:, 0]
        gap = (model._q_all(z, -torch.ones(2, 1)) - model._q_all(z, torch.ones(2, 1))).mean(0)
    # The prior's step keeps x inside on either side, however it got there; a saturated
    # prior (+1 everywhere) steps to 1.1, through the wall.
    assert (torch.tensor([-0.8, 0.8]) + 0.3 * prior).abs().max() < 0.97, prior
    assert gap[0] < -0.2 and gap[1] > 0.2, gap  # Q itself prefers the inward push


def test_rssm_learns_to_reconstruct_pixels() -> None:
    env_cfg = EnvConfig(id="InvertedPendulum-v5", obs="pixels")
    spec = describe_env(env_cfg)
    rng = np.random.default_rng(0)
    with make_env(env_cfg) as env:
        episodes, _ = collect_steps(env, RandomPolicy(spec.action_dim, rng), 300, rng)
    torch.manual_seed(0)
    rssm = {"deter": 64, "stoch": 8, "classes": 8, "cnn_depth": 8, "seq_len": 8}
    cfg = ModelConfig(kind="rssm", hidden=64, batch_size=8, rssm=rssm)
    checkpoint = ModelCheckpoint.fresh(cfg, spec, CPU)
    sampler = SequenceSampler(episodes, 8, CPU, shorten=True)
    probe = sampler.sample(16, rng)
    before = checkpoint.model.loss(probe)[1]["reconstruction_loss"]
    for _ in range(120):
        checkpoint.trainer._step(sampler.sample(8, rng))
    after = checkpoint.model.loss(probe)[1]["reconstruction_loss"]
    assert after < 0.25 * before


def test_spatial_pixel_encoder_shifts_training_frames_only() -> None:
    """Shifts come from replicate padding: a frame of one colour reads the same however it
    is shifted; a real frame reads differently from call to call in training only."""
    torch.manual_seed(0)
    encoder = ShiftedConvEncoder(64, 64, channels=6)
    flat = torch.full((8, 64, 64, 6), 120, dtype=torch.uint8)
    torch.testing.assert_close(encoder(flat), encoder(flat[:1]).expand(8, -1))
    frames = torch.randint(0, 256, (8, 64, 64, 6), dtype=torch.uint8)
    assert not torch.equal(encoder(frames), encoder(frames))
    encoder.eval()
    assert torch.equal(encoder(frames), encoder(frames))
    assert encoder(frames).shape == (8, 64)
    with pytest.raises(ValueError, match="multiple of 16"):
        ShiftedConvEncoder(40, 64)


def test_simnorm_is_a_softmax_over_each_strided_group() -> None:
    """Entry i is in group i mod (D/8); a consecutive input (a conv map's neighbouring
    cells) is regrouped first, so its groups are the consecutive runs of 8."""
    torch.manual_seed(0)
    x = 4 * torch.randn(5, 3, 64)
    strided = SimNorm(8)(x).view(5, 3, 8, 8)
    torch.testing.assert_close(strided, torch.softmax(x.view(5, 3, 8, 8), dim=-2))
    runs = torch.softmax(x.view(5, 3, 8, 8), dim=-1)  # [.., group, member]
    regrouped = SimNorm(8, consecutive_input=True)(x).view(5, 3, 8, 8)  # [.., member, group]
    torch.testing.assert_close(regrouped, runs.transpose(-1, -2))


def test_a_model_checkpoint_of_another_format_is_refused_naming_the_versions(tmp_path) -> None:
    cfg = ModelConfig(kind="tdmpc", hidden=32, layers=2, latent_dim=16)
    checkpoint = ModelCheckpoint.fresh(cfg, linear_spec(), CPU)
    payload = checkpoint.payload()
    old = {k: v for k, v in payload.items() if k not in ("format", "mbrl_version")}
    torch.save(old, tmp_path / "old.pt")
    with pytest.raises(UserError, match=r"written by an older mbrl in artifact format 1; "
                       r"this mbrl 0\.1\.0 reads format 2"):  # fmt: skip
        ModelCheckpoint.load(tmp_path / "old.pt")
    torch.save({**payload, "format": 7, "mbrl_version": "0.9.0"}, tmp_path / "new.pt")
    with pytest.raises(UserError, match=r"written by mbrl 0\.9\.0 in artifact format 7"):
        ModelCheckpoint.load(tmp_path / "new.pt")


def test_a_checkpoint_that_does_not_fit_its_config_says_what_does_not(tmp_path) -> None:
    cfg = ModelConfig(kind="tdmpc", hidden=32, layers=2, latent_dim=16)
    payload = ModelCheckpoint.fresh(cfg, linear_spec(), CPU).payload()
    payload["model_config"] = {**payload["model_config"], "hidden": 64}
    torch.save(payload, tmp_path / "model.pt")
    with pytest.raises(UserError, match=r"does not match its config \(RuntimeError: .*size "
                       r"mismatch for"):  # fmt: skip
        ModelCheckpoint.load(tmp_path / "model.pt")


@pytest.mark.parametrize("kind", ["mlp", "tdmpc", "rssm"])
def test_save_then_load_gives_identical_predictions(kind, tmp_path) -> None:
    episodes = linear_episodes(6, 20)
    sizes = {"hidden": 32, "layers": 2, "latent_dim": 16, "updates": 5, "batch_size": 8}
    mlp, rssm = {"max_epochs": 2, "ensemble": 2}, {"deter": 16, "seq_len": 5}
    cfg = ModelConfig(kind=kind, mlp=mlp, rssm=rssm, **sizes)
    checkpoint = _fit(cfg, linear_spec(), episodes)
    checkpoint.save(tmp_path / "model")
    loaded = ModelCheckpoint.load(tmp_path / "model")
    obs = torch.as_tensor(episodes[0]["observations"][:8])
    actions = torch.as_tensor(episodes[0]["actions"][:8])
    outputs = []
    for model in (checkpoint.model, loaded.model):
        model.eval()
        torch.manual_seed(3)
        with torch.no_grad():
            latent, reward = model.imagine_step(model.initial_latent(obs), actions)
        outputs.append((latent, reward))
    torch.testing.assert_close(outputs[0][0], outputs[1][0], rtol=0, atol=0)
    torch.testing.assert_close(outputs[0][1], outputs[1][1], rtol=0, atol=0)
    assert loaded.trainer.total_updates == checkpoint.trainer.total_updates


def test_tampered_checkpoint_is_refused(cli, tmp_path) -> None:
    episodes = linear_episodes(4, 10)
    cfg = ModelConfig(kind="mlp", hidden=16, layers=1, mlp={"max_epochs": 1})
    _fit(cfg, linear_spec(), episodes).save(tmp_path / "model")
    with (tmp_path / "model" / "model.pt").open("r+b") as handle:
        handle.seek(100)
        handle.write(b"\x00\x01\x02")
    result = cli(
        "dream",
        "pendulum-diagnostics",
        "--model",
        str(tmp_path / "model"),
        "--dataset",
        str(tmp_path),
    )
    assert result.exit_code == 2
    assert "digest" in result.stderr


def test_fit_model_then_dream_through_run_uris(cli, client) -> None:
    small = [*TINY, "collect.steps=400", "model.mlp.max_epochs=3", "model.hidden=32",
             "dream.horizon=10", "dream.parallel=256"]  # fmt: skip
    collected = json.loads(cli("collect", "pendulum-diagnostics", *small, "--json").stdout)
    fitted = cli(
        "fit-model",
        "pendulum-diagnostics",
        *small,
        "--dataset",
        collected["artifacts"]["dataset"],
        "--json",
    )
    assert fitted.exit_code == 0, fitted.output
    model_uri = json.loads(fitted.stdout)["artifacts"]["model"]
    fit_run = client.get_run(json.loads(fitted.stdout)["run_id"])
    for key in (
        "model/train_loss",
        "model/val_loss",
        "model/jacobian_spectral_norm",
        "model/updates_per_s",
    ):
        assert key in fit_run.data.metrics, key

    dreamt = cli("dream", "pendulum-diagnostics", *small, "--model", model_uri,
                 "--dataset", collected["artifacts"]["dataset"], "--json")  # fmt: skip
    assert dreamt.exit_code == 0, dreamt.output
    summary = json.loads(dreamt.stdout)
    history = client.get_metric_history(summary["run_id"], "dream/open_loop_error")
    assert [m.step for m in history] == list(range(1, 11))  # one value per horizon k
    assert "imagined" in summary["artifacts"]
    assert client.list_artifacts(summary["run_id"], "plots")[0].path.endswith(".png")
    run = client.get_run(summary["run_id"])
    assert run.data.metrics["dream/transitions_per_s"] > 0
    # the summary's headline: the error one step out and at the horizon
    assert run.data.metrics["dream/open_loop_error_k1"] == history[0].value
    assert run.data.metrics["dream/open_loop_error_at_horizon"] == history[-1].value
    assert "dream/open_loop_error_k1" in dreamt.stderr


def test_fit_model_without_a_dataset_is_exit_2(cli) -> None:
    result = cli("fit-model", "pendulum-diagnostics")
    assert result.exit_code == 2
    assert "--dataset" in result.stderr


def test_pixel_rssm_dream_logs_a_gif(cli, client) -> None:
    """Two stacked frames (6 channels) in and out: the GIF shows the newest frame."""
    args = ["env.id=InvertedPendulum-v5", "env.obs=pixels", "env.frame_stack=2",
            "collect.steps=120", "model.kind=rssm",
            "model.hidden=32", "model.batch_size=4", "model.updates=3", "model.rssm.deter=32",
            "model.rssm.cnn_depth=4", "model.rssm.seq_len=6", "dream.horizon=4", "dream.context=2",
            "dream.parallel=32", "dream.start_states=4"]  # fmt: skip
    result = cli("run", "pendulum-diagnostics", *args, "--json")
    assert result.exit_code == 0, result.output
    parent = json.loads(result.stdout)["run_id"]
    experiment = client.get_run(parent).info.experiment_id
    dream_run = client.search_runs(
        [experiment], f"tags.mlflow.parentRunId = '{parent}' and tags.`mbrl.stage` = 'dream'"
    )[0]
    gifs = client.list_artifacts(dream_run.info.run_id, "videos")
    assert gifs and gifs[0].path.endswith("dream_vs_real.gif")
