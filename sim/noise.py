"""Seeded random streams for per-step code: numpy draws in blocks, handed out one float at a time."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from itertools import chain

import numpy as np


def _stream(seed: int, draw: Callable[[np.random.Generator, int], np.ndarray], block: int) -> Callable[[], float]:
    rng = np.random.default_rng(seed)

    def blocks() -> Iterator[list[float]]:
        while True:
            yield draw(rng, block).tolist()

    return chain.from_iterable(blocks()).__next__


def normal_stream(seed: int, block: int = 4096) -> Callable[[], float]:
    """Standard normal draws, ~20x cheaper per draw than random.gauss."""
    return _stream(seed, lambda rng, n: rng.standard_normal(n), block)


def uniform_stream(seed: int, block: int = 1024) -> Callable[[], float]:
    """Uniform draws in [0, 1)."""
    return _stream(seed, lambda rng, n: rng.random(n), block)
