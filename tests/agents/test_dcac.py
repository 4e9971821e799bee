"""DCAC: one-step DCAC is RTAC update for update; a hand-computed 3-step target with mixed
delays; the cut in the policy loss; gradient routing; layout checks; a real delayed env.

Hyperparameters are read from the config, which moves all of them away from their defaults
(``agent_testlib.REFERENCE``).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rtrl.agents import DCAC, RTAC, DCACConfig
from rtrl.agents import dcac as dcac_module
from rtrl.agents.rtac import optimise
from rtrl.agents.rtac_networks import MergedActorCritic, SeparateActorCritic
from rtrl.agents.weights import one_tick
from rtrl.buffers import ReplayBuffer, Window
from rtrl.buffers.windows import sample_batch
from rtrl.envs import EnvConfig, make_env
from rtrl.wrappers import ActionDelay, RandomDelayLayout, RandomDelayMDP
from rtrl.wrappers.layout import ObservationLayout
from tests.agents.agent_testlib import (
    ACTION_DIM,
    REFERENCE,
    STATE_DIM,
    action_space,
    make_batch,
    obs_space,
    outside_noise,
    perturb_,
    rtmdp_layout,
    set_popart,
)
from tests.agents.test_equivalence import to_dtype
from tests.agents.test_rtac import (
    MERGED_ROUTES,
    SEPARATE_ROUTES,
    _mass,
    _merged_groups,
    _separate_groups,
)

#: K = 1 + 1 + 1 = 3 actions; observation 3 + 3·2 + 2 + 2 + 2 = 15 wide.
DELAYS = RandomDelayLayout.from_dims("flat", STATE_DIM, ACTION_DIM, 1, 1)


def dcac_config(**overrides: object) -> DCACConfig:
    return DCACConfig(**{**REFERENCE, "beta": 0.35, **overrides})  # type: ignore[arg-type]


def make_dcac(layout: ObservationLayout | RandomDelayLayout = DELAYS, **overrides: object) -> DCAC:
    return DCAC(dcac_config(**overrides), obs_space(layout.size), action_space(), layout, seed=2)


def with_codes(x: torch.Tensor, alpha: int, beta: int) -> None:
    """Write the one-hot delay codes of ``DELAYS`` into observation ``x`` (κ = 0)."""
    x[DELAYS.delays] = 0.0
    x[DELAYS.alpha.start + alpha] = 1.0
    x[DELAYS.kappa.start] = 1.0
    x[DELAYS.beta.start + beta - 1] = 1.0


#: Per row: (α, β) of x_{t+2} and x_{t+3}, window length, how it ends, and the expected n.
ROWS = [
    ((0, 2), (1, 2), 3, None, 2),  # no cut: 2 > 1, 3 > 2
    ((0, 1), (1, 2), 3, None, 0),  # cut at i = 1: α + β = 1 ≤ 1
    ((1, 1), (0, 2), 3, None, 1),  # cut at i = 2: 2 ≤ 2
    ((1, 2), (1, 2), 2, "terminated", 1),  # the episode ends after 2 transitions
    ((0, 1), (0, 1), 1, "truncated", 0),  # a time limit after 1 (the delays would cut at 0)
]


def mixed_window(dtype: torch.dtype = torch.float64) -> Window:
    """``len(ROWS)`` 3-step windows with the delays and ends of :data:`ROWS`."""
    g = torch.Generator().manual_seed(11)
    batch, steps = len(ROWS), DELAYS.num_actions
    obs = torch.randn(batch, steps + 1, DELAYS.size, generator=g, dtype=dtype)
    reward = 3.0 * torch.randn(batch, steps, generator=g, dtype=dtype)
    terminated, truncated = torch.zeros(batch, steps, dtype=dtype), torch.zeros_like(reward)
    for row, (second, third, length, end, _) in enumerate(ROWS):
        for j in range(steps + 1):
            with_codes(obs[row, j], 1, 1)
        with_codes(obs[row, 2], *second)
        with_codes(obs[row, 3], *third)
        for j in range(length + 1, steps + 1):  # past the cut: copies of the last observation
            obs[row, j] = obs[row, length]
        reward[row, length:] = 0.0
        if end is not None:
            (terminated if end == "terminated" else truncated)[row, length - 1] = 1.0
    length = torch.tensor([row[2] for row in ROWS])
    return Window(obs, reward, terminated, truncated, length)


def float64_agent(separate: bool) -> DCAC:
    agent = make_dcac(separate=separate)
    to_dtype(agent, torch.float64)
    perturb_(agent.model_target)  # the target networks differ from the online ones
    set_popart(agent.popart, 2.0, 3.0, updates=20)
    set_popart(agent.popart_target, -1.0, 0.5, updates=20)
    return agent


def reference_target(
    agent: DCAC, window: Window, noise: torch.Tensor, steps: int = DELAYS.num_actions
) -> list[float]:
    """The target of the module docstring, one row and one step at a time, for windows of
    ``steps`` transitions (the observation holds ``DELAYS.num_actions`` actions)."""
    cfg, width = agent.config, ACTION_DIM
    assert isinstance(window.obs, torch.Tensor)
    targets = []
    for row in range(window.obs.shape[0]):
        obs = window.obs[row]
        n = steps - 1  # the cut: the first i >= 1 with α + β of x_{t+i+1} <= i
        for i in range(1, steps):
            codes = obs[i + 1]
            alpha = int(codes[DELAYS.alpha].argmax())
            beta = int(codes[DELAYS.beta].argmax()) + 1
            if alpha + beta <= i:
                n = i - 1
                break
        n = min(n, int(window.length[row]) - 1)
        resampled: list[torch.Tensor] = []
        y = 0.0
        for i in range(steps):
            x = obs[i].clone()
            for k, action in enumerate(resampled):  # the i newest blocks, oldest first
                block = DELAYS.num_actions - i + k
                x[
                    DELAYS.action.start + block * width : DELAYS.action.start + (block + 1) * width
                ] = action
            pi = agent.model.act_policy(x[None])
            action, log_prob = pi.reparameterize(noise[i, row][None])
            resampled.append(action[0])
            if i <= n:
                reward = cfg.reward_scale * float(window.reward[row, i])
                y += cfg.gamma**i * (reward - cfg.entropy_scale * float(log_prob[0]))
        x = obs[n + 1].clone()
        for k in range(n + 1):
            block = DELAYS.num_actions - (n + 1) + k
            x[DELAYS.action.start + block * width : DELAYS.action.start + (block + 1) * width] = (
                resampled[k]
            )
        v = agent.popart_target.unnormalize(agent.model_target.value_at(x[None]).amin(0))
        alive = 1.0 - float(window.terminated[row, n])
        targets.append(y + cfg.gamma ** (n + 1) * alive * float(v[0]))
    return targets


@pytest.mark.parametrize("separate", [False, True], ids=["merged", "separate"])
def test_three_step_target_with_mixed_delays_matches_a_hand_computation(separate: bool) -> None:
    agent = float64_agent(separate)
    window = mixed_window()
    noise = torch.stack(outside_noise(torch.Size((len(ROWS), ACTION_DIM)), 3)).double()
    assert agent.backup_steps(window).tolist() == [row[4] for row in ROWS]
    with torch.no_grad():
        expected = reference_target(agent, window, noise)
    y = agent.value_target(window, noise)
    np.testing.assert_allclose(y.numpy(), expected, rtol=1e-12, atol=1e-12)


def shortened(window: Window, steps: int) -> Window:
    """``window``'s first ``steps`` transitions."""
    assert isinstance(window.obs, torch.Tensor)
    return Window(
        window.obs[:, : steps + 1],
        window.reward[:, :steps],
        window.terminated[:, :steps],
        window.truncated[:, :steps],
        window.length.clamp(max=steps),
    )


