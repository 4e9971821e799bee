"""Theorems 1 and 2 of Ramstedt & Pal (2019), checked exactly on an enumerable finite MDP.

One side of each equation is computed from the paper's definitions as arrays. The other side
is read off the real wrappers through their public API only: put the wrapper into a state
(reset with a forced initial state and initial action), step with each policy action while
the finite MDP's sampler is forced to each outcome, and record the next observation, the
outcome's probability (seen by the sampler) and the reward.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from rtrl.wrappers import RealTimeMDP, TurnBasedMDP

N_S, N_A = 3, 2  # |S|, |A| of the finite test MDP
C = 1  # the initial action c
Decode = Callable[[Any], tuple[int, ...]]


def one_hot_index(vector: np.ndarray) -> int:
    (index,) = np.flatnonzero(vector)  # exactly one non-zero entry ...
    assert vector[index] == 1  # ... and it is a one
    return int(index)


def outcomes(
    env: gym.Env[Any, Any], forced: Any, action: int, prepare: Callable[[], None]
) -> Iterator[tuple[float, Any, float]]:
    """Each ``(probability, observation, reward)`` of ``env.step(action)`` from ``prepare()``."""
    for outcome in range(N_S):
        prepare()
        forced.outcome, forced.calls = outcome, 0
        obs, reward, terminated, truncated, _ = env.step(action)
        assert not terminated
        assert not truncated
        if forced.calls == 0:  # nothing was drawn: one outcome with probability 1
            yield 1.0, obs, reward
            return
        assert forced.calls == 1
        yield forced.probability, obs, reward


def initial_outcomes(env: gym.Env[Any, Any], forced: Any) -> Iterator[tuple[float, Any]]:
    """Each ``(probability, observation)`` of ``env.reset()``."""
    for outcome in range(N_S):
        forced.outcome, forced.calls = outcome, 0
        obs, _ = env.reset()
        assert forced.calls == 1
        yield forced.probability, obs


# ----------------------------------------------------------------------------- Theorem 1


def rtmrp(P: np.ndarray, R: np.ndarray, mu: np.ndarray, pi: np.ndarray) -> tuple[np.ndarray, ...]:
    """RTMRP(E, π) of Def. 3 over x = (s, a) (index ``s * N_A + a``): κ, r̄, initial μ̄."""
    kappa = np.einsum("sat,sab->satb", P, pi)  # κ((s', a') | (s, a)) = P(s'|s,a) π(a'|s,a)
    initial = np.einsum("s,a->sa", mu, np.eye(N_A)[C])  # μ(s) δ(a - c)
    return kappa.reshape(N_S * N_A, N_S * N_A), R.reshape(-1), initial.reshape(-1)


def rtmdp_decoder(env: RealTimeMDP[Any, Any], form: str) -> Decode:
    if form == "dict":
        return lambda obs: (int(obs["observation"]), int(obs["action"]))
    layout = env.observation_layout
    return lambda obs: (one_hot_index(obs[layout.state]), one_hot_index(obs[layout.action]))


def put(env: gym.Env[Any, Any], s: int, decode: Decode, expected: tuple[int, ...]) -> None:
    obs, _ = env.reset(options={"state": s})
    assert decode(obs) == expected


def tbmrp_of_rtmdp(
    make: Callable[[int], Any], pi: np.ndarray, forced: Any
) -> tuple[np.ndarray, ...]:
    """TBMRP(RTMDP(E), π) (Def. 2) read off ``make(a) = RealTimeMDP(E, initial_action=a)``."""
    n_x = N_S * N_A
    kappa, reward, initial = np.zeros((n_x, n_x)), np.zeros(n_x), np.zeros(n_x)
    env = make(C)
    decode = rtmdp_decoder(env, env.form)
    for p, obs in initial_outcomes(env, forced):
        s, a = decode(obs)
        initial[s * N_A + a] += p
    for s in range(N_S):
        for a in range(N_A):  # the augmented state x = (s, a)
            env = make(a)
            prepare = partial(put, env, s, decode, (s, a))
            for a_hat in range(N_A):  # the policy's action â ~ π(· | x)
                for p, obs, r in outcomes(env, forced, a_hat, prepare):
                    s_next, a_next = decode(obs)
                    kappa[s * N_A + a, s_next * N_A + a_next] += pi[s, a, a_hat] * p
                    reward[s * N_A + a] += pi[s, a, a_hat] * p * r
    return kappa, reward, initial


@pytest.mark.parametrize("form", ["flat", "dict"])
def test_theorem1_rtmrp_equals_tbmrp_of_rtmdp(
    make_finite_mdp: Any, forced_outcome: Any, form: str
) -> None:
    P, R, mu = make_finite_mdp.random_arrays(seed=0, n_states=N_S, n_actions=N_A)
    pi = np.random.default_rng(1).dirichlet(np.ones(N_A), size=(N_S, N_A))  # π(â | s, a)
    forced = forced_outcome()

    def make(a: int) -> RealTimeMDP[Any, Any]:
        env = make_finite_mdp(P, R, mu, sampler=forced)
        return RealTimeMDP(env, initial_action=a, observation=form)

    kappa, reward, initial = rtmrp(P, R, mu, pi)
    driven_kappa, driven_reward, driven_initial = tbmrp_of_rtmdp(make, pi, forced)
    np.testing.assert_allclose(driven_kappa, kappa, rtol=0, atol=1e-12)
    np.testing.assert_allclose(driven_reward, reward, rtol=0, atol=1e-12)
    np.testing.assert_allclose(driven_initial, initial, rtol=0, atol=1e-12)
    np.testing.assert_allclose(kappa.sum(axis=1), 1.0)


def pendulum_policy(seed: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A seeded stochastic policy π(â | s, a), always inside [-2, 2]."""
    rng = np.random.default_rng(seed)
    return lambda s, a: np.array([2 * np.tanh(0.5 * s[2] - 0.3 * a[0] + rng.normal())], np.float32)


