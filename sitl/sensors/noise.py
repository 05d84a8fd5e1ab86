"""Block-drawn Gaussian noise: one ``standard_normal`` call per few thousand samples instead of one per sample."""

from __future__ import annotations

import numpy as np

__all__ = ["GaussianBlock"]


class GaussianBlock:
    """Serves rows of i.i.d. N(0, 1) draws of width ``width`` (times ``scale`` per column if given) from blocks
    of ``block`` rows.

    The sequence of rows depends only on the generator's seed, ``width`` and ``block``: runs are reproducible.
    """

    def __init__(self, rng: np.random.Generator, width: int, block: int = 4096,
                 scale: tuple[float, ...] | None = None) -> None:
        self._rng = rng
        self._width = width
        self._block = block
        # optional per-column factor applied to the whole block (σ ⊙ N(0, 1): the same floats as scaling each
        # draw in Python, at a fraction of the cost)
        self._scale = None if scale is None else np.asarray(scale, dtype=float).reshape(width)
        self._rows: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._rows):
            block = self._rng.standard_normal((self._block, self._width))
            if self._scale is not None:
                block *= self._scale
            self._rows = block.tolist()
            self._i = 0
        row = self._rows[self._i]
        self._i += 1
        return row
