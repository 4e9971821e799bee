"""What SAC and RTAC share: config checks, space checks, seeding, acting and checkpoints.

Seeding rule (the project's :func:`~rtrl.envs.seeding.derive_seed`): an agent built with
``seed`` initialises its networks from ``derive_seed(seed, "init")`` (inside a forked CPU
RNG, so the global torch RNG is untouched and the weights do not depend on the device) and
draws all of its sampling noise (acting and updates) from its own ``torch.Generator``
seeded with ``derive_seed(seed, "sampling")``.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator, Sequence
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from rtrl.agents.config import config_to_dict
from rtrl.agents.pixel_networks import dict_batch_of_one, pixel_input
from rtrl.agents.wrapping import find_layout
from rtrl.buffers.batch import Batch, Observation
from rtrl.envs.make import env_action_space
from rtrl.envs.seeding import derive_seed
from rtrl.nn import IdentityNormalizer, NumpyPolicy, PopArt, TanhGaussian, polyak_, target_copy
from rtrl.nn.adam import FastAdam
from rtrl.nn.conv import PixelInput
from rtrl.nn.numpy_policy import ActionBounds
from rtrl.wrappers.layout import ObservationLayout

AgentT = TypeVar("AgentT", bound="OffPolicyAgent")
FORMAT_VERSION = 1


def box_action_dim(space: gym.Space[Any], agent: str) -> int:
    """Width of a 1-D ``Box`` action space bounded by ``[-1, 1]``; ``ValueError`` otherwise."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"{agent} needs a 1-D Box action space, got {space}")
    if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
        raise ValueError(
            f"{agent} outputs actions in [-1, 1] but the action space is {space}; rescale it "
            "with gymnasium.wrappers.RescaleAction(env, -1.0, 1.0) (rtrl.envs.make_env does)"
        )
    return int(space.shape[0])


def flat_obs_dim(space: gym.Space[Any], agent: str) -> int:
    """Width of a 1-D ``Box`` observation space; ``ValueError`` otherwise."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(
            f"{agent} needs a flat 1-D Box observation space (e.g. RealTimeMDP's default "
            f"flat form) or a Dict with one uint8 image and 1-D float parts (its dict form), "
            f"got {space}"
        )
    return int(space.shape[0])


def flat(obs: Observation) -> torch.Tensor:
    """A batch of flat observations ``(B, obs_dim)``; ``TypeError`` for dict observations."""
    if not isinstance(obs, torch.Tensor):
        raise TypeError("this network takes flat observations, got a dict of tensors")
    return obs


@contextlib.contextmanager
def seeded_init(seed: int) -> Iterator[None]:
    """Run network construction under a CPU RNG seeded for ``seed``, then restore it."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(derive_seed(seed, "init"))
        yield


