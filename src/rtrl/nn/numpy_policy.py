"""A tanh-Gaussian MLP policy in plain numpy: act on one observation without torch.

This module imports numpy only (``rtrl.nn`` loads its torch modules lazily), so a robot
or a real-time loop can load a trained policy from a small ``.npz`` file and act in a few
microseconds, without paying torch's per-call dispatch (DESIGN.md "Speed", lean acting).

The network is ``Linear → ReLU → … → Linear(2·A)``: the last layer gives the mean and the
log-std (clamped to ``[LOG_STD_MIN, LOG_STD_MAX]``) of the pre-squash Gaussian ``u``; the
action is ``tanh(u)`` (deterministic: ``tanh(mean)``), as :mod:`rtrl.nn.tanh_gaussian`.
Weights are stored as ``(in, out)`` so that a layer is ``x @ W + b``.

Example:
    >>> import numpy as np
    >>> layers = [(np.ones((3, 4), np.float32), np.zeros(4, np.float32)),
    ...           (np.zeros((4, 2), np.float32), np.zeros(2, np.float32))]
    >>> NumpyPolicy(layers).act(np.zeros(3, np.float32), deterministic=True)
    array([0.], dtype=float32)
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

FORMAT = "rtrl-numpy-policy"
FORMAT_VERSION = 1
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
"""Log-std clamp; equal to :data:`rtrl.nn.LOG_STD_MIN` / ``LOG_STD_MAX`` (a test pins it)."""

Layer = tuple[np.ndarray, np.ndarray]
"""``(weight (in, out), bias (out,))`` of one affine layer."""


class NumpyPolicy:
    """Tanh-Gaussian MLP policy on numpy arrays (one observation at a time).

    Args:
        layers: the affine layers, input first; the last one has ``2·A`` outputs
            (mean, then log-std). Arrays are used as given (no copy): views of live torch
            parameters stay current as the parameters change in place.
        seed: seed of the generator used by stochastic :meth:`act`.
        metadata: free-form JSON-ready information saved with the weights.
    """

    def __init__(
        self,
        layers: Sequence[Layer],
        *,
        seed: int | None = None,
        metadata: dict[str, Any] | None = None,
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

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the weights (copies) and metadata to an uncompressed ``.npz`` at ``path``."""
        header = {"format": FORMAT, "version": FORMAT_VERSION, "metadata": self.metadata}
        arrays = {"header": np.array(json.dumps(header))}
        for i, (w, b) in enumerate(self.layers):
            arrays[f"weight{i}"], arrays[f"bias{i}"] = np.array(w, order="K"), np.array(b)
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
        except (OSError, KeyError, ValueError) as error:
            raise ValueError(f"{os.fspath(path)!r} is not an rtrl numpy policy: {error}") from None
        if header.get("format") != FORMAT or header.get("version") != FORMAT_VERSION:
            raise ValueError(
                f"{os.fspath(path)!r} holds format {header.get('format')!r} version "
                f"{header.get('version')!r}, this rtrl reads {FORMAT!r} version {FORMAT_VERSION}"
            )
        return cls(layers, seed=seed, metadata=header.get("metadata"))