@pytest.mark.parametrize("steps", [1, 2])
def test_a_shorter_window_cuts_every_backup_there(steps: int) -> None:
    """``window = 1``: RTAC's one-step target on the 3-action observation (only the newest
    block is resampled); ``window = 2``: at most two rewards, the delays' cuts kept."""
    agent = make_dcac(window=steps)
    to_dtype(agent, torch.float64)
    perturb_(agent.model_target)
    set_popart(agent.popart_target, -1.0, 0.5, updates=20)
    assert (agent.steps, agent.num_actions) == (steps, 3)
    window = shortened(mixed_window(), steps)
    noise = torch.stack(outside_noise(torch.Size((len(ROWS), ACTION_DIM)), steps)).double()
    cuts = [min(row[4], row[2] - 1, steps - 1) for row in ROWS]
    assert agent.backup_steps(window).tolist() == cuts
    with torch.no_grad():
        expected = reference_target(agent, window, noise, steps)
    y = agent.value_target(window, noise)
    np.testing.assert_allclose(y.numpy(), expected, rtol=1e-12, atol=1e-12)
    if steps == 1:  # by hand: r − log π(ã_0|x_0) + γ(1 − d)·v̄(x_1 with ã_0 as its newest)
        x0, x1 = window.obs[:, 0], window.obs[:, 1].clone()  # type: ignore[index]
        with torch.no_grad():
            action, log_prob = agent.model.act_policy(x0).reparameterize(noise[0])
            x1[:, DELAYS.action.stop - ACTION_DIM : DELAYS.action.stop] = action
            v = agent.popart_target.unnormalize(agent.model_target.value_at(x1).amin(0))
        cfg = agent.config
        by_hand = (
            cfg.reward_scale * window.reward[:, 0]
            - cfg.entropy_scale * log_prob
            + cfg.gamma * (1 - window.terminated[:, 0]) * v
        )
        np.testing.assert_allclose(y.numpy(), by_hand.numpy(), rtol=1e-12, atol=1e-12)


