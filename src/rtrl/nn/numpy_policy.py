"""A tanh-Gaussian MLP policy in plain numpy: act on one observation without torch.

This module imports numpy only (``rtrl.nn`` loads its torch modules lazily), so a robot
or a real-time loop can load a trained policy from a small ``.npz`` file and act in a few
microseconds, without paying torch's per-call dispatch (docs/design.md, "Speed", lean acting).

The network is ``Linear → ReLU → … → Linear(2·A)``: the last layer gives the mean and the
log-std (clamped to ``[LOG_STD_MIN, LOG_STD_MAX]``) of the pre-squash Gaussian ``u``; the
action is ``tanh(u)`` (deterministic: ``tanh(mean)``), as :mod:`rtrl.nn.tanh_gaussian`.
Weights are stored as ``(in, out)`` so that a layer is ``x @ W + b``.

:meth:`NumpyPolicy.act` returns the action in ``[-1, 1]``, the action space the agent was
trained in (and the one a real-time observation ``s ⊕ a`` carries back).
:meth:`NumpyPolicy.act_env` returns it in the env's own bounds, rescaled as
``gymnasium.wrappers.RescaleAction`` does, when the policy knows those bounds
(:class:`ActionBounds`, recorded by ``rtrl export`` and ``agent.numpy_policy()`` for an
agent built with ``from_env``). A policy saved without them (by an older rtrl) still loads
and acts; its :meth:`~NumpyPolicy.to_env_action` raises rather than guess the bounds. The
bounds are two extra ``.npz`` members, so the format version stays 1 and older readers
ignore them.

Example:
    >>> import numpy as np
    >>> layers = [(np.ones((3, 4), np.float32), np.zeros(4, np.float32)),
    ...           (np.zeros((4, 2), np.float32), np.zeros(2, np.float32))]
    >>> bounds = ActionBounds(np.array([0.0], np.float32), np.array([4.0], np.float32))
    >>> policy = NumpyPolicy(layers, action_bounds=bounds)
    >>> policy.act(np.zeros(3, np.float32), deterministic=True)
    array([0.], dtype=float32)
    >>> policy.act_env(np.zeros(3, np.float32), deterministic=True)
    array([2.], dtype=float32)
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

FORMAT = "rtrl-numpy-policy"
FORMAT_VERSION = 1
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
"""Log-std clamp; equal to :data:`rtrl.nn.LOG_STD_MIN` / ``LOG_STD_MAX`` (a test pins it)."""

Layer = tuple[np.ndarray, np.ndarray]
"""``(weight (in, out), bias (out,))`` of one affine layer."""


class ActionBounds(NamedTuple):
    """The env's own action bounds, each ``(A,)``: ``[-1, 1]`` maps onto ``[low, high]``."""

    low: np.ndarray
    high: np.ndarray


