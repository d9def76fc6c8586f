"""Dataset build: shard contract, split by clip, resume, stats, reader and CLI (synthetic clips)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.rotations import rotation_6d_to_matrix
from scenic_usd.data.build import assign_split, build_dataset, segment_starts
from scenic_usd.data.fitting import SOLE_HEIGHTS, sample_heights
from scenic_usd.data.patches import PATCH_CELL, PatchDB, pixel_centres
from scenic_usd.data.shards import SHARD_KEYS, check_shard, load_split, shard_paths
from scenic_usd.data.stats import dataset_stats, format_stats
from scenic_usd.data.synthetic import step_patch, walking_clip
from scenic_usd.errors import InputError
from scenic_usd.motion.labels import LABELS

FRAMES = 90  # segments at 0 and 30 -> 2 segments per clip


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    root = tmp_path_factory.mktemp("src")
    (root / "clips").mkdir()
    specs = {
        "walk_flat": dict(),
        "walk_fast": dict(speed=1.1),
        "walk_step": dict(step=(0.05, 0.2)),
        "walk_step_low": dict(step=(-0.3, 0.12)),
        "walk_slow": dict(speed=0.6, period=1.2),
    }
    for name, kw in specs.items():
        clip = walking_clip(FRAMES, **kw)
        np.savez(root / "clips" / f"{name}.npz", **clip.to_arrays())
    u = pixel_centres()
    slope = np.broadcast_to(0.1 * u[None, :], (128, 128)).astype(np.float32)
    heights = np.stack([np.zeros((128, 128), np.float32), slope - slope.mean(), step_patch(0.05, 0.2),
                        step_patch(-0.3, 0.12), step_patch(0.5, 0.2)])
    db = PatchDB(heights, np.array(["flat", "slope", "stairs", "stairs", "stairs"]), np.zeros((5, 5), np.float32),
                 np.array(["synthetic"]), PATCH_CELL, {"n_patches": 5, "seed": 0})
    db_path = db.save(root / "tiny_patches.npz")
    return root, db_path


@pytest.fixture(scope="module")
def built(source, tmp_path_factory):
    root, db_path = source
    out = tmp_path_factory.mktemp("ds")
    meta = build_dataset(root, out, workers=1, patch_db=str(db_path), variants=2, test_fraction=0.25,
                         shard_size=20, progress=False)
    return out, meta


def test_segments_and_split_rules():
    assert segment_starts(59) == [] and segment_starts(60) == [0]
    assert segment_starts(90) == [0, 30] and segment_starts(105) == [0, 30, 45]
    rels = [f"clips/c{i}.npz" for i in range(40)]
    a = assign_split(rels, seed=0)
    assert a == assign_split(list(reversed(rels)), seed=0)  # per clip, not by order
    assert 1 <= sum(v == "test" for v in a.values()) <= 10
    assert set(assign_split(rels[:2], seed=0).values()) == {"train", "test"}  # never an empty test split
    # a class held by >= 3 clips, none of them in test, gets one clip moved to test
    train_only = [r for r in rels if a[r] == "train"][:3]
    b = assign_split(rels, seed=0, classes={r: {"lie"} for r in train_only})
    assert [b[r] for r in train_only].count("test") == 1
    assert {r: v for r, v in b.items() if r not in train_only} == {r: v for r, v in a.items() if r not in train_only}
    c = assign_split(rels, seed=0, classes={r: {"lie"} for r in train_only[:2]})  # two clips: left alone
    assert c == a


def test_shards_follow_the_contract(built):
    out, meta = built
    total = 0
    for split in ("train", "test"):
        paths = shard_paths(out, split)
        assert paths, split
        for p in paths:
            with np.load(p, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            assert set(arrays) == set(SHARD_KEYS)
            w = check_shard(arrays, str(p))
            total += w
            assert arrays["patch_cell"].dtype == np.float32 and arrays["patch_cell"] == np.float32(PATCH_CELL)
            assert arrays["classes"].tolist() == list(LABELS)
            assert arrays["texts"].dtype.kind == "U" and arrays["sources"].dtype.kind == "U"
            assert set(np.unique(arrays["contacts"])) <= {0.0, 1.0}
            r = rotation_6d_to_matrix(arrays["rot6d"].astype(np.float64))
            np.testing.assert_allclose(r[..., :2, :].reshape(arrays["rot6d"].shape), arrays["rot6d"], atol=1e-6)
        assert len(paths) == -(-meta["counts"][split]["windows"] // 20)  # shard_size 20
    # 5 clips x 2 segments x 2 variants x 2 windows x 2 (mirror)
    assert total == 5 * 2 * 2 * 2 * 2 == meta["counts"]["train"]["windows"] + meta["counts"]["test"]["windows"]
    m = json.loads((out / "meta.json").read_text())
    assert m["fps"] == 30 and m["window"] == 40 and m["seed_frames"] == 10 and m["classes"] == list(LABELS)
    assert "custom" in m["datasets"] and m["fit_error_cm"]["after_refinement_mean"] < 2.0


def test_split_is_by_clip(built):
    out, meta = built
    seen = {}
    for split in ("train", "test"):
        d = load_split(out, split)
        used = set(d["sources"][np.unique(d["source_ids"])].tolist())
        seen[split] = used
        for rel in used:
            assert meta["clips"][rel]["split"] == split
    assert seen["train"] and seen["test"] and not (seen["train"] & seen["test"])


def test_motion_stands_on_its_patch(built):
    out, _ = built
    d = load_split(out, "train")
    assert isinstance(d["patch"], np.ndarray)
    rot = rotation_6d_to_matrix(np.asarray(d["rot6d"], dtype=np.float64))
    pos, _ = forward_kinematics(np.asarray(d["root_pos"], dtype=np.float64), rot)
    feet = pos[:, :, [7, 8, 10, 11]]
    errs = []
    for w in range(len(feet)):
        c = d["contacts"][w] > 0.5
        f = feet[w][c]
        h = sample_heights(np.asarray(d["patch"][w]), f[:, :2], float(d["patch_cell"]))
        errs.append(np.abs(f[:, 2] - np.repeat(SOLE_HEIGHTS[None], len(c), 0)[c] - h))
    e = np.concatenate(errs)
    assert e.size > 0 and e.mean() < 0.01 and e.max() < 0.035
    # the patch is centred on the motion: pelvis within the patch
    assert np.abs(np.asarray(d["root_pos"])[..., :2]).max() < 64 * PATCH_CELL


def test_several_shards_concatenate(built):
    out, meta = built
    d = load_split(out, "train")
    assert len(shard_paths(out, "train")) > 1
    assert len(d["root_pos"]) == meta["counts"]["train"]["windows"]
    assert d["text_ids"].max() < len(d["texts"]) and d["label_ids"].max() < len(d["classes"])
    single = load_split(out, "test") if len(shard_paths(out, "test")) == 1 else None
    if single is not None:
        assert isinstance(single["patch"], np.memmap)


def test_resume_skips_done_clips(source, tmp_path):
    root, db_path = source
    kw = dict(workers=1, patch_db=str(db_path), variants=1, mirror=False, test_fraction=0.25, progress=False)
    m1 = build_dataset(root, tmp_path, **kw)
    assert m1["timing"]["clips_processed"] == 5
    parts = sorted((tmp_path / "parts").glob("*.npz"))
    mtimes = [p.stat().st_mtime_ns for p in parts]
    before = {s: [np.load(p)["root_pos"].copy() for p in shard_paths(tmp_path, s)] for s in ("train", "test")}
    m2 = build_dataset(root, tmp_path, **kw)
    assert m2["timing"]["clips_processed"] == 0 and m2["timing"]["clips_skipped_done"] == 5
    assert [p.stat().st_mtime_ns for p in parts] == mtimes
    for s in ("train", "test"):
        after = [np.load(p)["root_pos"] for p in shard_paths(tmp_path, s)]
        assert all(np.array_equal(a, b) for a, b in zip(before[s], after))
    os.remove(tmp_path / "parts" / "clips__walk_step.json")  # one clip unfinished
    m3 = build_dataset(root, tmp_path, **kw)
    assert m3["timing"]["clips_processed"] == 1
    m4 = build_dataset(root, tmp_path, **dict(kw, variants=2))  # other options: everything again
    assert m4["timing"]["clips_processed"] == 5
    assert not [p for p in tmp_path.rglob("*") if p.name.startswith(".")]  # atomic writes leave no temporaries


def test_parallel_build_matches_serial(source, tmp_path):
    root, db_path = source
    kw = dict(patch_db=str(db_path), variants=1, mirror=False, limit_clips=2, progress=False, test_fraction=0.5)
    m1 = build_dataset(root, tmp_path / "a", workers=1, **kw)
    m2 = build_dataset(root, tmp_path / "b", workers=2, **kw)
    assert m1["counts"] == m2["counts"]
    for s in ("train", "test"):
        a, b = load_split(tmp_path / "a", s), load_split(tmp_path / "b", s)
        np.testing.assert_allclose(a["root_pos"], b["root_pos"])
        np.testing.assert_array_equal(a["patch"], b["patch"])


def test_stats_table(built):
    out, meta = built
    st = dataset_stats(out)
    for split in ("train", "test"):
        frames = sum(meta["clips"][r]["frames"] for r, c in meta["clips"].items() if c["split"] == split)
        assert sum(st["splits"][split]["minutes"].values()) == pytest.approx(frames / 30 / 60, rel=1e-3)
        assert st["splits"][split]["windows"] == meta["counts"][split]["windows"]
        # window minutes: every frame of every window (variants and mirrors included)
        wm = sum(st["splits"][split]["window_minutes"].values())
        assert wm == pytest.approx(meta["counts"][split]["windows"] * 40 / 30 / 60)
    # the top-level summary: minutes and windows per class, source and style; distinct texts
    assert st["total_minutes"] == pytest.approx(sum(c["frames"] for c in meta["clips"].values()) / 30 / 60)
    assert st["classes"]["walk"]["minutes"] > 0 and st["classes"]["walk"]["windows"] > 0
    assert sum(v["windows"] for v in st["classes"].values()) == sum(c["windows"] for c in meta["counts"].values())
    assert st["sources"] == {"custom": {"minutes": pytest.approx(st["total_minutes"], abs=1e-3),
                                        "windows": sum(c["windows"] for c in meta["counts"].values())}}
    assert st["styles"] == {} and st["distinct_texts"] == meta["distinct_texts"] >= 1
    table = format_stats(st)
    assert table.splitlines()[0].startswith("| class | train min | test min")
    assert "| source | minutes | windows |" in table and "distinct texts:" in table
    assert any(line.startswith("| walk |") for line in table.splitlines())
    with pytest.raises(InputError):
        dataset_stats(out / "train")


def test_cli(source, built, tmp_path):
    from scenic_usd.cli.dataset import dataset

    root, db_path = source
    r = CliRunner()
    for args in (["--help"], ["build", "--help"], ["stats", "--help"]):
        res = r.invoke(dataset, args)
        assert res.exit_code == 0 and "Example:\n" in res.output
    res = r.invoke(dataset, ["build", "--source", str(root), "-o", str(tmp_path / "o"), "--workers", "1",
                             "--patch-db", str(db_path), "--limit-clips", "2", "--variants", "1", "--quiet"])
    assert res.exit_code == 0, res.output
    assert "windows" in res.output and (tmp_path / "o" / "meta.json").is_file()
    res = r.invoke(dataset, ["stats", str(tmp_path / "o"), "--json"])
    st = json.loads(res.output)
    assert {"total_minutes", "classes", "sources", "styles", "distinct_texts"} <= set(st)
    assert all(set(v) == {"minutes", "windows"} for k in ("classes", "sources", "styles") for v in st[k].values())
    res = r.invoke(dataset, ["build", "--source", str(root), "-o", str(tmp_path / "own"), "--workers", "1",
                             "--patches", "60", "--limit-clips", "1", "--variants", "1", "--no-mirror", "--quiet"])
    assert res.exit_code == 0, res.output
    assert len(PatchDB.load(tmp_path / "own" / "patches.npz")) == 60  # built its own (procedural: no heightmap)
    res = r.invoke(dataset, ["stats", str(built[0]), "--json"])
    assert res.exit_code == 0 and "walk" in json.loads(res.output)["splits"]["train"]["minutes"]
    res = r.invoke(dataset, ["stats", str(built[0])])
    assert res.exit_code == 0 and "| walk |" in res.output
    for bad in (tmp_path / "missing", tmp_path / "empty"):
        if bad.name == "empty":
            bad.mkdir()
        res = r.invoke(dataset, ["build", "--source", str(bad), "-o", str(tmp_path / "x")])
        assert res.exit_code == 2
        assert res.output.startswith("error: ") and len(res.output.strip().splitlines()) == 1
    res = r.invoke(dataset, ["stats", str(tmp_path / "missing")])
    assert res.exit_code == 2


def test_bad_input_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        build_dataset(tmp_path / "nope", tmp_path / "out")
    with pytest.raises(InputError, match="no motion clips"):
        build_dataset(tmp_path, tmp_path / "out")
    with pytest.raises(InputError):
        load_split(tmp_path, "train")
    assert not Path(tmp_path / "out").exists()


def test_export_usd_writes_a_valid_stage(tmp_path, cli):
    from pxr import Usd, UsdSkel

    from scenic_usd.stage.validate import ERROR, validate_stage
    from scenic_usd.train.synthetic import make_synthetic_dataset

    data = make_synthetic_dataset(tmp_path / "d", n_train=4, n_test=2, shard_size=4)
    out = tmp_path / "w.usda"
    r = cli("dataset", "export-usd", data, "--index", "3", "-o", out)
    assert r.exit_code == 0, r.output
    stage = Usd.Stage.Open(str(out))
    assert [str(f) for f in validate_stage(stage) if f.severity == ERROR] == []
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/World/Character/Motion/Animation"))
    assert len(anim.GetTranslationsAttr().GetTimeSamples()) == 40
    assert stage.GetEndTimeCode() == 39
    r = cli("dataset", "export-usd", data, "--index", "99", "-o", out)
    assert r.exit_code == 2 and "windows" in r.output


def test_floor_segments_keep_their_boxes_in_the_patch_frame():
    from scenic_usd.data.build import BuildOptions, clip_windows
    from scenic_usd.data.objects import Box, ObjectTrack, unpack_boxes

    clip = walking_clip(FRAMES)
    clip.labels = np.full(FRAMES, "walk")
    clip.texts = np.full(FRAMES, "a person walks")
    step = Box((float(clip.root_pos[45, 0]), 0.0, 0.1), (0.3, 0.5, 0.1), 0.0, "obstacle")
    seat = Box((float(clip.root_pos[-1, 0]) + 1.0, 0.0, 0.22), (0.25, 0.25, 0.22), 0.0, "seat")
    clip.meta.update(terrain="floor", objects=[ObjectTrack(step, 0, 60).to_dict(), ObjectTrack(seat, 60, 90).to_dict()])
    flat = np.zeros((1, 128, 128), np.float32)
    arrays, texts, st = clip_windows(clip, flat, np.array(["flat"]), BuildOptions(variants=1, mirror=True))
    assert st["floor_segments"] == st["segments"] == 2 and texts == ["a person walks"]
    # segment 0, window 0 (frames 0-39): the step only; its mirror has it mirrored
    first, mirrored = unpack_boxes(arrays["boxes"][0]), unpack_boxes(arrays["boxes"][1])
    assert [b.kind for b in first] == ["obstacle"] and mirrored[0].centre[1] == pytest.approx(-first[0].centre[1])
    # the step is rasterised into the patch (floor at 0, top 0.2 m), in the same frame as the motion
    patch = arrays["patch"][0]
    assert set(np.unique(patch)) <= {0.0, np.float32(0.2)} and (patch > 0.1).sum() > 100
    b = first[0]
    assert sample_heights(patch, np.array([b.centre[:2]]), PATCH_CELL)[0] == pytest.approx(0.2)
    # segment 1 (frames 30-89), window at 20 (frames 50-89) sees the seat (frames 60-90), not rasterised
    last = unpack_boxes(arrays["boxes"][-1])
    assert {x.kind for x in last} == {"obstacle", "seat"}
    assert arrays["boxes"].shape[1:] == (16, 8) and arrays["patch"].max() == pytest.approx(0.2)


def test_export_shows_a_windows_boxes_as_labelled_meshes():
    import math

    from scenic_usd.stage.window import _box_part
    from scenic_usd.data.objects import Box

    part = _box_part(Box((1.0, 2.0, 0.5), (0.5, 0.25, 0.5), math.pi / 2, "seat"), "seat_0")
    v = np.asarray(part.points)
    np.testing.assert_allclose(v.min(0), [0.75, 1.5, 0.0], atol=1e-6)  # turned 90 deg: x and y extents swap
    np.testing.assert_allclose(v.max(0), [1.25, 2.5, 1.0], atol=1e-6)
    assert part.labels == {"class": ["seat"]} and list(part.face_counts) == [4] * 6
    assert sorted(set(part.face_indices.tolist())) == list(range(8))
