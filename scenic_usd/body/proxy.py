"""A rigid body proxy built from the collision geoms: a closed mesh and surface points.

Every vertex and point rides on exactly one joint (rigid skinning, weight 1), so posing is
one rigid transform per joint: ``x_world = R_j @ x_local + p_j`` with (R_j, p_j) the global
rotation and position from ``forward_kinematics``. Because all rest rotations are the
identity, "local" is just "rest position minus the joint's rest position".

The mesh is the *union of closed parts* (capsules, spheres, boxes), not a boolean union:
parts overlap at the joints, and each part on its own is watertight with outward normals.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from scenic_usd.body import smpl_neutral
from scenic_usd.body._arrays import numpy_in_out
from scenic_usd.body.geoms import Box, Capsule, Geom, Sphere
from scenic_usd.body.rotations import quaternion_to_matrix
from scenic_usd.body.skeleton import SMPL22, Skeleton

# --------------------------------------------------------------------------- meshes


def _revolve(profile_z: np.ndarray, profile_r: np.ndarray, n_around: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface of revolution about +Z. The profile runs pole to pole (r = 0 at both
    ends, which become single vertices) so the mesh is watertight by construction."""
    phi = np.arange(n_around) * (2 * np.pi / n_around)
    circle = np.stack([np.cos(phi), np.sin(phi), np.zeros(n_around)], -1)
    rings = [r * circle + [0, 0, z] for z, r in zip(profile_z[1:-1], profile_r[1:-1])]
    verts = np.concatenate([[[0, 0, profile_z[0]]], *rings, [[0, 0, profile_z[-1]]]])
    bottom, top = 0, len(verts) - 1
    step = (np.arange(n_around) + np.array([[0], [1]])) % n_around  # (2, n): i and i+1, wrapping

    def ring(k):  # vertex ids of ring k, (2, n) as in ``step``
        return 1 + k * n_around + step

    faces = [np.stack([np.full(n_around, bottom), *ring(0)[::-1]], -1)]  # fan (pole, i+1, i): normal down
    for k in range(len(rings) - 1):
        (a0, a1), (b0, b1) = ring(k), ring(k + 1)
        # Counter-clockwise seen from outside: (a_i, a_i+1, b_i+1) and (a_i, b_i+1, b_i).
        faces += [np.stack([a0, a1, b1], -1), np.stack([a0, b1, b0], -1)]
    faces.append(np.stack([*ring(len(rings) - 1), np.full(n_around, top)], -1))
    return verts.astype(np.float64), np.concatenate(faces).astype(np.int64)


def _frame_with_z(d: np.ndarray) -> np.ndarray:
    """(3, 3) rotation whose third column is the unit vector d."""
    helper = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, d)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(d, x), d], axis=1)


_BOX_FACES = np.array(  # corner k has offsets (+-x, +-y, +-z) from bits (k & 1, k & 2, k & 4)
    [[0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4],
     [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]], dtype=np.int64
)  # fmt: skip


