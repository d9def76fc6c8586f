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
def _jumps(parents: tuple[int, ...]) -> tuple[torch.Tensor, ...]:
    """Pointer jumping over the tree: step s composes each joint's transform with the one 2^s
    ancestors up (index J: an identity that the root and joints near it point to once they
    are done). ceil(log2(depth + 1)) steps: 3 for SMPL22, whose deepest joint is 7 below the root."""
    j = len(parents)
    anc = [j] + list(parents[1:]) + [j]
    steps = []
    while any(a != j for a in anc[:j]):
        steps.append(torch.tensor(anc))
        anc = [anc[a] for a in anc]
    return tuple(steps)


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

    Computed by pointer jumping on 3 x 4 affine transforms (``_jumps``): every joint composes
    with an ancestor at once, 3 batched products for SMPL22 instead of one per tree level (7)
    or joint (21). The products are what the per-step cost of the test-time guidance (a
    backward pass through this, 20 times a segment) is made of.
    """
    if offsets is None:
        offsets = torch.tensor(skeleton.offsets, dtype=local_rot.dtype, device=local_rot.device)
    # numpy's shape arithmetic: torch.broadcast_shapes imports torch._refs (a second, once a process)
    batch = tuple(np.broadcast_shapes(tuple(root_pos.shape[:-1]), tuple(local_rot.shape[:-3]),
                                      tuple(offsets.shape[:-2])))
    j = local_rot.shape[-3]
    t = torch.cat([root_pos[..., None, :].expand(batch + (1, 3)), offsets[..., 1:, :].expand(batch + (j - 1, 3))], -2)
    m = torch.cat([torch.cat([local_rot.expand(batch + (j, 3, 3)), t[..., None]], -1),
                   torch.eye(3, 4, dtype=local_rot.dtype, device=local_rot.device).expand(batch + (1, 3, 4))], -3)
    for anc in _jumps(tuple(skeleton.parents)):
        up = m.index_select(-3, anc.to(m.device))
        r = up[..., :3] @ m  # (R_a, t_a) o (R, t) = (R_a R, R_a t + t_a)
        m = torch.cat([r[..., :3], r[..., 3:] + up[..., 3:]], -1)
    return m[..., :j, :, 3].contiguous(), m[..., :j, :, :3].contiguous()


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