def test_resampling_stops_at_the_batch_s_longest_backup(monkeypatch: pytest.MonkeyPatch) -> None:
    """Rows cut at 0 and 1 of a 3-step window: two policy passes, not three, for the
    target; the values and the policy loss's gradient are those of the full resampling."""
    agent = float64_agent(separate=False)
    full = mixed_window()
    rows = torch.tensor([1, 2])  # n = 0 and n = 1
    assert isinstance(full.obs, torch.Tensor)
    window = Window(*(field[rows] for field in full[:5]))
    noise = torch.stack(outside_noise(torch.Size((2, ACTION_DIM)), 3)).double()
    passes = 0
    act_policy = agent.model.act_policy

    def counted(x: torch.Tensor) -> object:
        nonlocal passes
        passes += 1
        return act_policy(x)

    agent.model.act_policy = counted  # type: ignore[method-assign]
    y = agent.value_target(window, noise)
    assert passes == 2
    agent.model.act_policy = act_policy  # type: ignore[method-assign]
    with torch.no_grad():
        np.testing.assert_allclose(y.numpy(), reference_target(agent, window, noise), rtol=1e-12)
    params = list(agent.model.parameters())

    def policy_loss_and_gradients() -> tuple[float, list[torch.Tensor]]:
        loss = agent.losses(window, y, noise).policy
        grads = torch.autograd.grad(loss, params, allow_unused=True)
        return float(loss), [
            torch.zeros_like(p) if g is None else g for p, g in zip(params, grads, strict=True)
        ]

    truncated, truncated_grads = policy_loss_and_gradients()
    monkeypatch.setattr(dcac_module, "depth", lambda n: 3)  # resample all K
    whole, whole_grads = policy_loss_and_gradients()
    np.testing.assert_allclose(truncated, whole, rtol=1e-12)
    assert any(float(g.abs().sum()) > 0 for g in whole_grads)
    for a, b in zip(truncated_grads, whole_grads, strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-10, atol=1e-14)


def test_refuses_a_window_longer_than_the_actions_or_negative() -> None:
    with pytest.raises(ValueError, match="longer than the observation's 3 actions"):
        make_dcac(window=4)
    with pytest.raises(ValueError, match="window=-1"):
        dcac_config(window=-1)


def test_the_policy_loss_reaches_each_resampled_action_up_to_its_cut() -> None:
    """``ã_j`` reaches row ``r``'s policy term iff ``j ≤ n_r`` (through its log-prob, the
    bootstrap state and the later actions it feeds)."""
    agent = float64_agent(separate=False)
    window = mixed_window()
    noise = torch.stack(outside_noise(torch.Size((len(ROWS), ACTION_DIM)), 3)).double()
    noise.requires_grad_(True)
    y = agent.value_target(window, noise.detach())
    agent.losses(window, y, noise).policy.backward()
    assert noise.grad is not None
    reached = noise.grad.abs().sum(-1) > 0  # (K, B)
    expected = torch.tensor([[j <= row[4] for row in ROWS] for j in range(3)])
    assert torch.equal(reached, expected)


