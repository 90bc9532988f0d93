"""A graph of named frames joined by rigid transforms; answers ``T_a_b`` for any connected pair.

Example::

    g = FrameGraph()
    g.add("world", "cam0", T_world_cam0)
    g.add("world", "base", T_world_base)
    T_base_cam0 = g.get("base", "cam0")
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r.core.errors import ConfigError
from transforms.rigid import invert, validate_rigid


class FrameGraph:
    """Named frames and the rigid transforms between them (undirected, both directions stored)."""

    def __init__(self) -> None:
        self._edges: dict[str, dict[str, NDArray[np.float64]]] = {}

    @property
    def frames(self) -> list[str]:
        """All frame names, sorted."""
        return sorted(self._edges)

    def add(self, a: str, b: str, T_a_b: ArrayLike) -> None:
        """Store ``T_a_b`` (points in ``b`` -> ``a``); replaces an existing edge between them."""
        if a == b:
            raise ConfigError(f"frame graph: cannot add a transform from frame '{a}' to itself")
        T = validate_rigid(T_a_b, name=f"T_{a}_{b}")
        self._edges.setdefault(a, {})[b] = T
        self._edges.setdefault(b, {})[a] = invert(T)

    def has(self, frame: str) -> bool:
        """True if ``frame`` is known."""
        return frame in self._edges

    def path(self, a: str, b: str) -> list[str]:
        """Frames on the shortest chain from ``a`` to ``b`` (inclusive)."""
        for f in (a, b):
            if f not in self._edges:
                known = ", ".join(self.frames) or "none"
                raise ConfigError(f"frame graph: unknown frame '{f}' (known frames: {known})")
        prev: dict[str, str | None] = {a: None}
        queue = deque([a])
        while queue:
            cur = queue.popleft()
            if cur == b:
                break
            for nxt in self._edges[cur]:
                if nxt not in prev:
                    prev[nxt] = cur
                    queue.append(nxt)
        if b not in prev:
            raise ConfigError(f"frame graph: frame '{b}' is not connected to frame '{a}'")
        chain = [b]
        while chain[-1] != a:
            chain.append(prev[chain[-1]])  # type: ignore[arg-type]
        return chain[::-1]

    def get(self, a: str, b: str) -> NDArray[np.float64]:
        """``T_a_b`` through the shortest chain of stored transforms."""
        chain = self.path(a, b)
        T = np.eye(4)
        for x, y in zip(chain[:-1], chain[1:]):
            T = T @ self._edges[x][y]
        return T