def make_adam(params: list[nn.Parameter], lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam with the fused kernel on CPU/CUDA (one kernel for all parameters, called without
    torch's per-step Python: :class:`~rtrl.nn.adam.FastAdam`), else foreach."""
    if device.type in ("cpu", "cuda"):
        return FastAdam(params, lr=lr)
    return torch.optim.Adam(params, lr=lr, foreach=True)


def autocast(enabled: bool, device: torch.device) -> torch.autocast:
    """bfloat16 autocast on ``device`` when ``enabled`` (the agents' ``bf16`` opt-in)."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=enabled)


class OffPolicyAgent:
    """Base of SAC and RTAC: spaces, device, generator, acting and ``state_dict`` plumbing.

    Subclasses build their networks (inside :func:`seeded_init`), set ``optimizer``, and
    implement :meth:`update`, :meth:`_policy` (observations → action distribution),
    :meth:`_actor_layers` (the same policy as affine layers, for numpy acting and export) and
    :meth:`_state_modules` (everything with tensors that a checkpoint must hold).
    """

    name = "agent"
    metric_keys: tuple[str, ...] = ()
    """Every key :meth:`update` may return (the training logger's columns)."""
    builds_observations = False
    """Whether :meth:`update` builds observations at the layout's slices (RTAC's
    ``(s_{t+1}, ã)``); :meth:`from_env` then refuses observation wrappers outside the
    layout's owner."""
    optimizer: torch.optim.Optimizer

    def __init__(
        self,
        config: Any,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        layout: ObservationLayout | None,
        *,
        device: str | torch.device,
        seed: int,
    ) -> None:
        self.config = config
        self.device = torch.device(device)
        self.layout = layout
        self.observation_space = observation_space
        # A flat Box: MLPs and numpy acting; a Dict with an image: conv nets, torch acting.
        self.pixels: PixelInput | None = None
        if isinstance(observation_space, gym.spaces.Dict):
            self.obs_dim, self.pixels = 0, pixel_input(observation_space, self.name)
        else:
            self.obs_dim = flat_obs_dim(observation_space, self.name)
        self.action_dim = box_action_dim(action_space, self.name)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(derive_seed(seed, "sampling"))
        # The env's own action bounds, for exported policies (from_env sets them).
        self.action_bounds: ActionBounds | None = None
        self._acting: NumpyPolicy | None = None
        self._noise = torch.empty(self.action_dim)  # acting noise, drawn in place (CPU path)
        # One scalar value normaliser per agent (docs/design.md, "Pop-Art"), identity without it.
        normalizer = PopArt(config.pop_art_beta) if config.pop_art else IdentityNormalizer()
        self.popart: PopArt | IdentityNormalizer = normalizer.to(self.device)
        self.popart_target = target_copy(self.popart)

    @classmethod
    def from_env(
        cls: type[AgentT],
        config: Any,
        env: gym.Env[Any, Any],
        *,
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> AgentT:
        """Build from ``env``'s spaces and its ``observation_layout`` (``None`` if absent).

        An agent that builds observations from the layout (:attr:`builds_observations`,
        RTAC) refuses an observation-changing wrapper outside the layout's owner: the
        buffer would store transformed observations, the agent would write raw values into
        them. Pass-through wrappers (``TimeLimit``, ``RecordEpisodeStatistics``, ...) are
        fine anywhere.
        """
        found = find_layout(env)
        if found.changing and cls.builds_observations:
            raise ValueError(
                f"{cls.name} writes its actions into {found.owner}'s observation, but "
                f"{', '.join(found.changing)} changes that observation outside {found.owner}: "
                "keep RealTimeMDP outermost and put observation wrappers inside it, e.g. "
                "RealTimeMDP(NormalizeObservation(env))"
            )
        agent = cls(
            config, env.observation_space, env.action_space, found.layout, device=device, seed=seed
        )
        original = env_action_space(env)  # the bounds make_env's RescaleAction maps onto
        if original is not None:
            agent.action_bounds = ActionBounds(original.low.copy(), original.high.copy())
        return agent

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One gradient step on ``batch``; returns detached 0-d ``train/...`` metrics."""
        raise NotImplementedError

    def draw_noise(self, count: int, shape: torch.Size) -> list[torch.Tensor]:
        """``count`` standard-normal tensors of ``shape`` from the agent's generator, in order."""
        return [
            torch.randn(shape, generator=self.generator, device=self.device) for _ in range(count)
        ]

    def _update_targets(
        self, params: Sequence[torch.Tensor], targets: Sequence[torch.Tensor]
    ) -> None:
        """Polyak-average ``targets`` towards ``params`` and the target Pop-Art statistics (τ)."""
        polyak_(targets, params, self.config.tau)
        self.popart_target.follow_(self.popart, self.config.tau)

    def _normalizer_modules(self) -> dict[str, nn.Module]:
        """The Pop-Art modules a checkpoint holds (none without Pop-Art)."""
        if not self.config.pop_art:
            return {}
        return {"popart": self.popart, "popart_target": self.popart_target}

    def _policy(self, obs: Observation) -> TanhGaussian:
        """The acting distribution for observations ``(B, obs_dim)`` (or a dict of them)."""
        raise NotImplementedError

    def _state_modules(self) -> dict[str, nn.Module]:
        """Named modules whose ``state_dict`` a checkpoint holds."""
        raise NotImplementedError

    def _actor_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The acting policy's layers as ``(weight (in, out), bias (out,))`` parameter views."""
        raise NotImplementedError

    def act(self, obs: Any, deterministic: bool = False) -> np.ndarray:
        """One observation ``(obs_dim,)`` → one action ``(action_dim,)`` float32 in [-1, 1].

        On the CPU the policy runs as numpy matrix-vector products on views of the live
        parameters (no copy, always current: optimiser steps and ``load_state_dict`` change
        them in place), several times faster than torch's per-op dispatch; the noise still
        comes from the agent's generator, so the random stream is the same on every path.

        Conv networks (dict observations) have no numpy form and act through torch.

        Args:
            obs: a numpy array (or anything ``np.asarray`` takes) of shape ``(obs_dim,)``,
                or a dict of them (the observation space's keys).
            deterministic: return ``tanh(mean)`` instead of sampling with the agent's generator.
        """
        if self.device.type != "cpu" or self.pixels is not None:
            return self._act_torch(obs, deterministic)
        x = np.asarray(obs, dtype=np.float32)
        self._check_obs_shape(x.shape)
        noise = None
        if not deterministic:  # the numbers torch.randn(A, generator=...) would give
            noise = self._noise.normal_(generator=self.generator).numpy()
        return self._acting_policy().act(x, deterministic, noise)

    def numpy_policy(self, *, seed: int | None = None) -> NumpyPolicy:
        """A torch-free copy of the acting policy; ``.save(path)`` exports it to ``.npz``.

        It knows the env's action bounds (``act_env``) when the agent was built with
        :meth:`from_env` on an env with a ``RescaleAction`` (every :func:`make_env` env).

        Args:
            seed: seed of the copy's own noise generator (stochastic actions).

        Raises:
            ValueError: for conv networks (image observations), which have no numpy form.
        """
        if self.pixels is not None:
            raise ValueError(
                f"{self.name} on image observations uses conv networks, which NumpyPolicy "
                "cannot express (it runs MLPs only): it acts through torch, agent.act(obs), "
                "from a checkpoint (rtrl eval, rtrl.training.evaluate_run)"
            )
        # order="K" keeps each view's memory layout, so that the copy runs the same BLAS
        # kernels as act() and gives bit-identical actions.
        layers = [
            (w.detach().cpu().numpy().copy(order="K"), b.detach().cpu().numpy().copy())
            for w, b in self._actor_layers()
        ]
        metadata = {
            "agent": self.name,
            "obs_dim": self.obs_dim,
            "action_dim": self.action_dim,
            "layout": None if self.layout is None else self.layout.to_dict(),
        }
        return NumpyPolicy(layers, seed=seed, metadata=metadata, action_bounds=self.action_bounds)

    def _acting_policy(self) -> NumpyPolicy:
        """A :class:`NumpyPolicy` on views of the actor's parameters (built on first use).

        The views share the parameters' storage, which optimiser steps and Pop-Art update
        in place; :meth:`load_state_dict` drops them anyway, in case it ever assigns.
        """
        if self._acting is None:
            views = [(w.detach().numpy(), b.detach().numpy()) for w, b in self._actor_layers()]
            self._acting = NumpyPolicy(views)
        return self._acting

    @torch.inference_mode()
    def _act_torch(self, obs: Any, deterministic: bool) -> np.ndarray:
        """:meth:`act` through torch (accelerator devices, conv networks)."""
        pi = self._policy(self._batch_of_one(obs))
        action = pi.mode() if deterministic else pi.sample(self.generator)
        return action[0].cpu().numpy()

    def _batch_of_one(self, obs: Any) -> Observation:
        """One observation as a batch of one on the device (a dict keeps its dtypes)."""
        if self.pixels is None:
            x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            self._check_obs_shape(tuple(x.shape))
            return x.unsqueeze(0)
        return dict_batch_of_one(self.observation_space, obs, self.device, f"{self.name}.act")

    def _check_obs_shape(self, shape: tuple[int, ...]) -> None:
        if shape != (self.obs_dim,):
            raise ValueError(
                f"{self.name}.act expects one observation of shape ({self.obs_dim},), got {shape}"
            )

    def state_dict(self) -> dict[str, Any]:
        """Networks, targets, optimiser, Pop-Art, generator, layout and config (plain types)."""
        return {
            "format_version": FORMAT_VERSION,
            "agent": self.name,
            "config": config_to_dict(self.config),
            "layout": None if self.layout is None else self.layout.to_dict(),
            "modules": {k: m.state_dict() for k, m in self._state_modules().items()},
            "optimizer": self.optimizer.state_dict(),
            "generator": {"device": self.device.type, "state": self.generator.get_state()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`; ``ValueError`` naming any structural mismatch.

        Everything is checked before anything is loaded. Scalar hyperparameters (``lr``,
        ``gamma``, ...) may differ, and this agent's config is what runs (a resume with
        ``--force --lr X`` trains with ``X``): the optimiser's state (Adam's moments and
        step counts) comes from the checkpoint, its hyperparameters do not (``lr`` from
        ``config.lr``, Adam's constants and fused/foreach choice from :func:`make_adam`). A
        checkpoint from another device type (CPU ↔ CUDA) loads with a warning: the generator
        state cannot carry over.
        """
        missing = {"format_version", "agent", "layout", "modules", "optimizer", "generator"}
        missing -= set(state)
        if missing:
            raise ValueError(f"not an rtrl agent checkpoint: it lacks {sorted(missing)}")
        if state["format_version"] != FORMAT_VERSION:
            raise ValueError(
                f"checkpoint format {state['format_version']!r}, this rtrl reads {FORMAT_VERSION}"
            )
        if state["agent"] != self.name:
            raise ValueError(f"checkpoint is for agent {state['agent']!r}, not {self.name!r}")
        mine = None if self.layout is None else self.layout.to_dict()
        if state["layout"] != mine:
            raise ValueError(
                f"observation layout mismatch: checkpoint {state['layout']}, agent {mine}"
            )
        modules = self._state_modules()
        saved = state["modules"]
        if set(saved) != set(modules):
            raise ValueError(
                f"checkpoint holds modules {sorted(saved)}, this agent {sorted(modules)} "
                "(was it saved with another pop_art/auto_entropy/separate setting?)"
            )
        for name, module in modules.items():
            check_same_shapes(name, module.state_dict(), saved[name])
        optimizer = self._own_hyperparameters(state["optimizer"])
        for name, module in modules.items():
            module.load_state_dict(saved[name])
        self._acting = None
        self.optimizer.load_state_dict(optimizer)
        generator = state["generator"]
        if generator["device"] == self.device.type:
            self.generator.set_state(generator["state"].cpu())
        else:  # CPU and CUDA generators are different algorithms: no state carries over
            warnings.warn(
                f"checkpoint sampled on {generator['device']}, this agent on {self.device.type}: "
                "its random stream continues from this agent's seed, not the checkpoint's",
                stacklevel=2,
            )

    def _own_hyperparameters(self, saved: dict[str, Any]) -> dict[str, Any]:
        """``saved`` optimiser state with this agent's param-group hyperparameters.

        The groups are replaced before loading, not after: torch places the step counts by
        the groups' fused/capturable flags while it loads.
        """
        own = self.optimizer.state_dict()["param_groups"]
        if len(saved["param_groups"]) != len(own):
            raise ValueError(
                f"checkpoint optimiser has {len(saved['param_groups'])} parameter groups, "
                f"this agent's has {len(own)}"
            )
        groups = [
            {**mine, "lr": self.config.lr, "params": theirs["params"]}
            for mine, theirs in zip(own, saved["param_groups"], strict=True)
        ]
        return {**saved, "param_groups": groups}


def check_same_shapes(name: str, expected: dict[str, Any], got: dict[str, Any]) -> None:
    """``ValueError`` naming the first key or tensor shape in which ``got`` differs."""
    if set(expected) != set(got):
        raise ValueError(
            f"{name}: checkpoint keys differ: missing {sorted(set(expected) - set(got))}, "
            f"unexpected {sorted(set(got) - set(expected))}"
        )
    for key, value in expected.items():
        if isinstance(value, torch.Tensor) and tuple(got[key].shape) != tuple(value.shape):
            raise ValueError(
                f"{name}.{key}: checkpoint shape {tuple(got[key].shape)}, "
                f"agent shape {tuple(value.shape)}"
            )
