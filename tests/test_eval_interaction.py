"""The interaction evaluation (``scenic_usd.eval.interaction``): its metrics on hand-made bodies,
the nearest-neighbour baseline, the cases of a tiny dataset with seat and lie boxes, and the
``scenic-usd eval --interaction-*`` table end to end with a tiny interaction model."""

import json
import math

import numpy as np
import pytest
import torch

from scenic_usd.data.objects import Box, box_triangles, pack_boxes
from scenic_usd.eval import interaction as I
from scenic_usd.goal import Goal
from scenic_usd.model.interaction import InteractionTarget
from scenic_usd.train.dataset import InteractionWindows, MotionWindows
from scenic_usd.train.synthetic import CLASSES, make_synthetic_dataset
from test_model_text import FakeEncoder

torch.set_num_threads(1)
T = 40
TOP = 0.45
SEAT = Box((0.0, 0.0, TOP / 2), (0.225, 0.225, TOP / 2), 0.0, "seat")
TINY = {"width": 32, "layers": 1, "heads": 4, "batch_size": 8, "warmup_steps": 1, "num_threads": 1, "steps": 2,
        "eval_windows": 8}


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float32)


def seated_motion(lift: float = 0.005) -> dict:
    """A body sitting on SEAT (facing its front, +x), its buttocks ``lift`` above the seat top."""
    rot = np.tile(np.eye(3, dtype=np.float32), (T, 22, 1, 1))
    rot[:, [1, 2]] = _ry(-math.pi / 2)  # thighs forward
    rot[:, [4, 5]] = _ry(math.pi / 2)  # shins down
    root = np.zeros((T, 3), np.float32)
    _, pts = I.body_points(root[:1], rot[:1])
    low = pts[0, I.support_points()["sit"], 2].min()  # the lowest buttock point with the pelvis at z = 0
    root[:, 2] = TOP - low + lift
    return {"root_pos": root, "local_rot": rot, "contacts": np.ones((T, 4), np.float32), "n_seed": 10}


def standing_motion(x: float = 0.7) -> dict:
    from scenic_usd.body.proxy import default_proxy

    root = np.tile(default_proxy().joints_rest[0], (T, 1)).astype(np.float32)
    root[:, 0] = x
    return {"root_pos": root, "local_rot": np.tile(np.eye(3, dtype=np.float32), (T, 22, 1, 1)),
            "contacts": np.ones((T, 4), np.float32), "n_seed": 10}


@pytest.fixture(scope="module")
def seat_case():
    target = InteractionTarget.from_frame(box_triangles([SEAT]), "sit", (0.0, 0.0, 0.0), 0.0, TOP, SEAT.half[:2])
    seed = {k: v[:10] for k, v in standing_motion().items() if k != "n_seed"}
    return I.InteractionCase("seat", "sit", target, Goal((0.0, 0.0, 0.0), 0.0, "sit", action="sit"), None, seed)


def test_a_seated_body_succeeds_with_no_gap_and_a_sunk_one_penetrates_10_cm(seat_case):
    on = I.score_motion(seated_motion(), seat_case)
    assert on["success"] == 1.0 and on["frames"] == 30
    assert on["contact_gap_cm"] == pytest.approx(0.5, abs=2.0)
    assert on["penetration_cm"] < 1.5
    sunk = I.score_motion(seated_motion(lift=-0.10), seat_case)
    assert sunk["penetration_cm"] == pytest.approx(10.0, abs=1.5)
    assert sunk["contact_gap_cm"] == pytest.approx(10.0, abs=1.0)  # still seated (pelvis 5.5 cm above the top)
    stand = I.score_motion(standing_motion(), seat_case)
    assert stand["success"] == 0.0 and math.isnan(stand["contact_gap_cm"]) and stand["penetration_cm"] == 0.0
    # 29 seated frames after the seed are not a 1 s hold
    short = seated_motion()
    short["root_pos"][-1] = standing_motion()["root_pos"][-1]
    short["local_rot"][-1] = np.eye(3)
    assert I.score_motion(short, seat_case)["success"] == 0.0


def test_recogniser_windows_cover_the_motion_from_its_end():
    j = np.arange(130)[:, None, None] * np.ones((1, 22, 3), np.float32)
    w = I.recogniser_windows(j)
    assert w.shape == (3, 40, 22, 3) and w[-1, -1, 0, 0] == 129 and w[0, 0, 0, 0] == 10
    assert I.recogniser_windows(j[:25]).shape == (1, 40, 22, 3)  # padded with its first frame
    assert I.recogniser_windows(j, start=60).shape == (1, 40, 22, 3)


