"""Forward and inverse kinematics on a parents-first joint tree (default: SMPL22).

A pose is a root translation (the pelvis position in world) plus one *local* rotation per
joint, relative to its parent's frame; at rest every rotation is the identity. Written in
torch (differentiable); numpy arrays in give numpy arrays out.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from scenic_usd.body._arrays import numpy_in_out
from scenic_usd.body.skeleton import SMPL22, Skeleton


@functools.lru_cache(maxsize=8)
def _jumps(parents: tuple[int, ...], device=None) -> tuple[torch.Tensor, ...]:
    """Pointer jumping over the tree: step s composes each joint's transform with the one 2^s
    ancestors up (index J: an identity that the root and joints near it point to once they
    are done). ceil(log2(depth + 1)) steps: 3 for SMPL22, whose deepest joint is 7 below the root."""
    j = len(parents)
    anc = [j] + list(parents[1:]) + [j]
    steps = []
    while any(a != j for a in anc[:j]):
        steps.append(torch.tensor(anc, device=device))
        anc = [anc[a] for a in anc]
    return tuple(steps)


@functools.lru_cache(maxsize=16)
def _tree_matrices(parents: tuple[int, ...], dtype=torch.float64, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(J, J) 0/1 matrices, transposed for ``_sum_over``: ``subtree[i, d]`` = 1 where d is i or
    below it, ``children[i, c]`` = 1 where c's parent is i. A product with them sums over a
    subtree or a joint's children."""
    subtree, children = _tree_matrices_f64(parents)
    return subtree.T.to(dtype=dtype, device=device).contiguous(), children.T.to(dtype=dtype, device=device).contiguous()


