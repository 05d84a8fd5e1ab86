"""Block-drawn Gaussian noise: one ``standard_normal`` call per few thousand samples instead of one per sample."""

from __future__ import annotations

import numpy as np

__all__ = ["GaussianBlock"]


class GaussianBlock:
    """Serves rows of i.i.d. N(0, 1) draws of width ``width`` (times ``scale`` per column if given) from blocks
    of ``block`` rows.

    The sequence of rows depends only on the generator's seed, ``width`` and ``block``: runs are reproducible.
    Python callers take rows as float lists (:meth:`next`); the compiled kernels read the block array ``arr``
    at the row index :meth:`take` returns (the same floats). A block is drawn when the first row of it is needed.
    """

    def __init__(self, rng: np.random.Generator, width: int, block: int = 4096,
                 scale: tuple[float, ...] | None = None) -> None:
        self._rng = rng
        self._width = width
        self._block = block
        # optional per-column factor applied to the whole block (σ ⊙ N(0, 1): the same floats as scaling each
        # draw in Python, at a fraction of the cost)
        self._scale = None if scale is None else np.asarray(scale, dtype=float).reshape(width)
        #: the current block, refilled in place (its identity never changes: kernels may keep a reference)
        self.arr = np.zeros((block, width))
        self._rows: list[list[float]] | None = None
        self._i = block  # used up: the first row draws the first block

    def _refill(self) -> None:
        self._rng.standard_normal(out=self.arr)
        if self._scale is not None:
            self.arr *= self._scale
        self._rows = None

    def take(self) -> int:
        """The index in ``arr`` of the next row (drawing the next block when this one is used up)."""
        i = self._i
        if i >= self._block:
            self._refill()
            i = 0
        self._i = i + 1
        return i

    def next(self) -> list[float]:
        i = self._i
        if i >= self._block:
            self._refill()
            i = 0
        self._i = i + 1
        rows = self._rows
        if rows is None:
            rows = self._rows = self.arr.tolist()
        return rows[i]