def geom_mesh(geom: Geom, segments: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """One geom as a closed triangle mesh in its joint's local frame: (V, 3), (F, 3).

    ``segments`` vertices around each ring; a capsule is a cylinder plus two hemispheres
    sharing the seam rings, a sphere a UV sphere, a box 8 corners and 12 triangles.
    """
    n_cap = max(2, segments // 4)  # latitude steps per hemisphere
    lat = np.linspace(-np.pi / 2, 0, n_cap + 1)
    if isinstance(geom, Box):
        bits = (np.arange(8)[:, None] >> np.arange(3)) & 1
        rot = quaternion_to_matrix(np.asarray(geom.quat, dtype=np.float64))
        corners = (2 * bits - 1) * np.asarray(geom.half_size) @ rot.T + np.asarray(geom.center)
        return corners, _BOX_FACES.copy()
    if isinstance(geom, Sphere):
        lat = np.concatenate([lat, -lat[-2::-1]])  # south pole to north pole
        v, f = _revolve(geom.radius * np.sin(lat), geom.radius * np.cos(lat), segments)
        return v + np.asarray(geom.center), f
    if isinstance(geom, Capsule):
        start, end = np.asarray(geom.start, dtype=np.float64), np.asarray(geom.end, dtype=np.float64)
        axis = end - start
        length = float(np.linalg.norm(axis))
        if length < 1e-9:
            return geom_mesh(Sphere(geom.joint, geom.start, geom.radius), segments)
        # Lower hemisphere then upper one shifted by the length; the two equator rings
        # bound the cylinder.
        z = np.concatenate([geom.radius * np.sin(lat), length - geom.radius * np.sin(lat[::-1])])
        r = geom.radius * np.concatenate([np.cos(lat), np.cos(lat[::-1])])
        v, f = _revolve(z, r, segments)
        return v @ _frame_with_z(axis / length).T + start, f
    raise TypeError(f"not a geom: {geom!r}")


# --------------------------------------------------------------------------- points


def _area(geom: Geom) -> float:
    if isinstance(geom, Capsule):
        length = float(np.linalg.norm(np.subtract(geom.end, geom.start)))
        return 2 * math.pi * geom.radius * length + 4 * math.pi * geom.radius**2
    if isinstance(geom, Sphere):
        return 4 * math.pi * geom.radius**2
    hx, hy, hz = geom.half_size
    return 8 * (hx * hy + hy * hz + hx * hz)


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))  # isotropic Gaussian -> uniform direction
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _sample_geom(geom: Geom, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points uniform by area on the geom's surface, (n, 3) in the joint's local frame."""
    if isinstance(geom, Sphere):
        return np.asarray(geom.center) + geom.radius * _unit_vectors(rng, n)
    if isinstance(geom, Capsule):
        start, end = np.asarray(geom.start, dtype=np.float64), np.asarray(geom.end, dtype=np.float64)
        axis = end - start
        length = float(np.linalg.norm(axis))
        # Caps: a uniform sphere point, moved to whichever end its hemisphere faces.
        u = _unit_vectors(rng, n)
        pts = np.where((u @ axis)[:, None] < 0, start, end) + geom.radius * u
        if length > 1e-9:
            frame = _frame_with_z(axis / length)
            on_side = rng.random(n) < 2 * math.pi * geom.radius * length / _area(geom)
            phi, t = rng.random(n) * 2 * math.pi, rng.random(n)
            ring = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], -1) @ frame.T
            pts = np.where(on_side[:, None], start + t[:, None] * axis + geom.radius * ring, pts)
        return pts
    half = np.asarray(geom.half_size, dtype=np.float64)
    # Pick a face axis k with probability ~ that face pair's area, then a point on it.
    face_area = np.array([half[1] * half[2], half[0] * half[2], half[0] * half[1]])
    k = rng.choice(3, size=n, p=face_area / face_area.sum())
    local = (rng.random((n, 3)) * 2 - 1) * half
    local[np.arange(n), k] = np.where(rng.random(n) < 0.5, -1, 1) * half[k]
    rot = quaternion_to_matrix(np.asarray(geom.quat, dtype=np.float64))
    return local @ rot.T + np.asarray(geom.center)


def surface_points(geoms: tuple[Geom, ...], spacing: float = 0.02, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Random points on every geom's surface, about one per ``spacing``^2 of area.

    Returns (points (P, 3) in each owning joint's local frame, joint index (P,)), grouped by
    geom in order. Deterministic for a given seed. Points of one geom lying inside another
    (at overlapping joints) are kept.
    """
    rng = np.random.default_rng(seed)
    pts, idx = [], []
    for g in geoms:
        n = max(1, math.ceil(_area(g) / spacing**2))
        pts.append(_sample_geom(g, n, rng))
        idx.append(np.full(n, g.joint, dtype=np.int64))
    return np.concatenate(pts), np.concatenate(idx)


@functools.lru_cache(maxsize=16)
def _grouped(joint_key: bytes, num_joints: int) -> tuple[torch.Tensor, int]:
    """Points grouped by joint: each point's slot in a (J, Pmax) grid (flat index), and Pmax."""
    joint_idx = np.frombuffer(joint_key, dtype=np.int64)
    order = np.argsort(joint_idx, kind="stable")
    counts = np.bincount(joint_idx, minlength=num_joints)
    pmax = int(counts.max()) if len(counts) else 0
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.empty(len(joint_idx), np.int64)
    rank[order] = np.arange(len(joint_idx)) - first[joint_idx[order]]
    return torch.from_numpy(joint_idx * pmax + rank), pmax


@numpy_in_out
def pose_points(
    points_local: torch.Tensor, joint_idx: torch.Tensor, global_rot: torch.Tensor, global_pos: torch.Tensor
) -> torch.Tensor:
    """Rigidly move joint-local points with their joints.

    points_local: (P, 3); joint_idx: (P,) ints; global_rot: (..., J, 3, 3) and
    global_pos: (..., J, 3) from ``forward_kinematics``. Returns (..., P, 3).

    The points are laid out per joint in a (J, Pmax) grid, posed with one batched product per
    joint's rotation, and read back with one gather of 3 numbers a point: gathering a rotation
    per point instead (9 numbers, and an index_put of as many in the backward pass) was a sixth
    of the final-step guidance's time.
    """
    points_local = torch.as_tensor(points_local, dtype=global_rot.dtype, device=global_rot.device)
    joint_idx = torch.as_tensor(joint_idx, dtype=torch.long)
    j = global_rot.shape[-3]
    slot, pmax = _grouped(joint_idx.cpu().numpy().astype(np.int64).tobytes(), j)
    slot, dev = slot.to(global_rot.device), global_rot.device
    grid = points_local.new_zeros(j * pmax, 3)
    grid[slot] = points_local
    posed = global_rot @ grid.reshape(j, pmax, 3).transpose(-1, -2) + global_pos[..., None]  # (..., J, 3, Pmax)
    flat = posed.transpose(-1, -2).reshape(posed.shape[:-3] + (j * pmax, 3))
    return flat.index_select(-2, slot.to(dev))


def pose_points_at(
    points_local: torch.Tensor, joint_idx: torch.Tensor, global_rot: torch.Tensor, global_pos: torch.Tensor,
    index: torch.Tensor,
) -> torch.Tensor:
    """``pose_points`` for a chosen few: the points ``index`` (B, M) into each window's flattened
    (frames x points) grid, for global_rot (B, N, J, 3, 3) and global_pos (B, N, J, 3). Returns
    (B, M, 3), equal to ``pose_points(...).flatten(1, 2)`` gathered at ``index``.

    The final-step guidance's penetration term needs only the points near the surface (a walking
    body's soles, not its head): posing those alone is a fraction of posing all of them."""
    return pose_points_at_with_pullback(points_local, joint_idx, global_rot, global_pos, index)[0]


def point_slots(points_local, joint_idx, index, batch: tuple[int, int, int], like: torch.Tensor):
    """Where ``pose_points_at`` reads each chosen point: its joint transform's row in the flattened
    (windows x frames x joints) batch, ``batch`` = (B, N, J), and its joint-local position,
    ((B * M,), (B * M, 3)). The same for every pose of one choice (a guidance pass's 20 steps)."""
    b, n, j = batch
    p = points_local.shape[0]
    dev = like.device
    index = index.to(dev)
    point = index % p
    slot = ((torch.arange(b, device=dev)[:, None] * n + index // p) * j + joint_idx.to(dev)[point]).reshape(-1)
    return slot, points_local.to(like).index_select(0, point.reshape(-1))


def pose_points_at_with_pullback(points_local, joint_idx, global_rot, global_pos, index, slots=None):
    """``pose_points_at`` and its pullback, for a caller that runs its backward by hand (the
    guidance step): (points (B, M, 3), pullback(g (B, M, 3)) -> (g_rot, g_pos)), the gradients of
    global_rot (B, N, J, 3, 3) and global_pos (B, N, J, 3). ``slots``: ``point_slots``' answer for
    this ``index``, when the caller keeps it."""
    b, n, j = global_rot.shape[:3]
    slot, local = slots if slots is not None else point_slots(points_local, joint_idx, index, (b, n, j), global_rot)
    # each point's joint transform by one index_select (its backward one index_add), not a 2-D advanced index
    rot = global_rot.reshape(b * n * j, 3, 3).index_select(0, slot)
    pos = global_pos.reshape(b * n * j, 3).index_select(0, slot)
    posed = (torch.bmm(rot, local[:, :, None])[..., 0] + pos).reshape(b, -1, 3)  # R l + t (bmm: 2.7x a broadcast sum here)

    def pullback(g: torch.Tensor):
        g = g.reshape(-1, 3)
        g_pos = global_pos.new_zeros(b * n * j, 3).index_add_(0, slot, g)
        g_rot = global_rot.new_zeros(b * n * j, 9).index_add_(0, slot, (g[:, :, None] * local[:, None, :]).reshape(-1, 9))
        return g_rot.reshape(global_rot.shape), g_pos.reshape(global_pos.shape)

    return posed, pullback


# --------------------------------------------------------------------------- proxy


@dataclass(frozen=True, eq=False)
class BodyProxy:
    """Rigidly skinned body proxy in its bind pose: the rest T-pose standing on z = 0.

    vertices_rest (V, 3), faces (F, 3) int64 and vertex_joint (V,) int64: the mesh, in world
    (bind) space. points_local (P, 3) and point_joint (P,): surface samples in joint-local
    frames. joints_rest (J, 3): bind-pose joint positions; joints_rest[0] is the pelvis
    placement at which the lowest geom touches the floor.
    """

    vertices_rest: np.ndarray
    faces: np.ndarray
    vertex_joint: np.ndarray
    points_local: np.ndarray
    point_joint: np.ndarray
    joints_rest: np.ndarray

    @classmethod
    def build(
        cls,
        skeleton: Skeleton = SMPL22,
        geoms: tuple[Geom, ...] = smpl_neutral.GEOMS,
        segments: int = 16,
        spacing: float = 0.02,
        seed: int = 0,
    ) -> BodyProxy:
        """Tessellate and sample ``geoms`` (default: the SMPL neutral body)."""
        verts, faces, owner = [], [], []
        count = 0
        for g in geoms:
            v, f = geom_mesh(g, segments)
            verts.append(v)
            faces.append(f + count)
            owner.append(np.full(len(v), g.joint, dtype=np.int64))
            count += len(v)
        vertex_joint = np.concatenate(owner)
        joints = skeleton.rest_positions()
        vertices = np.concatenate(verts) + joints[vertex_joint]
        lift = np.array([0.0, 0.0, -vertices[:, 2].min()])  # stand on the floor
        points, point_joint = surface_points(geoms, spacing, seed)
        return cls(vertices + lift, np.concatenate(faces), vertex_joint, points, point_joint, joints + lift)

    @property
    def height(self) -> float:
        """Height of the rest-pose surface, soles to crown (metres)."""
        return float(np.ptp(self.vertices_rest[:, 2]))

    def pose(self, global_rot, global_pos):
        """(..., J, 3, 3), (..., J, 3) global joint transforms -> posed vertices (..., V, 3).

        The bind pose is reproduced by identity rotations and ``global_pos = joints_rest``.
        """
        local = self.vertices_rest - self.joints_rest[self.vertex_joint]
        return pose_points(local, self.vertex_joint, global_rot, global_pos)

    def pose_points(self, global_rot, global_pos):
        """(..., J, 3, 3), (..., J, 3) -> posed surface points (..., P, 3)."""
        return pose_points(self.points_local, self.point_joint, global_rot, global_pos)


@functools.lru_cache(maxsize=1)
def default_proxy() -> BodyProxy:
    """The SMPL neutral proxy, built once per process (writers and previews share it)."""
    return BodyProxy.build()