def test_theorem1_real_time_loop_equals_turn_based_rtmdp_on_pendulum() -> None:
    steps, c = 200, np.zeros(1, np.float32)  # 200 steps: through Pendulum's truncation
    env, policy = gym.make("Pendulum-v1"), pendulum_policy(3)
    s, _ = env.reset(seed=7)
    a, real_time = c, []
    for _ in range(steps):  # Def. 3: agent and environment step in unison
        a_next = policy(s, a)  # the agent computes â_t from (s_t, a_t) while ...
        s_next, r, terminated, truncated, _ = env.step(a)  # ... the world applies a_t
        real_time.append((s, a, float(r), terminated, truncated))
        s, a = s_next, a_next

    rt, policy = RealTimeMDP(gym.make("Pendulum-v1")), pendulum_policy(3)
    layout, turn_based = rt.observation_layout, []
    x, _ = rt.reset(seed=7)
    for _ in range(steps):  # turn-based interaction with RTMDP(E)
        s, a = x[layout.state], x[layout.action]
        x, r, terminated, truncated, _ = rt.step(policy(s, a))
        turn_based.append((s, a, r, terminated, truncated))

    assert real_time[-1][4]
    assert turn_based[-1][4]
    for (s1, a1, *rest1), (s2, a2, *rest2) in zip(real_time, turn_based, strict=True):
        np.testing.assert_array_equal(s1, s2)
        np.testing.assert_array_equal(a1, a2)
        assert rest1 == rest2


# ----------------------------------------------------------------------------- Theorem 2


def z_index(s: int, b: int, a: int) -> int:
    return (s * 2 + b) * N_A + a


