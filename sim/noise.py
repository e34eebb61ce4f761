"""Seeded random streams for per-step code: numpy draws in blocks, handed out one float at a time."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from itertools import chain

import numpy as np


def normal_stream(seed: int, block: int = 4096) -> Callable[[], float]:
    """A seeded source of standard normal draws, ~20x cheaper per draw than random.gauss."""
    rng = np.random.default_rng(seed)

    def blocks() -> Iterator[list[float]]:
        while True:
            yield rng.standard_normal(block).tolist()

    return chain.from_iterable(blocks()).__next__


def uniform_stream(seed: int, block: int = 1024) -> Callable[[], float]:
    """A seeded source of uniform draws in [0, 1)."""
    rng = np.random.default_rng(seed)

    def blocks() -> Iterator[list[float]]:
        while True:
            yield rng.random(block).tolist()

    return chain.from_iterable(blocks()).__next__
