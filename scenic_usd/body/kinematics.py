"""Forward and inverse kinematics on a parents-first joint tree (default: SMPL22).

A pose is a root translation (the pelvis position in world) plus one *local* rotation per
joint, relative to its parent's frame; at rest every rotation is the identity. Written in
torch (differentiable); numpy arrays in give numpy arrays out.
"""

from __future__ import annotations

import functools

import torch

from scenic_usd.body._arrays import numpy_in_out
from scenic_usd.body.skeleton import SMPL22, Skeleton


@functools.lru_cache(maxsize=8)
def _levels(parents: tuple[int, ...]) -> tuple[list[tuple[torch.Tensor, torch.Tensor]], torch.Tensor]:
    """The tree by depth: for each level after the root's, (its joints, the index of each one's
    parent within the level before), and the permutation from level order back to joint order."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    by_level = [[j for j in range(len(parents)) if depth[j] == d] for d in range(max(depth) + 1)]
    levels = []
    for prev, cur in zip(by_level, by_level[1:]):
        slot = {j: i for i, j in enumerate(prev)}
        levels.append((torch.tensor(cur), torch.tensor([slot[parents[j]] for j in cur])))
    order = [j for lv in by_level for j in lv]
    return levels, torch.tensor(order).argsort()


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

    Computed a tree level at a time (SMPL22: 7 levels below the pelvis instead of 21 joints),
    every joint of a level in one batched product: the same numbers, a third of the operations,
    which is what the per-step cost of test-time guidance (a backward pass through this, 40
    times a segment) is made of.
    """
    if offsets is None:
        offsets = torch.tensor(skeleton.offsets, dtype=local_rot.dtype, device=local_rot.device)
    levels, back = _levels(tuple(skeleton.parents))
    dev = local_rot.device
    batch = torch.broadcast_shapes(root_pos.shape[:-1], local_rot.shape[:-3])
    rots = [local_rot[..., :1, :, :].expand(batch + (1, 3, 3))]
    pos = [root_pos[..., None, :].expand(batch + (1, 3))]
    for joints, parent in levels:
        joints, parent = joints.to(dev), parent.to(dev)
        r_par = rots[-1].index_select(-3, parent)
        pos.append(pos[-1].index_select(-2, parent) + (r_par @ offsets.index_select(-2, joints)[..., None])[..., 0])
        rots.append(r_par @ local_rot.index_select(-3, joints))
    back = back.to(dev)
    return torch.cat(pos, -2).index_select(-2, back), torch.cat(rots, -3).index_select(-3, back)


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
