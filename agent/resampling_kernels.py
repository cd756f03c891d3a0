"""Compiled twin of KLD-sampling's sizing (agent/resampling.py, `_kld_prefix`; Fox 2003).

`kld_prefix_size` walks the random-order draws once, counts the occupied (x, y, yaw) bins with a
hash set, and stops at the first n that is enough: O(n) instead of numpy's sort of every draw's bin
code (np.unique), and it looks at no draw after n. The bin of a draw is floor(pose / bin size) as
numpy computes it, and the bound per bin count k comes from the caller's table (the numpy path's
own expression, `kld_bounds`), so the answer is the numpy path's, integer for integer
(tests/test_particle_filter.py). Built ahead of time with the ray cast (agent/facade_aot.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_HASH_X, _HASH_Y, _HASH_YAW = 73856093, 19349663, 83492791


@njit(cache=True, error_model="numpy")
def kld_prefix_size(particles, order, bin_size, bounds, n_min, n_draws):
    """The smallest n <= n_draws with n >= n_min and n >= bounds[k], k = occupied bins of the
    draws particles[order[:n]]; -1 if there is none."""
    capacity = 16
    while capacity < 2 * n_draws:
        capacity *= 2
    mask = capacity - 1
    slots = np.full(capacity, -1, np.int64)  # hash slot -> row of `keys`
    keys = np.empty((max(n_draws, 1), 3), np.int64)
    k = 0
    for i in range(n_draws):
        row = order[i]
        kx = np.int64(np.floor(particles[row, 0] / bin_size[0]))
        ky = np.int64(np.floor(particles[row, 1] / bin_size[1]))
        kyaw = np.int64(np.floor(particles[row, 2] / bin_size[2]))
        slot = ((kx * _HASH_X) ^ (ky * _HASH_Y) ^ (kyaw * _HASH_YAW)) & mask
        while True:
            seen = slots[slot]
            if seen < 0:  # a new bin
                slots[slot] = k
                keys[k, 0] = kx
                keys[k, 1] = ky
                keys[k, 2] = kyaw
                k += 1
                break
            if keys[seen, 0] == kx and keys[seen, 1] == ky and keys[seen, 2] == kyaw:
                break
            slot = (slot + 1) & mask
        n = i + 1
        if n >= n_min and n >= bounds[k]:
            return n
    return -1
