"""Generated mesh obstacles: the shipped city block and terrain, and large test meshes.

Every generator is deterministic (a seeded RNG) and returns trimesh objects in metres,
z up. Regenerate the shipped files with::

    python -m afm.meshgen scenes/meshes        # writes city.glb and terrain.ply
"""

from __future__ import annotations

import os
import sys

import numpy as np

__all__ = ["city_block", "terrain", "terrain_height", "tessellated_box", "write_shipped"]

CITY_SEED = 7  # RNG seed of the shipped city block
CITY_LOTS = 6  # lots per side of the block grid
CITY_PITCH = 30.0  # m: lot spacing (a building plus its share of the streets)
CITY_TOWERS = ((1, 4, 55.0), (3, 2, 70.0), (4, 4, 40.0), (2, 1, 85.0))  # (lot i, lot j, height m)
TOWER_RADIUS = 8.0  # m
TOWER_SECTIONS = 24  # facets of a round tower
BASEMENT = 1.0  # m: buildings reach this far below the ground (z = 0), so none has an open base

TERRAIN_SIZE = 300.0  # m: side of the square terrain
TERRAIN_CELLS = 60  # grid cells per side of the heightfield
TERRAIN_FLOOR = -10.0  # m: bottom face of the closed terrain solid


def _box(lo, hi):
    import trimesh

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    b = trimesh.creation.box(extents=hi - lo)
    b.apply_translation(0.5 * (lo + hi))
    return b


def city_block(seed: int = CITY_SEED):
    """A city block: box buildings of mixed heights on a CITY_LOTS² grid, a few round towers
    and two open plazas, as a ``trimesh.Scene`` of one geometry per building (m, z up).

    The block covers [0, CITY_LOTS·CITY_PITCH]² with streets of at least 8 m between
    buildings; every building is a closed, outward-oriented solid from z = -BASEMENT.
    """
    import trimesh

    rng = np.random.default_rng(seed)
    towers = {(i, j): h for i, j, h in CITY_TOWERS}
    plazas = {(0, 3), (5, 1)}
    scene = trimesh.Scene()
    for i in range(CITY_LOTS):
        for j in range(CITY_LOTS):
            cx, cy = (i + 0.5) * CITY_PITCH, (j + 0.5) * CITY_PITCH
            if (i, j) in plazas:
                continue
            if (i, j) in towers:
                h = towers[(i, j)]
                t = trimesh.creation.cylinder(radius=TOWER_RADIUS, height=h + BASEMENT, sections=TOWER_SECTIONS)
                t.apply_translation([cx, cy, 0.5 * (h - BASEMENT)])
                scene.add_geometry(t, geom_name=f"tower_{i}_{j}")
                continue
            w, d = rng.uniform(12.0, 22.0, size=2)
            h = float(rng.choice([rng.uniform(6.0, 14.0), rng.uniform(14.0, 32.0)]))
            dx, dy = rng.uniform(-2.0, 2.0, size=2)
            lo = (cx + dx - w / 2, cy + dy - d / 2, -BASEMENT)
            hi = (cx + dx + w / 2, cy + dy + d / 2, h)
            scene.add_geometry(_box(lo, hi), geom_name=f"building_{i}_{j}")
    return scene


