"""Object sets and seeded, non-overlapping initial placement inside the placement area."""

from __future__ import annotations

import numpy as np

from asp.scene import SceneSpec


def _overlaps(xy: np.ndarray, radii: np.ndarray, i: int) -> bool:
    d = np.linalg.norm(xy[:i] - xy[i], axis=-1)
    return bool((d < radii[:i] + radii[i]).any())


def sample_placement(spec: SceneSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Object (x, y) centres (K, 2) and yaws (K,) in the placement area, bounding circles apart.

    As robogym: grid cells sized by the largest object, shuffled, one object per cell with
    jitter; if the grid has too few cells, rejection sampling (20 tries an object, 100 restarts).
    """
    t = spec.table
    radii = np.array([o.radius for o in spec.objects])
    k, r = len(radii), radii.max()
    low, high = t.area_low[:2], t.area_high[:2]
    counts = np.floor((high - low) / (2 * r * 1.05)).astype(int)
    yaw = rng.uniform(-np.pi, np.pi, size=k)
    if counts.prod() >= k:
        size = (high - low) / counts
        cells = rng.permutation(counts.prod())[:k]
        corner = low + np.stack([cells // counts[1], cells % counts[1]], -1) * size
        xy = corner + r + rng.uniform(0, 1, size=(k, 2)) * (size - 2 * r)
        return xy, yaw
    low, high = low + r, high - r
    for _ in range(100):
        xy = np.zeros((k, 2))
        for i in range(k):
            for _ in range(20):
                xy[i] = rng.uniform(low, high)
                if not _overlaps(xy, radii, i):
                    break
            else:
                break
        else:
            return xy, yaw
    raise ValueError(f"could not place {k} objects without overlap in the placement area")
