"""Initial placement: non-overlapping objects inside the placement area, seeded."""

import numpy as np

import asp
from asp.objects import sample_placement


def test_1000_placements_of_8_blocks_do_not_overlap_and_lie_in_the_area() -> None:
    spec = asp.scene.blocks(num_objects=8)
    rng = np.random.default_rng(0)
    r = spec.objects[0].radius
    lo, hi = spec.table.area_low[:2], spec.table.area_high[:2]
    for _ in range(1000):
        xy, yaw = sample_placement(spec, rng)
        assert xy.shape == (8, 2) and yaw.shape == (8,)
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(8) * 10
        assert d.min() >= 2 * r
        assert (xy - r >= lo - 1e-9).all() and (xy + r <= hi + 1e-9).all()


def test_placement_is_reproducible() -> None:
    spec = asp.scene.blocks(num_objects=3)
    a = sample_placement(spec, np.random.default_rng(5))
    b = sample_placement(spec, np.random.default_rng(5))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
