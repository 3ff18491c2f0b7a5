"""Mesh obstacles: triangle meshes (OBJ, STL, PLY, GLB) loaded with trimesh, checked, and
uploaded as ``wp.Mesh`` on each device. The method is in docs/meshes.md.

>>> import afm
>>> city = afm.load_mesh("scenes/meshes/city.glb")            # one obstacle, m
>>> city.sign_method, city.watertight, city.length_scale
>>> r = afm.mesh_closest_points([[10.0, 5.0, 2.0]], [city])     # (N, M) distances, normals
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .device import init, pair_buffers, resolve_device
from .kernels import mesh as _km
from .scene import SceneError, _vec3, is_real, is_sequence

__all__ = ["MeshObstacle", "MeshClosestResult", "load_mesh", "mesh_closest_points", "mesh_arrays", "MESH_FORMATS", "SIGN_METHODS", "UP_AXES"]

MESH_FORMATS = ("obj", "stl", "ply", "glb")  # file types read (a GLB scene is concatenated)
SIGN_METHODS = ("auto", "winding_number", "parity")  # "auto": chosen from the mesh (docs/meshes.md §2)
UP_AXES = ("z", "y")  # the file's up axis: "y" (glTF's convention) is turned to afm's z up
LENGTH_FLOOR = 1.0e-3  # the default length scale is at least this × the largest extent
_SIGN_CODE = {"winding_number": 0, "parity": 1}  # kernels/mesh.py SIGN_WINDING, SIGN_PARITY


def _faces_area(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


@dataclass(frozen=True, eq=False)
class MeshObstacle:
    """A triangle-mesh obstacle in the world frame (m).

    vertices (V, 3) m; faces (F, 3) vertex indices, counter-clockwise seen from outside;
    name; source (the file, or "<arrays>"); sign: "auto", "winding_number" or "parity";
    length_scale: L (m) of the "ifds" Γ-equivalent, default half the smallest extent of the
    bounding box. Build with :meth:`from_arrays` or :func:`load_mesh`, which merge duplicate
    vertices and orient a closed mesh outward. Derived: ``watertight``, ``winding_consistent``,
    ``sign_method`` (the one used) and ``length_scale``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = ""
    source: str = "<arrays>"
    sign: str = "auto"
    length_scale: float | None = None
    watertight: bool = field(init=False)
    winding_consistent: bool = field(init=False)
    sign_method: str = field(init=False)
    _device_meshes: dict = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self):
        if self.name is None:
            object.__setattr__(self, "name", "")
        if not isinstance(self.name, str):
            raise SceneError(f"mesh {self.source}", "name", self.name, "a string")
        w = f"mesh {self.name or self.source}"
        try:
            v, f = np.asarray(self.vertices), np.asarray(self.faces)
        except (TypeError, ValueError):  # ragged nesting
            raise SceneError(w, "vertices and faces", "ragged nested lists", "arrays of shape (V, 3) and (F, 3)") from None
        if not (np.issubdtype(v.dtype, np.integer) or np.issubdtype(v.dtype, np.floating)):
            raise SceneError(w, "vertices", f"dtype {v.dtype}", "real vertex coordinates (m)")
        v = v.astype(np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise SceneError(w, "vertices", f"shape {v.shape}", "an array of shape (V, 3), V ≥ 3")
        bad = ~np.isfinite(v).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise SceneError(w, "vertices", f"vertex {i} = {v[i].tolist()} ({int(bad.sum())} such)", "finite vertex coordinates (m)")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
            raise SceneError(w, "faces", f"shape {f.shape}, dtype {f.dtype}", "an integer array of shape (F, 3), F ≥ 1: a mesh with triangles")
        if f.min() < 0 or f.max() >= len(v):
            raise SceneError(w, "faces", f"indices {int(f.min())}..{int(f.max())}", f"vertex indices in 0..{len(v) - 1}")
        if self.sign not in SIGN_METHODS:
            raise SceneError(w, "sign", self.sign, f"one of {', '.join(SIGN_METHODS)}")
        f = f.astype(np.int32)
        if not (_faces_area(v, f) > 0.0).any():
            raise SceneError(w, "faces", f"{len(f)} triangles, all of zero area", "a mesh with at least one non-degenerate triangle")
        import trimesh

        tm = trimesh.Trimesh(v, f, process=True)  # merges duplicate vertices (STL is a triangle soup)
        watertight = bool(tm.is_watertight)
        consistent = bool(tm.is_winding_consistent)
        v = np.asarray(tm.vertices, dtype=np.float64)
        f = np.asarray(tm.faces, dtype=np.int32)
        if watertight and consistent and tm.volume < 0.0:
            f = np.ascontiguousarray(f[:, ::-1])  # a closed mesh turned inside out: orient it outward
        method = self.sign
        if method == "auto":
            method = "winding_number" if consistent or not watertight else "parity"
            if not watertight and not consistent:
                warnings.warn(
                    f"{w}: open and inconsistently oriented; inside/outside (winding number) is unreliable",
                    stacklevel=3,
                )
        ext = v.max(axis=0) - v.min(axis=0)
        if self.length_scale is None:
            length = max(0.5 * float(ext.min()), LENGTH_FLOOR * float(ext.max()))
        else:
            ls = self.length_scale
            if not is_real(ls) or not np.isfinite(ls) or ls <= 0:
                raise SceneError(w, "length_scale", ls, "a positive finite number (m)")
            length = float(ls)
        if not length > 0.0:
            raise SceneError(w, "vertices", f"extent {ext.tolist()}", "a mesh of non-zero size")
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "length_scale", length)
        object.__setattr__(self, "watertight", watertight)
        object.__setattr__(self, "winding_consistent", consistent)
        object.__setattr__(self, "sign_method", method)

    @classmethod
    def from_arrays(cls, vertices, faces, *, name: str = "", sign: str = "auto", length_scale: float | None = None) -> "MeshObstacle":
        """A mesh obstacle from vertex (V, 3) m and face (F, 3) arrays."""
        return cls(vertices, faces, name, "<arrays>", sign, length_scale)

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_device_meshes"] = {}  # wp.Mesh handles do not travel
        return state

    @property
    def triangle_count(self) -> int:
        return int(self.faces.shape[0])

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (min, max) of the vertices (m)."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    @property
    def center(self) -> np.ndarray:
        lo, hi = self.bounds
        return 0.5 * (lo + hi)

    @property
    def bounding_radius(self) -> float:
        """Radius (m) of a sphere about :attr:`center` that holds the mesh."""
        return float(np.linalg.norm(self.vertices - self.center, axis=1).max())

    def row(self) -> np.ndarray:
        """The kernel row: [L, sign code] (kernels/mesh.py)."""
        return np.array([self.length_scale, _SIGN_CODE[self.sign_method]], dtype=np.float64)

    def to_trimesh(self):
        """The mesh as a ``trimesh.Trimesh`` (a copy)."""
        import trimesh

        return trimesh.Trimesh(np.array(self.vertices), np.array(self.faces), process=False)

    def device_mesh(self, device: str | None = None) -> wp.Mesh:
        """The ``wp.Mesh`` of this obstacle on ``device``, built once and kept."""
        init()
        dev = resolve_device(device)
        m = self._device_meshes.get(dev)
        if m is None:
            pts = wp.array(self.vertices.astype(np.float32), dtype=wp.vec3, device=dev)
            idx = wp.array(self.faces.astype(np.int32).ravel(), dtype=wp.int32, device=dev)
            m = wp.Mesh(points=pts, indices=idx, support_winding_number=self.sign_method == "winding_number")
            self._device_meshes[dev] = m
        return m


