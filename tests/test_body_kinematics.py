"""Forward kinematics against the rest pose, a naive loop, numpy, and autograd."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from scenic_usd.body.kinematics import forward_kinematics, global_to_local
from scenic_usd.body.rotations import axis_angle_to_matrix
from scenic_usd.body.skeleton import SMPL22

J = SMPL22.num_joints


def random_pose(batch=(3, 5), seed=0):
    rng = np.random.default_rng(seed)
    n = int(np.prod(batch))
    rot = Rotation.random(n * J, random_state=seed).as_matrix().reshape(*batch, J, 3, 3)
    return rng.normal(size=(*batch, 3)), rot


def naive_fk(root, local_rot):
    """Walk every joint's chain from the root, one frame at a time."""
    pos = np.zeros((J, 3))
    rot = np.zeros((J, 3, 3))
    for j in range(J):
        chain = [j]
        while SMPL22.parents[chain[-1]] >= 0:
            chain.append(SMPL22.parents[chain[-1]])
        r, p = np.eye(3), np.array(root, dtype=float)
        for k in reversed(chain):  # root first
            if k:
                p = p + r @ SMPL22.offsets[k]
            r = r @ local_rot[k]
        pos[j], rot[j] = p, r
    return pos, rot


def test_identity_pose_is_cumulative_rest_offsets():
    root = np.array([1.0, -2.0, 0.9])
    pos, rot = forward_kinematics(root, np.broadcast_to(np.eye(3), (J, 3, 3)))
    np.testing.assert_allclose(pos, SMPL22.rest_positions() + root, atol=1e-12)
    np.testing.assert_allclose(rot, np.broadcast_to(np.eye(3), (J, 3, 3)), atol=0)


def test_matches_naive_loop():
    root, rot = random_pose()
    pos, grot = forward_kinematics(root, rot)
    assert pos.shape == (3, 5, J, 3) and grot.shape == (3, 5, J, 3, 3)
    for idx in [(0, 0), (2, 4), (1, 3)]:
        want_pos, want_rot = naive_fk(root[idx], rot[idx])
        np.testing.assert_allclose(pos[idx], want_pos, atol=1e-12)
        np.testing.assert_allclose(grot[idx], want_rot, atol=1e-12)


def test_torch_and_numpy_agree():
    root, rot = random_pose()
    pos_np, rot_np = forward_kinematics(root, rot)
    assert isinstance(pos_np, np.ndarray)
    pos_t, rot_t = forward_kinematics(torch.from_numpy(root).float(), torch.from_numpy(rot).float())
    assert pos_t.dtype == torch.float32
    np.testing.assert_allclose(pos_t.numpy(), pos_np, atol=1e-5)
    np.testing.assert_allclose(rot_t.numpy(), rot_np, atol=1e-5)


def test_bone_lengths_are_preserved():
    root, rot = random_pose()
    pos, _ = forward_kinematics(root, rot)
    parents = list(SMPL22.parents[1:])
    lengths = np.linalg.norm(pos[..., 1:, :] - pos[..., parents, :], axis=-1)
    rest = np.linalg.norm(SMPL22.offsets[1:], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(rest, lengths.shape), atol=1e-12)


def test_custom_offsets_and_broadcast_root():
    _, rot = random_pose(batch=(4,))
    pos, _ = forward_kinematics(np.zeros(3), rot, offsets=2.0 * SMPL22.offsets)
    base, _ = forward_kinematics(np.zeros(3), rot)
    np.testing.assert_allclose(pos, 2.0 * base, atol=1e-12)


def test_gradient_flows():
    root, rot = random_pose(batch=(2,))
    aa = torch.tensor(Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(2, J, 3), requires_grad=True)
    root_t = torch.tensor(root, requires_grad=True)
    wrist, shoulder, knee = (SMPL22.index(n) for n in ("left_wrist", "left_shoulder", "left_knee"))
    pos, _ = forward_kinematics(root_t, axis_angle_to_matrix(aa))
    pos[..., wrist, :].sum().backward()
    assert torch.isfinite(aa.grad).all()
    assert aa.grad[:, shoulder].abs().sum() > 0  # the arm chain moves the wrist...
    assert aa.grad[:, knee].abs().sum() == 0  # ...the legs do not
    torch.testing.assert_close(root_t.grad, torch.ones(2, 3, dtype=torch.float64))


