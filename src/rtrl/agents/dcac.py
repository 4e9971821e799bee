"""Delay-Correcting Actor-Critic (Bouteiller et al., ICLR 2021, §4; docs/delays.md, "DCAC").

DCAC is RTAC (:mod:`rtrl.agents.rtac`: the same networks, Pop-Art order and total loss) on
an observation that holds the last ``K`` actions sent, oldest first (``RandomDelayMDP``,
or ``ActionDelay(K)``, or ``RealTimeMDP`` for ``K = 1``), trained on windows of ``K``
consecutive transitions ``x_t … x_{t+K}`` (:func:`rtrl.buffers.sample_windows`). Those
actions are known dynamics: the value target re-plays the window with the current policy.
:meth:`DCAC.update` draws steps 1–2 once (:meth:`DCAC.chain`, with graph), reads them
detached for steps 3–4, then runs :meth:`DCAC.losses` (steps 5–6) on the same chain, a pure
function of the parameters, the window, ``y`` and the noise. ``K`` below is the window's length: the
observation's action count unless ``DCACConfig.window`` shortens it (``window = 1`` is RTAC's
one-step update on the delayed observation, the DCAC paper's RTAC baseline):

1. resample the actions along the window: ``ã_i ~ π(·|x̃_i)`` by reparameterisation, with
   ``x̃_0 = x_t`` and ``x̃_i`` = ``x_{t+i}`` whose ``i`` newest action blocks become
   ``ã_0 … ã_{i−1}`` (oldest first) (:meth:`DCAC.resample`);
2. cut the backup (paper §4, rlrd's ``nstep_len``): ``n`` is ``i − 1`` for the first
   ``i ≥ 1`` with ``α_{t+i+1} + β_{t+i+1} ≤ i`` (the state received in ``x_{t+i+1}`` was
   produced by an action sent at ``t`` or later: a resampled one), ``K − 1`` if none, and
   at most ``length − 1`` (the window's episode ended or its data stop)
   (:meth:`DCAC.backup_steps`); without delay codes (``ActionDelay``) only the window cuts;
3. ``y = Σ_{j≤n} γ^j (reward_scale·r_{t+j} − entropy_scale·log π(ã_j|x̃_j))
   + γ^{n+1}(1 − terminated_{t+n})·min_i v̄_i(x̃_{n+1})`` with the *target* networks
   un-normalised by the *target* statistics (:meth:`DCAC.value_target`, no gradient);
4. Pop-Art statistics update with ``y`` and output-preserving rescale (in place);
5. value loss ``Σ_i MSE(v_i(x_t), normalize(y))``;
6. policy loss ``E[Σ_{j≤n} γ^j entropy_scale·log π(ã_j|x̃_j) − γ^{n+1}(1 − terminated_{t+n})
   ·min_i v_i(x̃_{n+1})]`` through the *online* networks with their parameters frozen, so
   the gradient flows through the resampled actions (and along the chain ``ã_0 → x̃_1 →
   ã_1 …``), ``v`` un-normalised, then ``(L − μ)/σ``;

and the total ``β·policy + (1 − β)·value`` is minimised by one Adam step, the whole target
model Polyak-averaged. With ``K = 1``, ``n = 0`` and these are RTAC's steps exactly (tested
update for update).

Departures from rlrd's ``rlrd/dcac.py``, each on purpose: (a) its backward accumulation
does not reset the running sum where a row's backup starts, so a row cut shorter than the
batch's longest also gets ``γ·(reward_scale·r_{n+1} − entropy_scale·log π_{n+1})``; here
each row sums up to its own cut; (b) it masks the bootstrap with the window's last
``done`` even when the cut is earlier; here the flag of the transition at the cut;
(c) Pop-Art and the RTAC loss weighting as in rtrl's RTAC; (d) windows are cut at episode
ends instead of dropped (:mod:`rtrl.buffers.windows`). On a clock (``rtrl train --clock``
with delays) windows are also cut before an off-tick row and weigh nothing when they start
on one (``Window.weight``); the late-row column (``chosen``) is not read: the action sent is
resampled anyway, and a late step is an action delay in the measured ``κ, β``
(:mod:`rtrl.realtime.delays`), which the backup's cut reads.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import gymnasium as gym
import torch
from torch import nn

from rtrl.agents.common import OffPolicyAgent, autocast, flat, make_adam, seeded_init
from rtrl.agents.rtac import RTAC, RTACConfig, optimise
from rtrl.agents.rtac_networks import RTACNetworks, build_networks
from rtrl.agents.weights import mse_sum, one_tick, weighted_mean
from rtrl.buffers.batch import Observation
from rtrl.buffers.replay import ReplayBuffer
from rtrl.buffers.windows import Window, sample_windows
from rtrl.nn import TanhGaussian, target_copy
from rtrl.nn.conv import PixelInput
from rtrl.wrappers.delay_layout import RandomDelayLayout
from rtrl.wrappers.layout import ObservationLayout

_WRAP_HINT = (
    "wrap the env as rtrl.wrappers.RandomDelayMDP(env, observation_delay, action_transfer) "
    "(flat form, the default), or as RealTimeMDP(env) for the one-step case"
)

Layout = ObservationLayout | RandomDelayLayout


@dataclasses.dataclass(frozen=True)
class DCACConfig(RTACConfig):
    """DCAC hyperparameters: RTAC's (the paper runs DCAC with the same values) and the
    window."""

    window: int = 0
    """Transitions per training window, the longest backup: 0 (default) the observation's
    K actions (DCAC); 1 RTAC's one-step target on the same observation (the DCAC paper's
    RTAC baseline); any 1 <= n <= K cuts every backup at n steps."""

    def __post_init__(self) -> None:
        super().__post_init__()
        window = self.window
        if isinstance(window, bool) or not isinstance(window, int) or window < 0:
            raise ValueError(
                f"invalid DCACConfig: window={window!r} (must be an integer >= 0; 0: K)"
            )


class DCACLoss(NamedTuple):
    """Named loss terms of one DCAC update (0-d, with graph)."""

    value: torch.Tensor
    policy: torch.Tensor
    total: torch.Tensor
    """``β·policy + (1 − β)·value``."""
    log_prob: torch.Tensor
    """``(B,)`` detached ``log π(ã_0|x_t)``."""
    backup_steps: torch.Tensor
    """0-d detached mean of ``n + 1``, the rewards each target sums."""


class Chain(NamedTuple):
    """Steps (1)–(2) of one update, shared by its target and its policy loss."""

    features: Any
    """The online trunk's output at ``x_t`` (:meth:`RTACNetworks.features`)."""
    n: torch.Tensor
    """``(B,)`` int64: each row's backup cut (:meth:`DCAC.backup_steps`)."""
    actions: torch.Tensor
    """``(B, d, A)`` ``ã_0 … ã_{d−1}``, ``d = max n + 1``, with graph."""
    log_prob: torch.Tensor
    """``(B, d)`` their log-probabilities, with graph."""


