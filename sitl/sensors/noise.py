"""Block-drawn Gaussian noise: one ``standard_normal`` call per few thousand samples instead of one per sample."""

from __future__ import annotations

import numpy as np

__all__ = ["GaussianBlock"]


class GaussianBlock:
    """Serves rows of i.i.d. N(0, 1) draws of width ``width`` from blocks of ``block`` rows.

    The sequence of rows depends only on the generator's seed, ``width`` and ``block``: runs are reproducible.
    """

    def __init__(self, rng: np.random.Generator, width: int, block: int = 4096) -> None:
        self._rng = rng
        self._width = width
        self._block = block
        self._rows: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._rows):
            self._rows = self._rng.standard_normal((self._block, self._width)).tolist()
            self._i = 0
        row = self._rows[self._i]
        self._i += 1
        return row
