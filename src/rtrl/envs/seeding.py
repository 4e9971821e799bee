"""The run's seed rule: every random stream of a run is derived from one run seed.

``derive_seed(run_seed, stream, *index)`` hashes the run seed, a stream name and integer
indices with NumPy's :class:`~numpy.random.SeedSequence` into a 32-bit seed. The streams
used by :mod:`rtrl.training`:

============== ======================== ==============================================
stream         index                    seeds
============== ======================== ==============================================
``"train"``    episode number           ``reset(seed=...)`` of the training env
``"eval"``     evaluation, episode      ``reset(seed=...)`` of the evaluation env
``"warmup"``   —                        uniform warm-up actions (``--warmup uniform``)
``"agent"``    —                        the agent (derives init/sampling seeds)
``"buffer"``   —                        replay sampling
============== ======================== ==============================================

Because the training env is re-seeded at every episode from its episode number, the run
seed, the episode number and the actions applied since the episode's reset determine the
env's state at every step: a checkpoint records them (with every generator's state) and
determines the whole future of a run, whichever step it was taken at. Resuming restores the
env by replaying the episode's actions (``rtrl.training.episode``).
"""

from __future__ import annotations

import zlib

import numpy as np


def derive_seed(run_seed: int, stream: str, *index: int) -> int:
    """A 32-bit seed for ``stream`` (and optional indices), determined by ``run_seed``.

    Example:
        >>> derive_seed(0, "train", 3) == derive_seed(0, "train", 3)
        True
        >>> derive_seed(0, "train", 3) != derive_seed(0, "train", 4)
        True
    """
    if run_seed < 0:
        raise ValueError(f"seeds must be non-negative integers, got {run_seed!r}")
    # crc32 gives a stable integer per stream name (Python's hash() is salted per process).
    entropy = [int(run_seed), zlib.crc32(stream.encode()), *(int(i) for i in index)]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])