def depth(n: torch.Tensor) -> int:
    """``max n + 1``: the actions a batch with backups ``n`` needs resampled (one host sync)."""
    return int(n.max()) + 1


def check_delay_layout(
    layout: Layout | None, obs_dim: int, action_dim: int, pixels: PixelInput | None
) -> Layout:
    """The layout if it is a flat observation with ``K`` action blocks of ``action_dim``
    (``RandomDelayMDP``, ``ActionDelay``, ``RealTimeMDP``) of width ``obs_dim``; else
    ``ValueError`` saying how to wrap the env."""
    if pixels is not None:
        raise ValueError(f"DCAC takes flat observations, not images: {_WRAP_HINT}")
    if layout is None:
        raise ValueError(f"DCAC needs an observation that holds the actions sent: {_WRAP_HINT}")
    if layout.form != "flat":
        raise ValueError(f"DCAC needs the flat observation form, got {layout.form!r}: {_WRAP_HINT}")
    start, stop, _ = layout.action.indices(layout.size)
    if (
        layout.size != obs_dim
        or layout.action_dim != action_dim
        or stop - start != layout.num_actions * action_dim
    ):
        raise ValueError(
            f"observation layout {layout} does not match observation width {obs_dim} "
            f"and action width {action_dim}"
        )
    return layout


