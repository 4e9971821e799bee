"""Neural-network building blocks shared by the agents (DESIGN.md layer ``rtrl.nn``).

- :mod:`rtrl.nn.networks`: ``mlp`` builder and :class:`EnsembleMLP` (twin networks as one
  batched computation).
- :mod:`rtrl.nn.tanh_gaussian`: tanh-squashed Gaussian policy head and distribution.
- :mod:`rtrl.nn.popart`: Pop-Art value normalisation.
- :mod:`rtrl.nn.polyak`: Polyak averaging for target networks.
"""

from __future__ import annotations

from rtrl.nn.networks import EnsembleLinear, EnsembleMLP, mlp
from rtrl.nn.polyak import polyak_, target_copy
from rtrl.nn.popart import IdentityNormalizer, PopArt
from rtrl.nn.tanh_gaussian import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    TanhGaussian,
    TanhGaussianHead,
    TanhGaussianPolicy,
)

__all__ = [
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "EnsembleLinear",
    "EnsembleMLP",
    "IdentityNormalizer",
    "PopArt",
    "TanhGaussian",
    "TanhGaussianHead",
    "TanhGaussianPolicy",
    "mlp",
    "polyak_",
    "target_copy",
]
