"""Seeding python, numpy and torch from one seed."""

from __future__ import annotations

import os
import random

import numpy as np
import torch

MAX_SEED: int = 2**32 - 1
"""The largest seed numpy accepts."""


def random_seed() -> int:
    """A fresh seed from OS entropy (independent of the seeded RNGs)."""
    return random.SystemRandom().randint(0, 2**31 - 1)


def set_seed(seed: int) -> int:
    """Seed python, numpy and torch (CPU and CUDA); ``-1`` draws a random seed. Returns the seed."""
    if seed == -1:
        seed = random_seed()
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or not 0 <= seed <= MAX_SEED:
        raise ValueError(f"Seed must be -1 (random) or an integer in [0, {MAX_SEED}], got {seed!r}.")
    seed = int(seed)
    random.seed(seed)
    np.random.seed(seed)
    os.environ["PYTHONHASHSEED"] = str(seed)
    torch.manual_seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)
    return seed