LAYOUTS = {"rtmdp": rtmdp_layout(), "delays0": RandomDelayLayout.from_dims("flat", 3, 2, 0, 0)}


@pytest.mark.parametrize("separate", [False, True], ids=["merged", "separate"])
@pytest.mark.parametrize("layout", LAYOUTS.values(), ids=list(LAYOUTS))
def test_one_step_dcac_is_rtac_update_for_update(
    separate: bool, layout: ObservationLayout | RandomDelayLayout
) -> None:
    """K = 1 (the RTMDP): same parameters, batches and noise give the same updates (float64)."""
    config = dcac_config(hidden_sizes=(16, 16), separate=separate)
    space = obs_space(layout.size)
    rtac = RTAC(config, space, action_space(), layout, seed=3)  # type: ignore[arg-type]
    dcac = DCAC(config, space, action_space(), layout, seed=3)
    for agent in (rtac, dcac):
        to_dtype(agent, torch.float64)
    for i in range(30):  # past Pop-Art's first rescales (it starts after 8 updates)
        batch = make_batch(size=16, obs_dim=layout.size, seed=i).map(lambda t: t.double())
        expected, got = rtac.update(batch), dcac.update(Window.from_batch(batch))
        for key, value in expected.items():
            torch.testing.assert_close(got[key], value, rtol=1e-10, atol=1e-10, msg=key)
        assert float(got["train/backup_steps"]) == 1.0
    for ours, theirs in ((dcac.model, rtac.model), (dcac.model_target, rtac.model_target)):
        for (name, p), q in zip(ours.named_parameters(), theirs.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=1e-10, atol=1e-12, msg=name)
    for name in ("mean", "std"):
        for ours, theirs in ((dcac.popart, rtac.popart), (dcac.popart_target, rtac.popart_target)):
            torch.testing.assert_close(
                getattr(ours, name), getattr(theirs, name), rtol=1e-12, atol=0
            )


@pytest.mark.parametrize("separate", [False, True], ids=["merged", "separate"])
@pytest.mark.parametrize("term", ["policy", "value"])
def test_gradient_routing(separate: bool, term: str) -> None:
    agent = float64_agent(separate)
    model = agent.model
    if isinstance(model, SeparateActorCritic):
        groups = _separate_groups(model)
    else:
        assert isinstance(model, MergedActorCritic)
        groups = _merged_groups(model)
    routes = SEPARATE_ROUTES if separate else MERGED_ROUTES
    window = mixed_window()
    noise = torch.stack(outside_noise(torch.Size((len(ROWS), ACTION_DIM)), 3)).double()
    getattr(agent.losses(window, agent.value_target(window, noise), noise), term).backward()
    for name, group in groups.items():
        masses = _mass(group)
        if name in routes[term]:
            assert min(masses) > 0, f"{term} loss does not reach all of {name}"
        else:
            assert max(masses) == 0.0, f"{term} loss leaked into {name}"
    assert all(p.grad is None for p in agent.model_target.parameters())


def separate_steps(agent: DCAC, window: Window) -> dict[str, torch.Tensor]:
    """One update as steps 1–6 read, the target resampling its own actions (through the
    acting path) and the losses theirs: what :meth:`DCAC.update` must equal."""
    shape = torch.Size((window.reward.shape[0], ACTION_DIM))
    noise = torch.stack(agent.draw_noise(agent.steps, shape))
    y = agent.value_target(window, noise)
    agent.popart.update_(one_tick(y, window.weight), agent.model.value_layers())
    loss = agent.losses(window, y, noise)
    return {**optimise(agent, loss), "train/backup_steps": loss.backup_steps}