class DCAC(OffPolicyAgent):
    """Delay-Correcting Actor-Critic on a flat observation that holds the last ``K`` actions.

    Args:
        config: hyperparameters.
        observation_space: a flat ``Box`` ``(obs_dim,)``.
        action_space: a 1-D ``Box`` in ``[-1, 1]``.
        layout: the wrapper's ``observation_layout``: a ``RandomDelayLayout`` (the backup
            is cut with its delay codes) or an ``ObservationLayout`` (``ActionDelay(K)``,
            ``RealTimeMDP``: constant delays, never cut).
        device: torch device of all networks and of the windows passed to :meth:`update`.
        seed: seeds network initialisation and the agent's generator (see ``common``).
    """

    name = "DCAC"
    config: DCACConfig
    builds_observations = True
    metric_keys = (*RTAC.metric_keys, "train/backup_steps")

    def __init__(
        self,
        config: DCACConfig,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        layout: Layout | None = None,
        *,
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> None:
        super().__init__(
            config,
            observation_space,
            action_space,
            layout,  # type: ignore[arg-type]  # any layout with to_dict()
            device=device,
            seed=seed,
        )
        layout = check_delay_layout(layout, self.obs_dim, self.action_dim, self.pixels)
        if config.window > layout.num_actions:
            raise ValueError(
                f"window {config.window} is longer than the observation's "
                f"{layout.num_actions} actions: use 0 (K) or 1 to {layout.num_actions}"
            )
        self.num_actions = layout.num_actions
        """``K``: the observation's action blocks."""
        self.steps = config.window or layout.num_actions
        """The window's transitions, ``K`` unless ``config.window`` is set."""
        self._codes = layout if isinstance(layout, RandomDelayLayout) else None
        self._action_start, self._action_stop, _ = layout.action.indices(layout.size)
        with seeded_init(seed):
            model = build_networks(
                config.separate, self.obs_dim, None, self.action_dim, config.hidden_sizes
            )
        self.model: RTACNetworks = model.to(self.device)
        self.model_target = target_copy(self.model)
        self.optimizer = make_adam(list(self.model.parameters()), config.lr, self.device)
        self._params = list(self.model.parameters())
        self._target_params = list(self.model_target.parameters())

    def sample_from(self, buffer: ReplayBuffer, batch_size: int) -> Window:
        """What :meth:`update` trains on: ``batch_size`` windows of ``K`` transitions."""
        return sample_windows(buffer, batch_size, self.steps)

    def update(self, window: Window) -> dict[str, torch.Tensor]:  # type: ignore[override]
        """One gradient step on ``window`` (steps 1–6); returns detached 0-d metrics.

        The target and the policy loss resample the same actions (the same parameters and
        noise: Pop-Art's step 4 touches only the value heads), so the chain is drawn once,
        with its graph, and the target reads it detached (:class:`Chain`).
        """
        shape = torch.Size((window.reward.shape[0], self.action_dim))
        noise = torch.stack(self.draw_noise(self.steps, shape))  # (K, B, A): ε of ã_0 … ã_{K−1}
        with autocast(self.config.bf16, self.device):
            chain = self.chain(window, noise)  # (1)-(2), with graph
            y = self.value_target(window, noise, chain)  # (3)
            self.popart.update_(one_tick(y, window.weight), self.model.value_layers())  # (4)
            loss = self.losses(window, y, noise, chain)  # (5)-(6)
        return {**optimise(self, loss), "train/backup_steps": loss.backup_steps}

    def chain(self, window: Window, noise: torch.Tensor) -> Chain:
        """Steps (1)–(2) through the online networks, with graph: the trunk pass at ``x_t``,
        the cut ``n`` and the actions resampled up to the batch's longest backup."""
        obs = flat(window.obs)
        features = self.model.features(obs[:, 0])
        n = self.backup_steps(window)
        actions, log_prob = self.resample(obs, noise, self.model.policy(features), depth(n))
        return Chain(features, n, actions, log_prob)

    def losses(
        self, window: Window, y: torch.Tensor, noise: torch.Tensor, chain: Chain | None = None
    ) -> DCACLoss:
        """Steps (5)–(6) of the module docstring: the named loss terms for ``window``.

        Pure (no Pop-Art step, no draw): calling it twice gives the same terms. The Pop-Art
        statistics must already have seen ``y`` (step 4).

        Args:
            window: ``K``-step windows.
            y: ``(B,)`` un-normalised value targets of :meth:`value_target`.
            noise: standard-normal ``ε`` ``(K, B, A)`` of ``ã_0 … ã_{K−1}``, as for ``y``.
            chain: :meth:`chain` of ``window`` and ``noise`` if already drawn (None: drawn
                here).
        """
        cfg = self.config
        obs = flat(window.obs)
        features, n, actions, log_prob = chain if chain is not None else self.chain(window, noise)
        weight = window.weight  # windows that start on an off-tick row weigh nothing
        value = mse_sum(self.model.values(features), self.popart.normalize(y), weight)  # (5)
        x_next = self.bootstrap_state(obs, actions, n)
        v_next = self.popart.unnormalize(self.model.value_at(x_next, frozen=True).amin(0))
        rows = self.backup(cfg.entropy_scale * log_prob, -v_next, window.terminated, n)  # (6)
        policy = self.popart.normalize(weighted_mean(rows, weight))
        total = cfg.beta * policy + (1.0 - cfg.beta) * value
        steps = (n + 1).to(y.dtype).mean()
        return DCACLoss(value, policy, total, log_prob[:, 0].detach(), steps)

    @torch.no_grad()
    def value_target(
        self, window: Window, noise: torch.Tensor, chain: Chain | None = None
    ) -> torch.Tensor:
        """Steps (1)–(3): the un-normalised value target ``y`` ``(B,)`` (no gradient).

        Args:
            chain: :meth:`chain` of ``window`` and ``noise``, read detached; None: the
                actions are resampled here as RTAC's target draws its own, through the
                acting path (network 1's trunk alone), which may round differently.
        """
        cfg = self.config
        obs = flat(window.obs)
        if chain is None:
            n = self.backup_steps(window)  # (2), first: (1) stops at the longest backup
            first = self.model.act_policy(obs[:, 0])
            actions, log_prob = self.resample(obs, noise, first, depth(n))
        else:
            n, actions, log_prob = chain.n, chain.actions.detach(), chain.log_prob.detach()
        x_next = self.bootstrap_state(obs, actions, n)  # x̃_{n+1}
        v_next = self.popart_target.unnormalize(self.model_target.value_at(x_next).amin(0))
        reward = window.reward[:, : log_prob.shape[1]]
        rewards = cfg.reward_scale * reward - cfg.entropy_scale * log_prob  # (B, depth)
        return self.backup(rewards, v_next, window.terminated, n)  # (3)

    def resample(
        self, obs: torch.Tensor, noise: torch.Tensor, first: TanhGaussian, steps: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Step (1): ``ã_0 … ã_{d−1}`` ``(B, d, A)`` and their log-probs ``(B, d)``.

        Args:
            obs: ``(B, K + 1, obs_dim)`` the window's observations.
            noise: ``(K, B, A)`` standard-normal ``ε``.
            first: ``π(·|x_t)`` (computed by the caller, who may share its trunk pass).
            steps: ``d``, how many to resample: ``K`` (default), or the batch's longest
                backup ``max n + 1``, since no row reads an action past its own cut (the
                update then costs what its longest backup needs, the same values).
        """
        actions: list[torch.Tensor] = []
        log_probs: list[torch.Tensor] = []
        pi = first
        for i in range(self.steps if steps is None else steps):  # x̃_i holds ã_0 … ã_{i−1}
            if i > 0:
                pi = self.model.act_policy(self.with_newest(obs[:, i], torch.stack(actions, 1)))
            action, log_prob = pi.reparameterize(noise[i])
            actions.append(action)
            log_probs.append(log_prob)
        return torch.stack(actions, 1), torch.stack(log_probs, 1)

    def with_newest(self, x: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``x`` ``(B, obs_dim)`` with its ``i`` newest action blocks replaced by ``actions``
        ``(B, i, A)``, oldest first."""
        stop = self._action_stop
        start = stop - actions.shape[1] * self.action_dim
        return torch.cat([x[:, :start], actions.flatten(1), x[:, stop:]], -1)

    def bootstrap_state(
        self, obs: torch.Tensor, actions: torch.Tensor, n: torch.Tensor
    ) -> torch.Tensor:
        """``x̃_{n+1}`` per row ``(B, obs_dim)``: ``x_{t+n+1}`` whose ``n + 1`` newest action
        blocks are ``ã_0 … ã_n`` (one gather, no loop over the batch)."""
        batch, blocks_in_x, width = n.shape[0], self.num_actions, self.action_dim
        x = obs[torch.arange(batch, device=obs.device), n + 1]
        start, stop = self._action_start, self._action_stop
        blocks = x[:, start:stop].reshape(batch, blocks_in_x, width)
        # block k of x̃ (oldest first) is ã_source[k] where source >= 0, else x's own
        source = torch.arange(blocks_in_x, device=n.device) - blocks_in_x + (n + 1).unsqueeze(1)
        gathered = actions.gather(1, source.clamp(min=0).unsqueeze(-1).expand(-1, -1, width))
        blocks = torch.where((source >= 0).unsqueeze(-1), gathered, blocks)
        return torch.cat([x[:, :start], blocks.flatten(1), x[:, stop:]], -1)

    def backup_steps(self, window: Window) -> torch.Tensor:
        """Step (2): ``n`` ``(B,)`` int64, the last reward index of each row's backup."""
        n = window.length - 1  # the window's own cut: its episode ended or its data stop
        codes, steps = self._codes, self.steps
        if codes is None or steps == 1:
            return n
        later = flat(window.obs)[:, 2:]  # x_{t+i+1} for i = 1 … K − 1
        total = later[..., codes.alpha].argmax(-1) + later[..., codes.beta].argmax(-1) + 1
        cut = total <= torch.arange(1, steps, device=total.device)  # (B, K − 1)
        first = torch.where(cut.any(1), cut.to(torch.uint8).argmax(1), steps - 1)  # i − 1
        return torch.minimum(n, first)

    def backup(
        self, rewards: torch.Tensor, v_next: torch.Tensor, terminated: torch.Tensor, n: torch.Tensor
    ) -> torch.Tensor:
        """``Σ_{j≤n} γ^j rewards_j + γ^{n+1}(1 − terminated_n)·v_next`` ``(B,)`` from
        ``rewards`` ``(B, d)`` (``d > max n``), ``v_next`` ``(B,)``, ``terminated`` ``(B, K)``
        and ``n`` ``(B,)``."""
        gamma, dtype = self.config.gamma, torch.result_type(rewards, v_next)
        j = torch.arange(rewards.shape[1], device=rewards.device)
        inside = (j <= n.unsqueeze(1)).to(dtype) * gamma ** j.to(dtype)
        alive = 1.0 - terminated.gather(1, n.unsqueeze(1)).squeeze(1)
        return (rewards * inside).sum(1) + gamma ** (n + 1).to(dtype) * alive * v_next

    def _policy(self, obs: Observation) -> TanhGaussian:
        return self.model.act_policy(obs)

    def _actor_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        return self.model.actor_layers()

    def _state_modules(self) -> dict[str, nn.Module]:
        modules: dict[str, nn.Module] = {"model": self.model, "model_target": self.model_target}
        modules.update(self._normalizer_modules())
        return modules