def terrain_height(x, y):
    """Height (m) of the shipped terrain at (x, y) m: rolling ground, three hills and a
    valley that winds across from x = 0 to x = TERRAIN_SIZE."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    s = TERRAIN_SIZE
    h = 6.0 + 3.0 * np.sin(x / 23.0) * np.cos(y / 31.0)
    for hx, hy, hh, hr in ((0.30 * s, 0.72 * s, 45.0, 38.0), (0.55 * s, 0.25 * s, 38.0, 34.0), (0.78 * s, 0.70 * s, 52.0, 40.0)):
        h = h + hh * np.exp(-((x - hx) ** 2 + (y - hy) ** 2) / (2 * hr**2))
    # a ridge across the middle with a valley cut through it
    ridge = 30.0 * np.exp(-((x - 0.5 * s) ** 2) / (2 * 22.0**2))
    valley_y = 0.5 * s + 30.0 * np.sin(x / 45.0)
    cut = np.exp(-((y - valley_y) ** 2) / (2 * 16.0**2))
    return h + ridge * (1.0 - 0.9 * cut) - 5.0 * cut


def terrain(cells: int = TERRAIN_CELLS, size: float = TERRAIN_SIZE, floor: float = TERRAIN_FLOOR, height=terrain_height):
    """A closed terrain solid: the heightfield ``height(x, y)`` on a ``cells``² grid over
    [0, size]² on top, vertical skirts and a flat bottom at z = ``floor`` (m), outward-oriented.

    Closed, so inside/outside (below/above ground) is exact; an open heightfield sheet is
    not (docs/meshes.md §2).
    """
    import trimesh

    n = cells + 1
    g = np.linspace(0.0, size, n)
    X, Y = np.meshgrid(g, g, indexing="ij")
    Z = height(X, Y)
    top = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    bot = top.copy()
    bot[:, 2] = floor
    verts = np.concatenate([top, bot])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]  # top, normal +z
    off = n * n
    faces += [np.stack([a + off, c + off, b + off], 1), np.stack([a + off, d + off, c + off], 1)]  # bottom, -z
    ring = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])  # boundary loop
    r0, r1 = ring, np.roll(ring, -1)
    faces += [np.stack([r0, r0 + off, r1], 1), np.stack([r1, r0 + off, r1 + off], 1)]  # skirts
    mesh = trimesh.Trimesh(verts, np.concatenate(faces), process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def tessellated_box(lo, hi, cells: int):
    """A closed box [lo, hi] (m) whose top face is a ``cells``² grid (2·cells² triangles);
    the other faces are two triangles each. For scale tests: distances are analytic."""
    import trimesh

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    n = cells + 1
    gx = np.linspace(lo[0], hi[0], n)
    gy = np.linspace(lo[1], hi[1], n)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    top = np.stack([X.ravel(), Y.ravel(), np.full(n * n, hi[2])], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    # the rest of the box: its four bottom corners, and fans from the top's boundary
    off = n * n
    bottom = np.array([[lo[0], lo[1], lo[2]], [hi[0], lo[1], lo[2]], [hi[0], hi[1], lo[2]], [lo[0], hi[1], lo[2]]])
    verts = np.concatenate([top, bottom])
    faces.append(np.array([[off, off + 2, off + 1], [off, off + 3, off + 2]]))
    sides = (
        (idx[:, 0], off + 0, off + 1),  # y = lo: top edge from x lo to hi
        (idx[-1, :], off + 1, off + 2),  # x = hi
        (idx[::-1, -1], off + 2, off + 3),  # y = hi
        (idx[0, ::-1], off + 3, off + 0),  # x = lo
    )
    for edge, c0, c1 in sides:
        e0, e1 = edge[:-1], edge[1:]
        faces.append(np.stack([e0, np.full_like(e0, c0), e1], 1))  # fan to the first bottom corner
        faces.append(np.array([[edge[-1], c0, c1]]))
    mesh = trimesh.Trimesh(verts, np.concatenate(faces), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def write_shipped(folder: str) -> list[str]:
    """Write the shipped meshes (city.glb, terrain.ply) into ``folder``; returns the paths."""
    os.makedirs(folder, exist_ok=True)
    city = os.path.join(folder, "city.glb")
    city_block().export(city)
    ter = os.path.join(folder, "terrain.ply")
    terrain().export(ter)
    return [city, ter]


if __name__ == "__main__":
    for p in write_shipped(sys.argv[1] if len(sys.argv) > 1 else os.path.join("scenes", "meshes")):
        print(p, os.path.getsize(p), "bytes")
