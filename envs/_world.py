"""The dynamic-obstacles world that the ``gridworld`` and ``crossing`` families share.

An N x N room (walls included), coordinates as minigrid's (``x`` to the right, ``y``
*downwards*), the four absolute moves ``{0: right, 1: up, 2: down, 3: left}``, obstacles drawn
uniformly over the interior (repetitions allowed) that each stay or step up/down/left/right
with probability 1/5, simultaneous moves, and the crash rule: a mover crashes when its target
cell equals an obstacle's new cell, or when it and an obstacle swap cells.

One implementation for both families, so that the two cannot drift apart: each family's
behaviour fingerprint (``dio-bench check --scenario``) keeps what this module does.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

#: agent action -> (dx, dy); 0 right, 1 up, 2 down, 3 left (y grows downwards)
ACTION_DELTAS = np.array([[1, 0], [0, -1], [0, 1], [-1, 0]], dtype=np.int64)
#: obstacle choices, each with probability 1/5: stay, up, down, left, right
OBSTACLE_DELTAS = np.array([[0, 0], [0, -1], [0, 1], [-1, 0], [1, 0]], dtype=np.int64)
#: side of the agent-centred observation window, and its radius
VIEW = 7
RADIUS = VIEW // 2


def interior(size: int, x: int, y: int) -> bool:
    """Is (x, y) inside the walls of a room of side ``size``?"""
    return 1 <= x <= size - 2 and 1 <= y <= size - 2


def sample_obstacles(rng: np.random.Generator, size: int, n: int,
                     exclude: Iterable[tuple[int, int]]) -> np.ndarray:
    """``n`` obstacles' cells, ``(n, 2)`` of (x, y), uniform over the interior cells except
    ``exclude`` (starts and goals), repetitions allowed."""
    m = size - 2
    cells = np.arange(m * m)
    taken = sorted({(int(y) - 1) * m + (int(x) - 1) for x, y in exclude})
    free = cells[~np.isin(cells, taken)]
    idx = free[rng.integers(0, len(free), size=n)]
    return np.stack([idx % m + 1, idx // m + 1], axis=1).astype(np.int64)


def no_obstacle_mask(size: int, goals: Iterable[tuple[int, int]]) -> np.ndarray:
    """``[x, y]`` -> True where an obstacle cannot go: the walls and the goal cells."""
    mask = np.zeros((size, size), dtype=bool)
    mask[[0, -1], :] = mask[:, [0, -1]] = True
    for gx, gy in goals:
        mask[int(gx), int(gy)] = True
    return mask


def move_obstacles(rng: np.random.Generator, obstacles: np.ndarray,
                   blocked: np.ndarray) -> np.ndarray:
    """Every obstacle's next cell: its own random choice of :data:`OBSTACLE_DELTAS`; a step into
    a ``blocked`` cell (:func:`no_obstacle_mask`) stays put."""
    new = obstacles + OBSTACLE_DELTAS[rng.integers(0, 5, size=len(obstacles))]
    stay = blocked[new[:, 0], new[:, 1]]  # one step from the interior: never off the mask
    new[stay] = obstacles[stay]
    return new


def crashes(obstacles: np.ndarray, moved: np.ndarray, here: tuple[int, int],
            target: tuple[int, int]) -> bool:
    """Does a mover from ``here`` to ``target`` crash into obstacles moving from
    ``obstacles`` to ``moved``: the same new cell, or a swap?"""
    (ax, ay), (tx, ty) = here, target
    same = (moved[:, 0] == tx) & (moved[:, 1] == ty)
    swap = ((obstacles[:, 0] == tx) & (obstacles[:, 1] == ty)
            & (moved[:, 0] == ax) & (moved[:, 1] == ay))
    return bool(same.any() or swap.any())


def obstacle_facts(obstacles: np.ndarray, x: int, y: int, radius: int) -> list[str]:
    """``obstacle(DX,DY,K).`` for every obstacle within Manhattan distance ``radius`` of
    (x, y), relative to it; obstacles sharing a cell get distinct K = 1..count, so that each
    keeps its own independent move in the rule pack."""
    if not len(obstacles):
        return []
    rel = obstacles - (x, y)
    near = rel[np.abs(rel).sum(axis=1) <= radius].tolist()
    counts: dict[tuple[int, int], int] = {}
    facts = []
    for ox, oy in sorted(map(tuple, near)):
        counts[ox, oy] = k = counts.get((ox, oy), 0) + 1
        facts.append(f"obstacle({ox},{oy},{k}).")
    return facts


def window_counts(cells: np.ndarray, x: int, y: int) -> np.ndarray:
    """How many of ``cells`` fall in each cell of the VIEW x VIEW window centred on (x, y)
    (only the cells near it are counted: a step of a large room touches its window only)."""
    counts = np.zeros((VIEW, VIEW), dtype=np.int64)
    if len(cells):
        d = cells - (x - RADIUS, y - RADIUS)
        near = d[((d >= 0) & (d < VIEW)).all(axis=1)]
        if len(near):
            np.add.at(counts, (near[:, 1], near[:, 0]), 1)
    return counts


def padded_walls(size: int) -> np.ndarray:
    """The wall layer padded by the view radius, indexed ``[y + RADIUS, x + RADIUS]`` (cells
    outside the grid count as wall), so that a window is one slice."""
    p = size + 2 * RADIUS
    walls = np.ones((p, p), dtype=np.float32)
    walls[RADIUS + 1:RADIUS + size - 1, RADIUS + 1:RADIUS + size - 1] = 0.0
    return walls


def padded_counts(size: int, cells: np.ndarray) -> np.ndarray:
    """How many of ``cells`` ((k, 2) of (x, y)) are in each cell, padded like
    :func:`padded_walls` (one layer for many windows: the crossing's agents)."""
    p = size + 2 * RADIUS
    counts = np.zeros((p, p), dtype=np.int64)
    if len(cells):
        np.add.at(counts, (cells[:, 1] + RADIUS, cells[:, 0] + RADIUS), 1)
    return counts


def window(layer: np.ndarray, x: int, y: int) -> np.ndarray:
    """The VIEW x VIEW window of a padded layer centred on (x, y)."""
    return layer[y:y + VIEW, x:x + VIEW]