# ----------------------------------------------------------------------------- a tiny dataset


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """The synthetic dataset with a seat at the end of every 4th window and a sofa to lie on at
    the end of every 4th + 2, on flat floors; its classes (and the meta's) extended by sit and lie."""
    root = make_synthetic_dataset(tmp_path_factory.mktemp("idata"), n_train=32, n_test=16, shard_size=16)
    for path in sorted(root.glob("*/shard_*.npz")):
        with np.load(path) as z:
            arrays = dict(z)
        w = len(arrays["root_pos"])
        boxes = np.zeros((w, 16, 8), np.float32)
        for i in range(w):
            x, y = (float(v) for v in arrays["root_pos"][i, -1, :2])
            if i % 4 == 0:
                boxes[i] = pack_boxes([Box((x, y, 0.22), (0.22, 0.22, 0.22), 0.3 * i, "seat"),
                                       Box((x - 0.25, y, 0.6), (0.04, 0.22, 0.2), 0.3 * i, "backrest")])
            elif i % 4 == 2:
                boxes[i] = pack_boxes([Box((x, y + 0.5, 0.21), (0.95, 0.4, 0.21), 0.2 * i, "lie")])
        arrays["boxes"] = boxes
        arrays["patch"][:] = 0.0  # flat floors: the windows' chairs (and sofas) are then one object
        np.savez(path, **arrays)
    meta = json.loads((root / "meta.json").read_text())
    meta["classes"] = list(CLASSES) + ["sit", "lie"]
    (root / "meta.json").write_text(json.dumps(meta))
    return root


@pytest.fixture(scope="module")
def test_windows(data):
    return InteractionWindows.of(MotionWindows(data, "test"))


def test_cases_of_windows_with_seat_and_lie_boxes(test_windows):
    w = test_windows
    assert len(w) == 8
    pick = I.select_cases(w, 4, seed=0)
    cases = I.interaction_cases(w, pick)
    assert sorted(c.action for c in cases) == ["lie", "lie", "sit", "sit"]  # stratified
    for c, i in zip(cases, pick):
        x, y, g, yaw = w.object_frame[i]
        seat = c.target.seat
        assert seat.origin == pytest.approx((x, y, g), abs=1e-5) and seat.yaw == pytest.approx(yaw, abs=1e-6)
        if c.action == "sit":
            assert seat.half == pytest.approx((0.22, 0.22), abs=1e-5) and seat.top == pytest.approx(0.44 - g, abs=1e-5)
        else:  # the lie box's long axis is its own x, the object frame's y
            assert seat.half == pytest.approx((0.4, 0.95), abs=1e-5) and seat.top == pytest.approx(0.42 - g, abs=1e-5)
        np.testing.assert_allclose(c.seed_motion["root_pos"], w.root_pos[i, :10], atol=1e-6)
        assert c.seed_motion["local_rot"].shape == (10, 22, 3, 3) and c.truth["root_pos"].shape == (40, 3)
        assert c.goal.action == c.action and c.goal.position == pytest.approx((x, y, g), abs=1e-5)
        assert c.target.text("seated") == "a person sits on the chair" or c.action == "lie"
        centre = seat.to_local(np.array([[x, y, g + seat.top - 0.1]]))
        assert c.target.sdf.distance(centre)[0] < -0.05  # inside the object
        np.testing.assert_array_equal(c.object_bps, w.object_bps[w.shape_ids[i]])
    # two windows with the same object share its SDF (built once)
    ids, n = np.unique(w.shape_ids, return_counts=True)
    same = np.flatnonzero(w.shape_ids == ids[np.argmax(n)])[:2]
    assert len(same) == 2
    a, b = I.interaction_cases(w, same)
    assert a.target.sdf is b.target.sdf and a.target.seat != b.target.seat
    # ... and the moved seat is the one made from scratch
    assert a.target.seat == I.interaction_cases(w, same[:1])[0].target.seat
    fresh = I.interaction_cases(w, same[1:])[0].target.seat
    for got, want in zip(b.target.seat.approach + (b.target.seat.approach_heading,),
                         fresh.approach + (fresh.approach_heading,)):
        assert got == pytest.approx(want, abs=1e-6)


def test_nearest_neighbour_continues_the_seed_for_the_requested_frames(data, test_windows):
    nn = I.NearestNeighbour.from_windows(InteractionWindows.of(MotionWindows(data, "train")))
    assert len(nn) == 16 and set(nn.actions) == {"sit", "lie"}
    case = I.interaction_cases(test_windows, [0])[0]
    a = nn.run(case, 75)
    assert a["root_pos"].shape == (85, 3) and a["local_rot"].shape == (85, 22, 3, 3) and a["contacts"].shape == (85, 4)
    np.testing.assert_allclose(a["root_pos"][:10], case.seed_motion["root_pos"], atol=1e-5)
    np.testing.assert_allclose(a["local_rot"][:10], case.seed_motion["local_rot"], atol=1e-5)
    assert len(a["entries"]) == 3 and all(nn.actions[e] == case.action for e in a["entries"])
    step = np.linalg.norm(np.diff(a["root_pos"], axis=0), axis=1)
    assert step[9] < 0.1  # continues from the seed's last frame
    b = nn.run(case, 75)
    np.testing.assert_array_equal(a["root_pos"], b["root_pos"])
    np.testing.assert_array_equal(a["local_rot"], b["local_rot"])
    # a training window's own seed and object find that window
    w = 3
    assert nn.search(I._joints(nn.root_pos[w, :10], nn.local_rot[w, :10]), nn.bps[w], nn.actions[w]) == w