def test_global_to_local_inverts_fk():
    root, rot = random_pose()
    _, grot = forward_kinematics(root, rot)
    np.testing.assert_allclose(global_to_local(grot), rot, atol=1e-12)
    local_t = global_to_local(torch.from_numpy(grot))
    assert isinstance(local_t, torch.Tensor)
    np.testing.assert_allclose(local_t.numpy(), rot, atol=1e-12)


def _fk_joint_by_joint(root_pos, local_rot, skeleton=SMPL22):
    """The reference: one joint at a time, parents first (what the level-batched FK replaces)."""
    off = torch.tensor(skeleton.offsets, dtype=local_rot.dtype)
    rots, pos = [local_rot[..., 0, :, :]], [root_pos]
    for j in range(1, skeleton.num_joints):
        p = skeleton.parents[j]
        rots.append(rots[p] @ local_rot[..., j, :, :])
        pos.append(pos[p] + (rots[p] @ off[j, :, None])[..., 0])
    return torch.stack(pos, -2), torch.stack(rots, -3)


def test_level_batched_fk_matches_joint_by_joint_with_gradients():
    g = torch.Generator().manual_seed(3)
    aa = torch.randn(2, 5, 22, 3, generator=g, dtype=torch.float64)
    root = torch.randn(2, 5, 3, generator=g, dtype=torch.float64)
    rot_a = axis_angle_to_matrix(aa).requires_grad_(True)
    rot_b = rot_a.detach().clone().requires_grad_(True)
    pa, ra = forward_kinematics(root, rot_a)
    pb, rb = _fk_joint_by_joint(root, rot_b)
    assert torch.allclose(pa, pb, atol=1e-12) and torch.allclose(ra, rb, atol=1e-12)
    w = torch.randn(pa.shape, generator=g, dtype=torch.float64)
    (pa * w).sum().backward()
    (pb * w).sum().backward()
    assert torch.allclose(rot_a.grad, rot_b.grad, atol=1e-10)


def test_closed_form_backward_matches_autograd_through_the_chain():
    """The adjoint of ``_RigidChain`` (subtree sums) against autograd through the joint-by-joint
    reference, with gradients on positions and global rotations, a root broadcast over frames
    and a batch; exact for rotations (it uses R^T = R^-1)."""
    g = torch.Generator().manual_seed(5)
    rot = axis_angle_to_matrix(torch.randn(2, 4, 22, 3, generator=g, dtype=torch.float64))
    root = torch.randn(2, 1, 3, generator=g, dtype=torch.float64)
    w_pos = torch.randn(2, 4, 22, 3, generator=g, dtype=torch.float64)
    w_rot = torch.randn(2, 4, 22, 3, 3, generator=g, dtype=torch.float64)
    grads = []
    for fk in (forward_kinematics, _fk_joint_by_joint):
        r, p = rot.clone().requires_grad_(True), root.clone().requires_grad_(True)
        pos, grot = fk(p if fk is forward_kinematics else p.expand(-1, 4, -1), r)
        ((pos * w_pos).sum() + (grot * w_rot).sum()).backward()
        grads.append((r.grad, p.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0], atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(grads[0][1], grads[1][1], atol=1e-10, rtol=1e-10)
    assert grads[0][1].shape == (2, 1, 3)


def test_forward_kinematics_with_pullback_is_autograds():
    from scenic_usd.body.kinematics import forward_kinematics_with_pullback

    g = torch.Generator().manual_seed(6)
    rot = axis_angle_to_matrix(torch.randn(3, 22, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    root = torch.randn(3, 3, generator=g, dtype=torch.float64, requires_grad=True)
    w_pos, w_rot = torch.randn(3, 22, 3, generator=g, dtype=torch.float64), torch.randn(3, 22, 3, 3, generator=g, dtype=torch.float64)
    pos, grot = _fk_joint_by_joint(root, rot)
    ((pos * w_pos).sum() + (grot * w_rot).sum()).backward()
    pos2, grot2, pullback = forward_kinematics_with_pullback(root.detach(), rot.detach())
    torch.testing.assert_close(pos2, pos.detach())
    g_root, g_rot = pullback(w_pos, w_rot)
    torch.testing.assert_close(g_root, root.grad)
    torch.testing.assert_close(g_rot, rot.grad)
