"""Jittered copies of named Push-L starts: a validation set around a fixed evaluation set.

The 12 configurations of ``fixtures/eval/closed_loop_12.json`` are hand-picked hard starts,
judged once each; choosing anything on them fits the evaluation set. Jittered copies (each
start moved by a few units and degrees) ask the same questions with 10x the episodes and
none of the 12 exact starts, so a lever aimed at that target can be screened on them
(``benchmarks/hard_starts.py``) and the 12 judged after.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: default jitter half-widths: block position (sim units), block angle (rad), pusher position (sim units)
BLOCK_JITTER, ANGLE_JITTER, PUSHER_JITTER = 15.0, 0.2, 20.0
#: coordinates of the block and pusher positions are kept inside [lo, hi] sim units after the jitter
POSITION_RANGE = (60.0, 452.0)


def jittered_starts(
    named: Sequence[tuple[str, ArrayLike]],
    copies: int,
    seed: int,
    block: float = BLOCK_JITTER,
    angle: float = ANGLE_JITTER,
    pusher: float = PUSHER_JITTER,
) -> list[tuple[str, NDArray[np.float64]]]:
    """``copies`` jittered copies of each named start (8,) ``[u0, v0, theta0, u1, v1, theta1,
    agent_u, agent_v]`` (sim units, rad), named ``"<name> #<k>"``, in input order.

    One ``RandomState(seed)`` stream, per copy in order: the four block coordinates moved by
    U(-block, block), the two angles by U(-angle, angle), the pusher by U(-pusher, pusher);
    positions then clipped to :data:`POSITION_RANGE` and everything rounded to 3 decimals.

    Raises ValueError for ``copies`` < 1, a negative or non-finite half-width, or a start
    that is not 8 finite numbers (the message names it)."""
    if int(copies) != copies or copies < 1:
        raise ValueError(f"jittered_starts: copies = {copies!r}, expected an integer >= 1")
    for what, v in (("block", block), ("angle", angle), ("pusher", pusher)):
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"jittered_starts: {what} half-width {v!r}, expected a finite number >= 0")
    rs = np.random.RandomState(int(seed))
    pos = [0, 1, 3, 4, 6, 7]
    out: list[tuple[str, NDArray[np.float64]]] = []
    for name, state in named:
        base = np.asarray(state, dtype=float)
        if base.shape != (8,) or not np.all(np.isfinite(base)):
            raise ValueError(f"jittered_starts: start {name!r} must be 8 finite numbers, got {np.shape(state)}")
        for k in range(int(copies)):
            s = base.copy()
            s[[0, 1, 3, 4]] += rs.uniform(-block, block, 4)
            s[[2, 5]] += rs.uniform(-angle, angle, 2)
            s[[6, 7]] += rs.uniform(-pusher, pusher, 2)
            s[pos] = np.clip(s[pos], *POSITION_RANGE)
            out.append((f"{name} #{k}", s.round(3)))
    return out