def mesh_arrays(meshes, device: str) -> tuple[wp.array, wp.array, int]:
    """Kernel arguments for mesh obstacles: ids (M,) uint64, rows (M, 2) float32 and M.

    With no meshes, arrays of one unused entry (kernels take M = 0).
    """
    meshes = tuple(meshes)
    if not meshes:
        return wp.zeros(1, dtype=wp.uint64, device=device), wp.zeros((1, _km.MESH_COLUMNS), dtype=float, device=device), 0
    ids = np.array([m.device_mesh(device).id for m in meshes], dtype=np.uint64)
    rows = np.stack([m.row() for m in meshes]).astype(np.float32)
    return wp.array(ids, dtype=wp.uint64, device=device), wp.array(rows, dtype=float, device=device), len(meshes)


def _up_matrix(up: str) -> np.ndarray:
    if up == "y":  # glTF: x right, y up, z toward the viewer  →  afm: x, y = -z, z = y
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    return np.eye(3)


def load_mesh(
    path: str | os.PathLike,
    *,
    name: str = "",
    scale=1.0,
    offset=(0.0, 0.0, 0.0),
    up: str = "z",
    sign: str = "auto",
    length_scale: float | None = None,
    where: str | None = None,
) -> MeshObstacle:
    """Read a mesh file (OBJ, STL, PLY or GLB) into a :class:`MeshObstacle`.

    Vertices become ``R_up (scale · x) + offset`` (m); ``scale`` is a positive number or 3
    positive numbers; a GLB scene's geometry is concatenated with its node transforms.
    Every problem raises one :class:`SceneError` naming the file (``where`` prefixes it).
    """
    import trimesh

    if not isinstance(path, (str, bytes, os.PathLike)):
        raise SceneError(where or f"mesh {name or repr(path)}", "file", path, "the path (str or os.PathLike) of a mesh file")
    path = os.fsdecode(path)
    w = where or f"mesh {name or path}"
    kinds = "an existing mesh file (" + ", ".join(x.upper() for x in MESH_FORMATS) + ")"
    if not os.path.isfile(path):
        raise SceneError(w, "file", path, kinds)
    ext = os.path.splitext(path)[1].lower().lstrip(".")
    if ext not in MESH_FORMATS:
        raise SceneError(w, "file", path, f"a file ending in one of .{', .'.join(MESH_FORMATS)}")
    if up not in UP_AXES:
        raise SceneError(w, "up", up, f"one of {', '.join(UP_AXES)}")
    items = list(scale) if isinstance(scale, (list, tuple)) or np.ndim(scale) == 1 else [scale]
    sv = None
    if len(items) in (1, 3) and all(is_real(x) for x in items):
        sv = np.broadcast_to(np.asarray(items, dtype=np.float64), (3,)).copy()
    if sv is None or not np.isfinite(sv).all() or (sv <= 0).any():
        raise SceneError(w, "scale", scale, "a positive finite number, or 3 of them [sx, sy, sz]")
    off = np.asarray(_vec3(w, "offset", offset))
    if os.path.getsize(path) == 0:
        raise SceneError(w, "file", path, f"a non-empty {ext.upper()} mesh file (this one has 0 bytes)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(path, file_type=ext, process=False)
    except Exception as err:  # trimesh raises many kinds on a malformed file
        raise SceneError(w, "file", path, f"a readable {ext.upper()} mesh (trimesh: {type(err).__name__}: {err})") from None
    if isinstance(loaded, trimesh.Scene):
        parts = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        loaded = trimesh.util.concatenate(parts) if parts else None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0 or len(loaded.vertices) == 0:
        got = "no geometry" if loaded is None else f"a {type(loaded).__name__} with no triangles"
        raise SceneError(w, "file", path, f"a {ext.upper()} file holding a triangle mesh (found {got})")
    v = np.asarray(loaded.vertices, dtype=np.float64)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise SceneError(w, "file", path, f"finite vertex coordinates (vertex {i} is {v[i].tolist()}; {int(bad.sum())} non-finite)")
    v = (v * sv) @ _up_matrix(up).T + off
    try:
        return MeshObstacle(v, np.asarray(loaded.faces), name, path, sign, length_scale)
    except SceneError as err:
        raise SceneError(w, err.field, err.value, f"{err.expected} (in file {path})") from None


@dataclass(frozen=True)
class MeshClosestResult:
    """Per (point, mesh): closest point ``q`` (N, M, 3) m, ``dist`` D* (N, M) m, ``signed``
    (N, M) m (negative inside), unit outward ``normal`` (N, M, 3), horizontal unit tangent
    ``fu`` = ẑ × n / |ẑ × n| (N, M, 3; 0 where n is vertical), closest ``face`` (N, M)."""

    q: np.ndarray
    dist: np.ndarray
    signed: np.ndarray
    normal: np.ndarray
    fu: np.ndarray
    face: np.ndarray

    @property
    def inside(self) -> np.ndarray:
        return self.signed < 0.0


def mesh_closest_points(points, meshes, *, device: str | None = None) -> MeshClosestResult:
    """Closest point, signed distance and normal of every point (N, 3) m on every mesh obstacle.

    ``meshes``: a sequence of :class:`MeshObstacle` (or a Scene: its meshes).
    """
    from .field import check_points

    init()
    dev = resolve_device(device)
    pts = check_points(points)
    if isinstance(meshes, MeshObstacle):
        meshes = (meshes,)
    meshes = getattr(meshes, "meshes", meshes)
    if not is_sequence(meshes):
        raise TypeError(f"expected a MeshObstacle, a sequence of them or a Scene for meshes, but got {type(meshes).__name__}")
    meshes = tuple(meshes)
    for i, m in enumerate(meshes):
        if not isinstance(m, MeshObstacle):
            raise TypeError(f"expected MeshObstacle for meshes[{i}], but got {type(m).__name__}")
    n, k = pts.shape[0], len(meshes)
    shape2 = (n, k)
    outs = pair_buffers(n, k, dev)
    if n and k:
        ids, rows, _ = mesh_arrays(meshes, dev)
        wp.launch(
            _km.find_mesh_closest,
            dim=shape2,
            inputs=[wp.array(pts.astype(np.float32), dtype=wp.vec3, device=dev), ids, rows],
            outputs=outs,
            device=dev,
        )
    q, d, s, nrm, fu, face = (o.numpy() for o in outs)
    return MeshClosestResult(q, d, s, nrm, fu, face)
