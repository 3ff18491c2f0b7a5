"""Orders of points for coherent launches: Morton keys over a box, to be sorted by key.

A warp's threads then take neighbouring points, which take the same branches of the
distance solves (afm.Field(sort=...)). A module of its own: sorting compiles nothing else.
"""

import warp as wp

from .options import PLAIN

wp.set_module_options(PLAIN)


@wp.func
def spread_bits(x: int) -> int:
    """The low 10 bits of x spread to every third bit (a Morton code's axis)."""
    x = x & 0x3FF
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    x = (x | (x << 2)) & 0x09249249
    return x


MORTON_BITS = 30  # most bits of morton_order's keys (10 per axis)


@wp.kernel
def morton_order(points: wp.array(dtype=wp.vec3), lo: wp.vec3, scale: wp.vec3, top: int, keys: wp.array(dtype=wp.int32),
                 order: wp.array(dtype=wp.int32)):
    """Morton key of every point on a grid of top + 1 cells per axis (a power of 2 up to 1024;
    lo (m), scale = (top + 1) / extent (1/m); points beyond it on its faces) and the identity
    order, to be sorted by key."""
    i = wp.tid()
    g = wp.cw_mul(points[i] - lo, scale)
    c = wp.vec3i(0, 0, 0)
    for a in range(3):
        if g[a] > 0.0:
            c[a] = wp.min(int(g[a]), top)
    keys[i] = spread_bits(c[0]) | (spread_bits(c[1]) << 1) | (spread_bits(c[2]) << 2)
    order[i] = i