@pytest.mark.parametrize("separate", [False, True], ids=["merged", "separate"])
def test_an_update_shares_one_resampling_between_target_and_losses(separate: bool) -> None:
    """:meth:`DCAC.update` draws the chain once for both: on 3-step windows with mixed
    delays and ends, its updates equal those of a target and losses that resample apart."""
    shared, apart = float64_agent(separate), float64_agent(separate)
    window = mixed_window()
    for _ in range(12):  # past Pop-Art's first rescales (after 8 updates)
        got, expected = shared.update(window), separate_steps(apart, window)
        for key, value in expected.items():
            torch.testing.assert_close(got[key], value, rtol=1e-10, atol=1e-12, msg=key)
    assert float(got["train/backup_steps"]) == pytest.approx(np.mean([r[4] + 1 for r in ROWS]))
    for ours, theirs in ((shared.model, apart.model), (shared.model_target, apart.model_target)):
        for (name, p), q in zip(ours.named_parameters(), theirs.parameters(), strict=True):
            torch.testing.assert_close(p, q, rtol=1e-10, atol=1e-12, msg=name)


def test_losses_are_pure() -> None:
    agent = float64_agent(separate=False)
    window = mixed_window()
    noise = torch.stack(outside_noise(torch.Size((len(ROWS), ACTION_DIM)), 3)).double()
    y = agent.value_target(window, noise)
    first, second = agent.losses(window, y, noise), agent.losses(window, y, noise)
    for a, b in zip(first, second, strict=True):
        assert torch.equal(a, b)


def test_refuses_observations_without_the_actions_sent() -> None:
    with pytest.raises(ValueError, match="RandomDelayMDP"):
        DCAC(dcac_config(), obs_space(), action_space(), None)
    wrong = RandomDelayLayout.from_dims("flat", 4, 2, 1, 1)
    with pytest.raises(ValueError, match="does not match"):
        DCAC(dcac_config(), obs_space(DELAYS.size), action_space(), wrong)


@pytest.mark.parametrize(
    "wrap",
    [
        lambda env: RandomDelayMDP(env, observation_delay=1, action_transfer=1),
        lambda env: ActionDelay(env, 3),
    ],
    ids=["random-delay", "action-delay"],
)
def test_trains_on_windows_of_a_wrapped_env(wrap) -> None:  # type: ignore[no-untyped-def]
    """``make_env`` without RTMDP, then the delay wrapper: windows from a real buffer train."""
    env = wrap(make_env(EnvConfig(id="Pendulum-v1", real_time=False)))
    agent = DCAC.from_env(dcac_config(hidden_sizes=(16, 16)), env)
    assert agent.steps == 3
    buffer = ReplayBuffer(env.observation_space, env.action_space, capacity=500, seed=0)
    obs, _ = env.reset(seed=0)
    for t in range(250):
        action = agent.act(obs)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, reward, next_obs, terminated, truncated or t % 100 == 99)
        obs = next_obs if t % 100 != 99 else env.reset()[0]
    for _ in range(3):
        window = sample_batch(agent, buffer, 32)
        assert isinstance(window, Window)
        assert window.steps == 3
        metrics = agent.update(window)
    assert all(bool(torch.isfinite(value)) for value in metrics.values())
    assert set(metrics) == set(DCAC.metric_keys)
    assert 1.0 <= float(metrics["train/backup_steps"]) <= 3.0


def test_windows_that_start_on_an_off_tick_row_weigh_nothing() -> None:
    """A clock's window of weight 0 (it starts on a step of 0 or 2+ world ticks) changes no
    loss term: they equal those of the windows without it, exactly; Pop-Art sees only the
    others' targets."""
    agent = float64_agent(separate=False)
    window = mixed_window()
    noise = torch.stack(outside_noise(torch.Size((len(ROWS), ACTION_DIM)), 3)).double()
    y = agent.value_target(window, noise)
    weight = torch.tensor([1.0, 0.0, 1.0, 0.0, 1.0], dtype=torch.float64)
    kept = torch.tensor([0, 2, 4])
    weighted = agent.losses(window._replace(weight=weight), y, noise)
    alone = agent.losses(Window(*(t[kept] for t in window[:5])), y[kept], noise[:, kept])
    for name in ("value", "policy", "total"):
        torch.testing.assert_close(getattr(weighted, name), getattr(alone, name))
    unweighted = agent.losses(window, y, noise)
    assert not torch.allclose(unweighted.value, alone.value)
    one, other, single = make_dcac(), make_dcac(), mixed_window(torch.float32)
    one.update(single._replace(weight=weight.float()))
    other.update(single)
    assert float(one.popart.mean) != pytest.approx(float(other.popart.mean))
