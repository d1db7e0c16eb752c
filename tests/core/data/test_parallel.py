import itertools

import numpy as np

from core.data.parallel import default_workers, item_rng, ordered_map


def _square(x: int) -> int:
    return x * x


def test_ordered_map_keeps_order_in_process_and_across_workers():
    assert list(ordered_map(_square, range(6))) == [0, 1, 4, 9, 16, 25]
    assert list(ordered_map(_square, range(11), workers=2)) == [i * i for i in range(11)]


def test_ordered_map_stops_on_an_endless_input():
    first = list(itertools.islice(ordered_map(_square, itertools.count(), workers=2), 5))
    assert first == [0, 1, 4, 9, 16]


def test_item_rng_streams_are_per_item_and_reproducible():
    a = item_rng(3, 0).integers(1 << 30, size=4)
    assert np.array_equal(a, item_rng(3, 0).integers(1 << 30, size=4))
    assert not np.array_equal(a, item_rng(3, 1).integers(1 << 30, size=4))
    assert not np.array_equal(a, item_rng(4, 0).integers(1 << 30, size=4))
    assert default_workers() >= 1
