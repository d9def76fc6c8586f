import ast
import math
from pathlib import Path

import numpy as np
import torch

from scenic_usd.body.rotations import euler_to_matrix, matrix_to_rotation_6d, rotation_6d_to_matrix
from scenic_usd.model.features import (
    FEATURE_DIM,
    Frame,
    Normalizer,
    decode_motion,
    encode_motion,
    from_canonical,
    goal_from_vector,
    goal_vector,
    heading_from_6d,
    rotate_6d_z,
    to_canonical,
    window_frame,
)

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]


def _motion(b=3, n=40, seed=0):
    g = torch.Generator().manual_seed(seed)
    eul = torch.rand(b, n, 22, 3, generator=g, dtype=torch.float64) * 2 - 1
    rot6d = matrix_to_rotation_6d(euler_to_matrix(eul, "ZYX"))
    pos = torch.randn(b, n, 3, generator=g, dtype=torch.float64)
    con = (torch.rand(b, n, 4, generator=g) > 0.5).double()
    return pos, rot6d, con


def test_round_trip_is_identity():
    pos, rot6d, con = _motion()
    frame = Frame(torch.randn(3, 3, dtype=torch.float64), torch.rand(3, dtype=torch.float64) * 6 - 3)
    x = encode_motion(pos, rot6d, con, frame.origin, frame.heading)
    assert x.shape == (3, 40, FEATURE_DIM)
    p2, r2, c2 = decode_motion(x, frame.origin, frame.heading)
    assert torch.allclose(p2, pos, atol=1e-10) and torch.allclose(r2, rot6d, atol=1e-10) and torch.equal(c2, con)
    # numpy in, numpy out
    xn = encode_motion(pos.numpy(), rot6d.numpy(), con.numpy(), frame.origin.numpy(), frame.heading.numpy())
    assert isinstance(xn, np.ndarray) and np.allclose(xn, x.numpy())


def test_goal_centric_frame_puts_the_goal_at_the_origin_facing_x():
    pos, rot6d, _ = _motion()
    ground = pos[:, -1, 2] - 0.9
    goal = window_frame(pos, rot6d, ground, -1)
    p, r = to_canonical(pos, rot6d, goal)
    assert torch.allclose(p[:, -1, :2], torch.zeros(3, 2, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(p[:, -1, 2], torch.full((3,), 0.9, dtype=torch.float64))  # pelvis above the goal ground
    assert torch.allclose(heading_from_6d(r[:, -1, 0]), torch.zeros(3, dtype=torch.float64), atol=1e-12)
    assert torch.equal(r[:, :, 1:], rot6d[:, :, 1:]), "only the root rotation changes"
    # the root rotation is Rz(-heading) @ R, exactly as with matrices
    m = rotation_6d_to_matrix(rot6d[:, :, 0])
    c, s = torch.cos(-goal.heading), torch.sin(-goal.heading)
    rz = torch.zeros(3, 3, 3, dtype=torch.float64)
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1
    assert torch.allclose(rotation_6d_to_matrix(r[:, :, 0]), rz[:, None] @ m, atol=1e-12)


def test_first_frame_ablation_goal_vector_round_trip():
    pos, rot6d, _ = _motion()
    first = window_frame(pos, rot6d, torch.zeros(3, dtype=torch.float64), 0)
    goal = window_frame(pos, rot6d, torch.full((3,), 0.2, dtype=torch.float64), -1)
    p, _ = to_canonical(pos, rot6d, first)
    assert torch.allclose(p[:, 0, :2], torch.zeros(3, 2, dtype=torch.float64), atol=1e-12)
    v = goal_vector(goal, first)
    assert v.shape == (3, 5)
    assert torch.allclose(v[:, :2], p[:, -1, :2], atol=1e-12)  # the goal sits where the motion ends
    back = goal_from_vector(v, first)
    assert torch.allclose(back.origin, goal.origin, atol=1e-12)
    d = torch.remainder(back.heading - goal.heading + math.pi, 2 * math.pi) - math.pi
    assert d.abs().max() < 1e-12


def test_rotate_6d_z_matches_matrices_and_inverts():
    _, rot6d, _ = _motion(1, 5)
    a = torch.tensor(0.7, dtype=torch.float64)
    assert torch.allclose(rotate_6d_z(rotate_6d_z(rot6d, a), -a), rot6d, atol=1e-12)
    p, r = from_canonical(*to_canonical(torch.zeros(1, 5, 3, dtype=torch.float64), rot6d,
                                        Frame(torch.zeros(1, 3, dtype=torch.float64), a[None])),
                          Frame(torch.zeros(1, 3, dtype=torch.float64), a[None]))
    assert torch.allclose(r, rot6d, atol=1e-12)


def test_rotate_6d_z_turns_the_rotation_a_raw_6d_stands_for():
    """A network's 6D rows are neither unit nor orthogonal: the turned 6D must stand for Rz @ R,
    R = rotation_6d_to_matrix(raw), so a motion decoded into a frame moves rigidly with it."""
    g = torch.Generator().manual_seed(4)
    raw = torch.randn(50, 6, generator=g, dtype=torch.float64)
    a = torch.rand(50, generator=g, dtype=torch.float64) * 6 - 3
    c, s = torch.cos(a), torch.sin(a)
    rz = torch.zeros(50, 3, 3, dtype=torch.float64)
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1.0
    torch.testing.assert_close(rotation_6d_to_matrix(rotate_6d_z(raw, a)), rz @ rotation_6d_to_matrix(raw))


def test_normalizer_fit_and_round_trip():
    x = torch.randn(10, 40, FEATURE_DIM) * 3 + 1
    x[..., 5] = 2.0  # a constant dimension gets the minimum std, not a division by zero
    n = Normalizer.fit([x[:4], x[4:]])
    y = n.normalize(x)
    assert torch.allclose(y.reshape(-1, FEATURE_DIM).mean(0)[:5], torch.zeros(5), atol=1e-4)
    assert torch.isfinite(y).all()
    assert torch.allclose(n.denormalize(y), x, atol=1e-4)
    m = Normalizer.from_arrays(n.to_arrays())
    assert torch.equal(m.mean, n.mean) and torch.equal(m.std, n.std)


def test_a_few_denormalised_columns_and_the_root_path_are_those_of_the_whole_features():
    from scenic_usd.model.features import ROOT_POS_SLICE, ROOT_ROT_SLICE, heading_from_6d
    from scenic_usd.model.scene import root_path

    x = torch.randn(3, 40, FEATURE_DIM)
    n = Normalizer(torch.randn(FEATURE_DIM), torch.rand(FEATURE_DIM) + 0.5)
    full = n.denormalize(x)
    for cols in ((132, 133, 134, 0, 3), (7,), (138, 0)):
        torch.testing.assert_close(n.denormalize_columns(x, cols), full[..., list(cols)])
        torch.testing.assert_close(n.to("cpu").denormalize_columns(x.double(), cols), full.double()[..., list(cols)])
    pos, heading = root_path(x, n)
    torch.testing.assert_close(pos, full[..., ROOT_POS_SLICE])
    torch.testing.assert_close(heading, heading_from_6d(full[..., ROOT_ROT_SLICE]))


def test_numeric_core_imports_no_usd_cli_or_viewer():
    banned = {"pxr", "click", "pyvista"}
    for folder in ("model", "diffusion", "train"):
        for path in (REPO / "scenic_usd" / folder).rglob("*.py"):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module:
                    names = [node.module]
                for name in names:
                    assert name.split(".")[0] not in banned, f"{path} imports {name}"
                    assert not name.startswith("scenic_usd.cli"), f"{path} imports {name}"