def psi(P: np.ndarray, R: np.ndarray, pi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """σ and ρ̄ of Ψ = RTMRP(TBMDP(E), π̄) from the paper's proof of Theorem 2, eqs. (3)-(4)."""
    sigma, rho = np.zeros((N_S * 2 * N_A,) * 2), np.zeros(N_S * 2 * N_A)
    for s in range(N_S):
        for a in range(N_A):
            rho[z_index(s, 1, a)] = R[s, a]
            for a_next in range(N_A):
                sigma[z_index(s, 0, a), z_index(s, 1, a_next)] = pi[s, a_next]
                for s_next in range(N_S):
                    sigma[z_index(s, 1, a), z_index(s_next, 0, a_next)] = (
                        P[s, a, s_next] * pi[s, a_next]
                    )
    return sigma, rho


def rt_tbmdp_decoder(env: RealTimeMDP[Any, Any], form: str) -> Decode:
    if form == "dict":
        # TBMDP's dict is a Dict state, so RTMDP merges its keys: one level, not nested
        return lambda o: (int(o["observation"]), int(o["turn"]), int(o["action"]))
    layout = env.observation_layout

    def decode(obs: np.ndarray) -> tuple[int, ...]:
        state = obs[layout.state]
        assert state[N_S] in (0.0, 1.0)
        return one_hot_index(state[:N_S]), int(state[N_S]), one_hot_index(obs[layout.action])

    return decode


def put_turn(env: gym.Env[Any, Any], s: int, b: int, a: int, decode: Decode) -> None:
    """Put ``RealTimeMDP(TurnBasedMDP(E), initial_action=c')`` into ``z = (s, b, a)``."""
    obs, _ = env.reset(options={"state": s})  # (s, 0, c')
    if b == 1:
        obs, reward, *_ = env.step(a)  # b = 0: s held, the chosen a is stored
        assert reward == 0.0
    assert decode(obs) == (s, b, a)


def drive_rt_tbmdp(
    make: Callable[[int], Any], pi: np.ndarray, forced: Any
) -> tuple[np.ndarray, ...]:
    """σ, ρ̄ and ν of RTMRP(TBMDP(E), π̄) read off ``RealTimeMDP(TurnBasedMDP(E))`` (Thm. 1)."""
    n_z = N_S * 2 * N_A
    sigma, rho, nu = np.zeros((n_z, n_z)), np.zeros(n_z), np.zeros(n_z)
    env = make(C)
    decode = rt_tbmdp_decoder(env, env.form)
    for p, obs in initial_outcomes(env, forced):
        nu[z_index(*decode(obs))] += p
    for s in range(N_S):
        for b in (0, 1):
            for a in range(N_A):
                env = make(a if b == 0 else C)
                prepare = partial(put_turn, env, s, b, a, decode)
                for a_hat in range(N_A):  # π̄(â | s, b, a) = π(â | s)
                    for p, obs, r in outcomes(env, forced, a_hat, prepare):
                        sigma[z_index(s, b, a), z_index(*decode(obs))] += pi[s, a_hat] * p
                        rho[z_index(s, b, a)] += pi[s, a_hat] * p * r
    return sigma, rho, nu


@pytest.mark.parametrize("form", ["flat", "dict"])
def test_theorem2_tbmrp_is_contained_in_rtmrp_of_tbmdp(
    make_finite_mdp: Any, forced_outcome: Any, form: str
) -> None:
    P, R, mu = make_finite_mdp.random_arrays(seed=2, n_states=N_S, n_actions=N_A)
    pi = np.random.default_rng(3).dirichlet(np.ones(N_A), size=N_S)  # π(a | s)
    forced = forced_outcome()

    def make(a: int) -> RealTimeMDP[Any, Any]:
        tbmdp = TurnBasedMDP(make_finite_mdp(P, R, mu, sampler=forced), observation=form)
        return RealTimeMDP(tbmdp, initial_action=a, observation=form)

    sigma, rho, nu = drive_rt_tbmdp(make, pi, forced)
    expected_sigma, expected_rho = psi(P, R, pi)  # Ψ itself, as in the proof
    np.testing.assert_allclose(sigma, expected_sigma, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rho, expected_rho, rtol=0, atol=1e-12)

    # 2-step sub-MRP on the b = 0 states (Def. of sub-MRP): κ̃ = σ², r̃ = v²_Ψ = ρ̄ + σ ρ̄
    shape = (N_S, 2, N_A)
    sigma2 = (sigma @ sigma).reshape(shape + shape)[:, 0, :]  # (s, a, s', b', a')
    v2 = (rho + sigma @ rho).reshape(shape)[:, 0, :]  # (s, a)
    assert np.all(sigma2[:, :, :, 1, :] == 0)  # from b = 0, two steps land on b = 0 again
    # reduce by f(s, b, a) = s; it must hold for every z in f⁻¹(s) with b = 0, i.e. every a
    reduced_kernel = sigma2.sum(axis=(3, 4))  # (s, a, s')
    reduced_initial = nu.reshape(shape).sum(axis=(1, 2))

    # TBMRP(E, π): P_π(s'|s) = Σ_a π(a|s) P(s'|s,a), r_π(s) = Σ_a π(a|s) r(s,a), μ
    p_pi, r_pi = np.einsum("sa,sat->st", pi, P), np.sum(pi * R, axis=1)
    for a in range(N_A):
        np.testing.assert_allclose(reduced_kernel[:, a, :], p_pi, rtol=0, atol=1e-12)
        np.testing.assert_allclose(v2[:, a], r_pi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(reduced_initial, mu, rtol=0, atol=1e-12)
    assert nu.reshape(shape)[:, 1, :].sum() == 0
    assert nu.reshape(shape)[:, 0, 1 - C].sum() == 0
