"""Neural-network building blocks shared by the agents (docs/design.md, layer ``rtrl.nn``).

- :mod:`rtrl.nn.networks`: ``mlp`` builder and :class:`EnsembleMLP` (twin networks as one
  batched computation).
- :mod:`rtrl.nn.tanh_gaussian`: tanh-squashed Gaussian policy head and distribution.
- :mod:`rtrl.nn.popart`: Pop-Art value normalisation.
- :mod:`rtrl.nn.polyak`: Polyak averaging for target networks.
- :mod:`rtrl.nn.numpy_policy`: a policy in plain numpy (acting without torch).
- :mod:`rtrl.nn.fused`: an MLP as one autograd node, fp32 products through oneDNN (CPU).
- :mod:`rtrl.nn.adam`: ``FastAdam``, torch's fused Adam without its per-step Python.

The names below are loaded lazily (PEP 562), so that ``import rtrl.nn.numpy_policy`` does
not import torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rtrl.nn.networks import EnsembleLinear, EnsembleMLP, mlp
    from rtrl.nn.numpy_policy import NumpyPolicy
    from rtrl.nn.polyak import polyak_, target_copy
    from rtrl.nn.popart import IdentityNormalizer, PopArt
    from rtrl.nn.tanh_gaussian import (
        LOG_STD_MAX,
        LOG_STD_MIN,
        TanhGaussian,
        TanhGaussianHead,
        TanhGaussianPolicy,
    )

_MODULES = {
    "EnsembleLinear": "networks",
    "EnsembleMLP": "networks",
    "mlp": "networks",
    "NumpyPolicy": "numpy_policy",
    "polyak_": "polyak",
    "target_copy": "polyak",
    "IdentityNormalizer": "popart",
    "PopArt": "popart",
    "LOG_STD_MAX": "tanh_gaussian",
    "LOG_STD_MIN": "tanh_gaussian",
    "TanhGaussian": "tanh_gaussian",
    "TanhGaussianHead": "tanh_gaussian",
    "TanhGaussianPolicy": "tanh_gaussian",
}

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "EnsembleLinear",
    "EnsembleMLP",
    "IdentityNormalizer",
    "NumpyPolicy",
    "PopArt",
    "TanhGaussian",
    "TanhGaussianHead",
    "TanhGaussianPolicy",
    "mlp",
    "polyak_",
    "target_copy",
]


def __getattr__(name: str) -> Any:
    """Import the submodule that defines ``name`` on first use."""
    if name not in _MODULES:
        raise AttributeError(f"module 'rtrl.nn' has no attribute {name!r}")
    return getattr(importlib.import_module(f"rtrl.nn.{_MODULES[name]}"), name)