# ----------------------------------------------------------------------------- the CLI


@pytest.fixture(scope="module")
def models(data, tmp_path_factory):
    from scenic_usd.eval.recogniser import ActionRecogniser, RecogniserConfig, save_recogniser
    from scenic_usd.model.objects import OBJECT_DIM
    from scenic_usd.train import train

    root = tmp_path_factory.mktemp("imodels")
    train(data, root / "nav", {**TINY, "steps": 1}, text_encoder=FakeEncoder(), progress=False)
    train(data, root / "sit", {**TINY, "object_dim": OBJECT_DIM, "scene_embedding": False},
          text_encoder=FakeEncoder(), progress=False)
    torch.manual_seed(0)
    save_recogniser(ActionRecogniser(RecogniserConfig(tuple(CLASSES) + ("sit", "lie"))).eval(), root / "rec",
                    {"test_accuracy": 0.5})
    return root


def test_eval_interaction_table_end_to_end(data, models, tmp_path, monkeypatch):
    from click.testing import CliRunner

    import scenic_usd.model.text as text
    from scenic_usd.cli.main import cli

    monkeypatch.setattr(text, "SentenceEncoder", FakeEncoder)  # the phase texts are new to the tiny models
    out = tmp_path / "eval.json"
    base = ["eval", "--data", str(data), "--windows", "0", "--model", str(models / "nav"),
            "--recogniser", str(models / "rec"), "--sampler", "ddim", "--steps", "2", "--no-guidance", "--repeats", "1"]
    res = CliRunner().invoke(cli, base + ["--interaction-windows", "2", "--interaction-model", str(models / "sit"),
                                          "--json", str(out), "--markdown", str(tmp_path / "eval.md")])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "eval.md").read_text()
    assert md.startswith("Interaction: 2 test windows") and "(1 sit, 1 lie)" in md
    for name in ("| Metric", "ground truth", "scenic", "nearest neighbour", "Penetration cm", "Contact gap cm",
                 "Success", "FID", "Text acc.", "Frames"):
        assert name in md, name
    assert "Test split" not in md  # --windows 0: no navigation table
    doc = json.loads(out.read_text())["interaction"]
    assert [r["name"] for r in doc["results"]] == ["ground truth", "scenic", "nearest neighbour"]
    assert [c["action"] for c in doc["cases"]] == ["sit", "lie"] or [c["action"] for c in doc["cases"]] == ["lie", "sit"]
    gt, scenic, nn = (r["summary"] for r in doc["results"])
    assert gt["frames"]["mean"] == 30 and scenic["frames"]["mean"] >= 30
    assert nn["frames"]["mean"] == scenic["frames"]["mean"]  # as long as the scenic runs
    assert 0.0 <= scenic["success"]["mean"] <= 1.0 and np.isfinite(scenic["penetration_cm"]["mean"])

    # forked workers give the same numbers (the seeds depend on the case and repeat only)
    res = CliRunner().invoke(cli, base + ["--interaction-windows", "2", "--interaction-model", str(models / "sit"),
                                          "--workers", "2", "--json", str(tmp_path / "w2.json")])
    assert res.exit_code == 0, res.output
    again = json.loads((tmp_path / "w2.json").read_text())["interaction"]["results"]
    for a, b in zip(doc["results"], again):
        for k, v in a["summary"].items():
            assert b["summary"][k]["mean"] == pytest.approx(v["mean"], rel=1e-4, abs=1e-6, nan_ok=True), (a["name"], k)
    # a navigation model is not an interaction model; without --interaction-model and no shipped one:
    # one line, exit 2
    res = CliRunner().invoke(cli, base + ["--interaction-model", str(models / "nav")])
    assert res.exit_code == 2 and "not an interaction model" in res.output and "Traceback" not in res.output
    import scenic_usd.generate as generate

    monkeypatch.setattr(generate, "DEFAULT_INTERACTION_MODEL", tmp_path / "none")
    res = CliRunner().invoke(cli, base + ["--interaction-windows", "2"])
    assert res.exit_code == 2 and "no shipped interaction model" in res.output and "Traceback" not in res.output