class NumpyPolicy:
    """Tanh-Gaussian MLP policy on numpy arrays (one observation at a time).

    Args:
        layers: the affine layers, input first; the last one has ``2·A`` outputs
            (mean, then log-std). Arrays are used as given (no copy): views of live torch
            parameters stay current as the parameters change in place.
        seed: seed of the generator used by stochastic :meth:`act`.
        metadata: free-form JSON-ready information saved with the weights.
        action_bounds: the env's own action bounds, for :meth:`act_env`; ``None`` when
            unknown.
    """

    def __init__(
        self,
        layers: Sequence[Layer],
        *,
        seed: int | None = None,
        metadata: dict[str, Any] | None = None,
        action_bounds: ActionBounds | None = None,
    ) -> None:
        if len(layers) < 1:
            raise ValueError("a NumpyPolicy needs at least one layer")
        for (w, _), (w_next, _) in itertools.pairwise(layers):
            if w.shape[1] != w_next.shape[0]:
                raise ValueError(f"layer shapes do not chain: {w.shape} then {w_next.shape}")
        out = layers[-1][0].shape[1]
        if out % 2:
            raise ValueError(f"the last layer needs 2·action_dim outputs, got {out}")
        self.layers = list(layers)
        self.obs_dim = int(layers[0][0].shape[0])
        self.action_dim = out // 2
        self.metadata = dict(metadata or {})
        self.rng = np.random.default_rng(seed)
        self.action_bounds = None if action_bounds is None else self._checked(action_bounds)
        self._rescale: tuple[np.ndarray, np.ndarray] | None = None
        if self.action_bounds is not None:
            self._rescale = rescale_coefficients(self.action_bounds)

    def _checked(self, bounds: ActionBounds) -> ActionBounds:
        low, high = np.asarray(bounds.low), np.asarray(bounds.high)
        if low.shape != (self.action_dim,) or high.shape != (self.action_dim,):
            raise ValueError(
                f"action bounds need shape ({self.action_dim},), got {low.shape} and {high.shape}"
            )
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low < high)):
            raise ValueError(f"action bounds need finite low < high, got {low} and {high}")
        return ActionBounds(low, high)

    def distribution(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mean, log_std)``, each ``(A,)``, for one float32 observation ``(obs_dim,)``."""
        x = obs
        for w, b in self.layers[:-1]:
            x = x @ w
            x += b
            np.maximum(x, 0.0, out=x)
        w, b = self.layers[-1]
        x = x @ w
        x += b
        log_std = x[self.action_dim :]
        np.maximum(log_std, LOG_STD_MIN, out=log_std)  # two ufuncs: np.clip is slower here
        np.minimum(log_std, LOG_STD_MAX, out=log_std)
        return x[: self.action_dim], log_std

    def act(
        self, obs: Any, deterministic: bool = False, noise: np.ndarray | None = None
    ) -> np.ndarray:
        """One observation ``(obs_dim,)`` → one action ``(A,)`` float32 in ``[-1, 1]``.

        Args:
            obs: the observation (anything ``np.asarray`` takes).
            deterministic: return ``tanh(mean)``.
            noise: standard-normal ``ε`` ``(A,)`` for the stochastic action
                ``tanh(mean + std·ε)``; drawn from :attr:`rng` when ``None``.
        """
        x = np.asarray(obs, dtype=np.float32)
        if x.shape != (self.obs_dim,):
            raise ValueError(
                f"the policy expects one observation of shape ({self.obs_dim},), got {x.shape}"
            )
        mean, log_std = self.distribution(x)
        if deterministic:
            return np.tanh(mean)
        if noise is None:
            noise = self.rng.standard_normal(self.action_dim, dtype=np.float32)
        u = np.exp(log_std, out=log_std)  # in place: these are scratch outputs of this call
        u *= noise
        u += mean
        return np.tanh(u)

    def to_env_action(self, action: np.ndarray) -> np.ndarray:
        """An action ``(A,)`` in ``[-1, 1]`` → the same action in the env's bounds.

        ``low + (a + 1)·(high − low)/2``, computed as ``RescaleAction`` does (same result,
        bit for bit, as the training env applied).

        Raises:
            ValueError: the policy does not know the env's bounds (saved before rtrl
                recorded them, or built without ``action_bounds``).
        """
        if self._rescale is None:
            raise ValueError(
                "this policy does not know the env's action bounds (it was saved before rtrl "
                "recorded them): export it again with rtrl export, or rescale act()'s [-1, 1] "
                "action yourself"
            )
        gradient, intercept = self._rescale
        return (action - intercept) / gradient

    def act_env(
        self, obs: Any, deterministic: bool = False, noise: np.ndarray | None = None
    ) -> np.ndarray:
        """:meth:`act` rescaled to the env's bounds (:meth:`to_env_action`): what to apply.

        A real-time observation still carries :meth:`act`'s ``[-1, 1]`` action, so a
        real-time loop keeps both: ``a = act(obs)``, apply ``to_env_action(a)``.
        """
        return self.to_env_action(self.act(obs, deterministic, noise))

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the weights (copies) and metadata to an uncompressed ``.npz`` at ``path``."""
        header = {"format": FORMAT, "version": FORMAT_VERSION, "metadata": self.metadata}
        arrays = {"header": np.array(json.dumps(header))}
        for i, (w, b) in enumerate(self.layers):
            arrays[f"weight{i}"], arrays[f"bias{i}"] = np.array(w, order="K"), np.array(b)
        if self.action_bounds is not None:  # arrays: exact values, in the env's dtype
            arrays["action_low"], arrays["action_high"] = map(np.array, self.action_bounds)
        with open(path, "wb") as file:  # a file object: np.savez adds no ".npz" suffix
            np.savez(file, **arrays)  # type: ignore[arg-type]

    @classmethod
    def load(cls, path: str | os.PathLike[str], *, seed: int | None = None) -> NumpyPolicy:
        """Read a policy written by :meth:`save`; ``ValueError`` for any other file."""
        try:
            with np.load(path, allow_pickle=False) as data:
                header = json.loads(str(data["header"]))
                count = sum(1 for key in data.files if key.startswith("weight"))
                # asarray keeps the saved memory order (C or Fortran): the same BLAS kernel,
                # hence the same actions, as the policy that was saved.
                layers = [
                    (
                        np.asarray(data[f"weight{i}"], np.float32),
                        np.asarray(data[f"bias{i}"], np.float32),
                    )
                    for i in range(count)
                ]
                bounds = None  # files saved before the bounds were recorded have none
                if "action_low" in data.files:
                    bounds = ActionBounds(data["action_low"], data["action_high"])
        except (OSError, KeyError, ValueError) as error:
            raise ValueError(f"{os.fspath(path)!r} is not an rtrl numpy policy: {error}") from None
        if header.get("format") != FORMAT or header.get("version") != FORMAT_VERSION:
            raise ValueError(
                f"{os.fspath(path)!r} holds format {header.get('format')!r} version "
                f"{header.get('version')!r}, this rtrl reads {FORMAT!r} version {FORMAT_VERSION}"
            )
        return cls(layers, seed=seed, metadata=header.get("metadata"), action_bounds=bounds)


def rescale_coefficients(bounds: ActionBounds) -> tuple[np.ndarray, np.ndarray]:
    """``(gradient, intercept)`` of ``[low, high] → [-1, 1]``, in the bounds' dtype.

    The same arithmetic as ``gymnasium.wrappers.utils.rescale_box`` (long-double range,
    then the bounds' dtype), so that ``(a − intercept)/gradient`` is the action
    ``RescaleAction(env, -1, 1)`` applies, bit for bit.
    """
    low, high = bounds
    wide = getattr(np, "float128", np.float64)  # float128 is missing on some platforms
    gradient = (np.float32(2.0) / (high.astype(wide) - low.astype(wide))).astype(low.dtype)
    intercept = (gradient * -low + np.float32(-1.0)).astype(low.dtype)
    return gradient, intercept