@functools.lru_cache(maxsize=8)
def _tree_matrices_f64(parents: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    j = len(parents)
    subtree, children = torch.zeros(j, j, dtype=torch.float64), torch.zeros(j, j, dtype=torch.float64)
    for d in range(j):
        children[parents[d], d] = 1.0 if d > 0 else 0.0
        a = d
        while a >= 0:
            subtree[a, d] = 1.0
            a = parents[a] if a > 0 else -1
    return subtree, children


def _chain_soa(root_pos, local_rot, offsets, parents: tuple[int, ...], skeleton: Skeleton | None = None) -> torch.Tensor:
    """The forward pass (``forward_kinematics``' doc) by pointer jumping on 3 x 4 transforms laid
    out entry-major: returns ``m[i, k, ..., joint]`` (3, 4, *batch, J + 1), the global transforms
    with the joints last (joint J: the identity that finished joints point to). A product of two
    transforms is then a broadcast multiply and a sum over whole rows of joints: 3-5x faster on a
    CPU than a batched matmul of hundreds of 3 x 3 matrices (each a separate small GEMM).
    ``skeleton``: ``offsets`` are its rest offsets, so the layout starts from its cached template."""
    # numpy's shape arithmetic: torch.broadcast_shapes imports torch._refs (a second, once a process)
    batch = tuple(np.broadcast_shapes(tuple(root_pos.shape[:-1]), tuple(local_rot.shape[:-3]),
                                      tuple(offsets.shape[:-2])))
    j, nb = local_rot.shape[-3], len(batch)
    if skeleton is not None:  # the rest offsets and the identity column come from a cached template
        m = _template(skeleton, batch, local_rot.dtype, local_rot.device).clone()
    else:
        m = _layout(offsets.to(local_rot), batch)
    m[:, :3, ..., :j] = local_rot.expand(batch + (j, 3, 3)).permute(nb + 1, nb + 2, *range(nb), nb)
    m[:, 3, ..., 0] = root_pos.expand(batch + (3,)).movedim(-1, 0)
    for anc in _jumps(parents, m.device):
        up = m.index_select(-1, anc)
        r = (up[:, :3, None] * m).sum(1)  # (R_a, t_a) o (R, t) = (R_a R, R_a t + t_a)
        r[:, 3] += up[:, 3]
        m = r
    return m


@functools.lru_cache(maxsize=16)
def _rest_offsets(skeleton: Skeleton, dtype, device) -> torch.Tensor:
    """``skeleton.offsets`` as a tensor, made once per dtype and device."""
    return torch.tensor(skeleton.offsets, dtype=dtype, device=device)


def _layout(offsets: torch.Tensor, batch: tuple) -> torch.Tensor:
    """(3, 4, *batch, J + 1) zeros with each joint's offset (..., J, 3) as its translation (the
    root's is set per pose) and joint J the identity."""
    j = offsets.shape[-2]
    m = offsets.new_zeros((3, 4) + batch + (j + 1,))
    m[:, 3, ..., 1:j] = offsets[..., 1:, :].expand(batch + (j - 1, 3)).movedim(-1, 0)
    m[:, :3, ..., j] = torch.eye(3, dtype=m.dtype, device=m.device).reshape((3, 3) + (1,) * len(batch))
    return m


@functools.lru_cache(maxsize=32)
def _template(skeleton: Skeleton, batch: tuple, dtype, device) -> torch.Tensor:
    """``_layout`` of the skeleton's rest offsets, made once per window shape (a few per process:
    the guidance's)."""
    return _layout(_rest_offsets(skeleton, dtype, device), batch)


def _unpack(m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``_chain_soa``'s layout -> (positions (..., J, 3), rotations (..., J, 3, 3))."""
    nb = m.dim() - 3
    return (m[:, 3, ..., :-1].movedim(0, -1).contiguous(),
            m[:, :3, ..., :-1].permute(*range(2, 2 + nb), 2 + nb, 0, 1).contiguous())


def _sum_over(mat_t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """x (..., J) -> (..., J): out[..., i] = sum_d mat[i, d] x[..., d], as one GEMM (``mat_t``:
    mat transposed, as ``_tree_matrices`` gives it)."""
    return (x.reshape(-1, x.shape[-1]) @ mat_t).reshape(x.shape)


class _RigidChain(torch.autograd.Function):
    """``_chain_soa`` with its adjoint in closed form: a dozen elementwise products and subtree
    sums instead of a backward pass through every jump's products (the final-step guidance runs
    this backward 20 times a segment).

    With upstream gradients P^ (joint positions) and G^ (global rotations), and R_j the global
    rotations: the position adjoint of joint i is the subtree sum sum_{d below or at i} P^_d; with
    E_d = G^_d + sum_{children c of d} (subtree sum at c) o_c^T, the global-rotation adjoint of i is
    (sum_{d below or at i} E_d R_d^T) R_i, because the chain from i to d is R_i^T R_d; and the local
    rotation's is R_parent^T times that. R^T = R^-1 is where orthonormal ``local_rot`` is assumed."""

    @staticmethod
    def forward(ctx, root_pos, local_rot, offsets, parents, skeleton):
        m = _chain_soa(root_pos, local_rot, offsets, parents, skeleton)
        ctx.save_for_backward(offsets, m)
        ctx.set_materialize_grads(False)  # an unused output's gradient arrives as None, not zeros
        ctx.parents, ctx.shapes = parents, (root_pos.shape, local_rot.shape)
        return _unpack(m)

    @staticmethod
    def backward(ctx, g_pos, g_rot):
        offsets, m = ctx.saved_tensors
        return (*_chain_pullback(m, offsets, ctx.parents, ctx.shapes, g_pos, g_rot), None, None, None)


@functools.lru_cache(maxsize=8)
def _parent_index(parents: tuple[int, ...], device) -> torch.Tensor:
    """Each joint's parent in ``_chain_soa``'s layout, the root's being the identity (index J)."""
    return torch.tensor((len(parents),) + parents[1:], device=device)


def _chain_pullback(m, offsets, parents, shapes, g_pos, g_rot) -> tuple[torch.Tensor, torch.Tensor]:
    """``_RigidChain``'s adjoint: (gradient of the root positions, of the local rotations) from
    those of the joint positions and global rotations (either may be None)."""
    subtree, children = _tree_matrices(parents, m.dtype, m.device)
    nb, j = m.dim() - 3, m.shape[-1] - 1
    rot = m[:, :3, ..., :j]  # (3, 3, *batch, J)
    if g_pos is None:
        g_pos = m.new_zeros(m.shape[2:-1] + (j, 3))
    pos_adj = _sum_over(subtree, g_pos.movedim(-1, 0))  # (3, *batch, J)
    off = offsets.to(m).expand(m.shape[2:-1] + (j, 3)).movedim(-1, 0)  # (3, *batch, J)
    e = _sum_over(children, pos_adj[:, None] * off[None])  # sum over children of P_c o_c^T
    if g_rot is not None:
        e = e + g_rot.permute(nb + 1, nb + 2, *range(nb), nb)
    s = _sum_over(subtree, (e[:, None] * rot[None]).sum(2))  # sum_d E_d R_d^T, (3, 3, *batch, J)
    sr = (s[:, :, None] * rot[None]).sum(1)  # ... R_i
    parent = m[:, :3].index_select(-1, _parent_index(parents, m.device))  # root: identity
    local = (parent[:, :, None] * sr[:, None]).sum(0)  # R_parent^T (...)
    root_shape, rot_shape = shapes
    return (pos_adj[..., 0].movedim(0, -1).sum_to_size(root_shape),
            local.permute(*range(2, 2 + nb), 2 + nb, 0, 1).sum_to_size(rot_shape))


def forward_kinematics_with_pullback(root_pos: torch.Tensor, local_rot: torch.Tensor, skeleton: Skeleton = SMPL22):
    """``forward_kinematics`` (torch, no autograd) and its pullback, for a caller that runs its
    backward by hand (the guidance step): returns (global_pos, global_rot, pullback) with
    ``pullback(g_pos, g_rot=None) -> (g_root_pos, g_local_rot)`` (``_RigidChain``'s adjoint;
    ``local_rot`` rotations)."""
    offsets = _rest_offsets(skeleton, local_rot.dtype, local_rot.device)
    parents = tuple(skeleton.parents)
    m = _chain_soa(root_pos, local_rot, offsets, parents, skeleton)
    shapes = (root_pos.shape, local_rot.shape)
    return (*_unpack(m), lambda g_pos, g_rot=None: _chain_pullback(m, offsets, parents, shapes, g_pos, g_rot))


@numpy_in_out
def forward_kinematics(
    root_pos: torch.Tensor,
    local_rot: torch.Tensor,
    skeleton: Skeleton = SMPL22,
    offsets: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Global joint positions and rotations from a pose.

    root_pos: (..., 3) pelvis position. local_rot: (..., J, 3, 3) local rotations.
    offsets: optional (..., J, 3) or (J, 3) rest offsets replacing ``skeleton.offsets``
    (another body shape); offsets[..., 0, :] is ignored.
    Returns (global_pos (..., J, 3), global_rot (..., J, 3, 3)):
    R_j = R_parent @ local_j and p_j = p_parent + R_parent @ offset_j.

    Computed by pointer jumping on 3 x 4 affine transforms (``_jumps``, ``_chain_soa``): every joint
    composes with an ancestor at once, 3 batched products for SMPL22 instead of one per tree
    level (7) or joint (21). The backward is in closed form (``_RigidChain``) and assumes that
    ``local_rot`` are rotations (orthonormal), as every rotation representation's matrices are;
    offsets that need a gradient take autograd's way through the products instead.
    """
    rest = skeleton if offsets is None else None  # the skeleton's own offsets: its cached layout
    if offsets is None:
        offsets = _rest_offsets(skeleton, local_rot.dtype, local_rot.device)
    parents = tuple(skeleton.parents)
    if offsets.requires_grad or not (root_pos.requires_grad or local_rot.requires_grad) or not torch.is_grad_enabled():
        return _unpack(_chain_soa(root_pos, local_rot, offsets, parents, rest))
    return _RigidChain.apply(root_pos, local_rot, offsets, parents, rest)


@numpy_in_out
def global_to_local(global_rot: torch.Tensor, skeleton: Skeleton = SMPL22) -> torch.Tensor:
    """(..., J, 3, 3) global rotations -> (..., J, 3, 3) local ones: R_parent^T @ R_j.

    The inverse of the rotation half of ``forward_kinematics`` (the root stays as is).
    """
    parents = list(skeleton.parents)
    parents[0] = 0  # placeholder; the root is copied below
    parent_rot = global_rot[..., parents, :, :]
    local = parent_rot.transpose(-1, -2) @ global_rot
    return torch.cat([global_rot[..., :1, :, :], local[..., 1:, :, :]], dim=-3)
