"""Triangle-mesh obstacles on the device: closest point, signed distance, normal, tangent.

A mesh obstacle is a ``wp.Mesh`` (its id, a uint64) plus one row of a float32 array
(M, MESH_COLUMNS): its length scale L (m) and its sign method. The closest point comes from
Warp's BVH query; the sign (inside/outside) from the generalised winding number or from ray
parity, chosen per mesh on the host (docs/meshes.md §2). Lengths in metres, world frame.
"""

import warp as wp

from .options import PLAIN

wp.set_module_options(PLAIN)

MESH_COL_LENGTH = 0  # length scale L (m) of the "ifds" Γ-equivalent and of tolerances
MESH_COL_SIGN = 1  # sign method: SIGN_WINDING or SIGN_PARITY
MESH_COLUMNS = 2  # floats per mesh row

SIGN_WINDING = wp.constant(0)  # generalised winding number ≥ 1/2 means inside
SIGN_PARITY = wp.constant(1)  # an odd number of crossings along most of PARITY_RAYS rays means inside

MESH_MAX_DIST = 1.0e6  # m: farthest closest point a query looks for (a miss counts as no face)
WINDING_ACCURACY = 2.0  # β of Warp's fast winding number (its default; larger is more exact)
WINDING_THRESHOLD = 0.5  # winding number above which a point is inside
PARITY_RAYS = 3  # rays of the parity vote (odd: no ties)
PARITY_PERTURBATION = 0.1  # spread of the parity rays' directions about (1, 1, 1)
MESH_NORMAL_EPS = 1.0e-6  # below this × L from the surface the normal is the face normal
BARY_EPS = 1.0e-6  # barycentric coordinates above this: Q* lies inside its face, not on an edge
MESH_TANGENT_EPS = 1.0e-6  # |ẑ × n| below this: n is vertical, the tangent is 0
MESH_FAR = 1.0e30  # m: signed distance reported where no face was found


@wp.struct
class MeshClosest:
    """Closest surface point of one (point, mesh) pair (world frame, m)."""

    q: wp.vec3  # closest surface point Q*
    dist: float  # D* = |x - Q*| (m)
    sdist: float  # +D* outside, -D* inside (MESH_FAR where no face was found)
    normal: wp.vec3  # unit outward normal
    face: int  # closest face (-1 where none was found)


@wp.func
def mesh_closest(mesh: wp.uint64, length: float, sign_method: int, p: wp.vec3) -> MeshClosest:
    """Closest point, signed distance and outward normal of mesh ``mesh`` at world point p.

    The normal is (x - Q*)/D* outside, (Q* - x)/D* inside (the face normal, so oriented,
    where Q* lies inside a face), and the face normal within MESH_NORMAL_EPS·L of the
    surface (docs/meshes.md §3).
    """
    c = MeshClosest()
    c.q = p
    c.dist = MESH_FAR
    c.sdist = MESH_FAR
    c.normal = wp.vec3(0.0, 0.0, 1.0)
    c.face = -1
    found = bool(False)
    face = int(0)
    bu = float(0.0)
    bv = float(0.0)
    sign = float(1.0)
    if sign_method == SIGN_PARITY:
        r = wp.mesh_query_point_sign_parity(mesh, p, MESH_MAX_DIST, PARITY_RAYS, PARITY_PERTURBATION)
        found = r.result
        face = r.face
        bu = r.u
        bv = r.v
        sign = r.sign
    else:
        r = wp.mesh_query_point_sign_winding_number(mesh, p, MESH_MAX_DIST, WINDING_ACCURACY, WINDING_THRESHOLD)
        found = r.result
        face = r.face
        bu = r.u
        bv = r.v
        sign = r.sign
    if not found:
        return c
    q = wp.mesh_eval_position(mesh, face, bu, bv)
    d = wp.length(p - q)
    c.q = q
    c.dist = d
    c.face = face
    inside = sign < 0.0
    c.sdist = d
    if inside:
        c.sdist = -d
    fn = wp.mesh_eval_face_normal(mesh, face)
    if d > MESH_NORMAL_EPS * length:
        n = (p - q) / d
        if inside:
            n = -n
        if bu > BARY_EPS and bv > BARY_EPS and 1.0 - bu - bv > BARY_EPS:
            # Q* inside the face: the face normal, oriented like x - Q*, is exact where
            # (x - Q*)/D* carries float32 noise (a tilt that would give a flat roof a tangent)
            if wp.dot(fn, n) >= 0.0:
                n = fn
            else:
                n = -fn
        c.normal = n
    else:
        c.normal = fn
    return c


@wp.func
def mesh_tangent(n: wp.vec3) -> wp.vec3:
    """The horizontal unit tangent f̂ = ẑ × n / |ẑ × n|; 0 where n is vertical."""
    f = wp.vec3(-n[1], n[0], 0.0)
    fl = wp.length(f)
    if fl > MESH_TANGENT_EPS:
        return f / fl
    return wp.vec3(0.0, 0.0, 0.0)


@wp.func
def mesh_gamma(sdist: float, length: float) -> float:
    """The "ifds" Γ-equivalent max(0, 1 + δ/L)²: 1 on the surface, < 1 inside, > 1 outside."""
    s = wp.max(1.0 + sdist / length, 0.0)
    return s * s


@wp.func
def mesh_row_closest(meshes: wp.array(dtype=wp.uint64), mesh_rows: wp.array2d(dtype=float), j: int,
                     p: wp.vec3) -> MeshClosest:
    """mesh_closest of mesh j with its row's length scale and sign method."""
    return mesh_closest(meshes[j], mesh_rows[j, MESH_COL_LENGTH], int(mesh_rows[j, MESH_COL_SIGN]), p)


@wp.kernel
def find_mesh_closest(
    points: wp.array(dtype=wp.vec3),
    meshes: wp.array(dtype=wp.uint64),
    mesh_rows: wp.array2d(dtype=float),
    q_out: wp.array2d(dtype=wp.vec3),
    dist_out: wp.array2d(dtype=float),
    signed_out: wp.array2d(dtype=float),
    normal_out: wp.array2d(dtype=wp.vec3),
    fu_out: wp.array2d(dtype=wp.vec3),
    face_out: wp.array2d(dtype=wp.int32),
):
    """Closest point, distances, normal, tangent and face for every (point, mesh)."""
    i, j = wp.tid()
    c = mesh_row_closest(meshes, mesh_rows, j, points[i])
    q_out[i, j] = c.q
    dist_out[i, j] = c.dist
    signed_out[i, j] = c.sdist
    normal_out[i, j] = c.normal
    fu_out[i, j] = mesh_tangent(c.normal)
    face_out[i, j] = c.face
