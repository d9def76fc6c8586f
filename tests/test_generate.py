"""``scenic-usd generate`` plumbing with a tiny model trained here on synthetic windows.

These tests check the stage side (layers, variants, validation, UsdSkel equals our FK,
determinism, atomicity, bad input); how well the shipped model moves is checked in
tests/test_shipped_model.py.
"""

import json
import os
import shutil
import stat

import numpy as np
import pytest
import torch
from pxr import Usd, UsdGeom, UsdSkel

from conftest import SAMPLES
from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.errors import InputError
from scenic_usd.generate import GenerateOptions, generate
from scenic_usd.stage.summary import MOTION_VARIANT_SET
from scenic_usd.stage.validate import ERROR, validate_stage
from test_model_text import FakeEncoder

TINY = {"width": 64, "layers": 2, "heads": 4, "batch_size": 8, "warmup_steps": 2, "steps": 4,
        "checkpoint_every": 4, "log_every": 2, "eval_windows": 8, "num_threads": 1}


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from scenic_usd.train import train
    from scenic_usd.train.synthetic import make_synthetic_dataset

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("tiny")
    data = make_synthetic_dataset(root / "data", n_train=16, n_test=8, shard_size=16)
    metrics = train(data, root / "run", TINY, text_encoder=FakeEncoder(), progress=False)
    return metrics["model_dir"]


@pytest.fixture
def stairs(tmp_path):
    path = tmp_path / "stairs.usda"
    shutil.copy(SAMPLES / "stairs.usda", path)
    return path


def test_layers_validate_and_usdskel_equals_fk(tiny_model, stairs):
    result = generate(stairs, GenerateOptions(model=tiny_model, samples=2, max_segments=2, sampler="ddim", steps=2),
                      text_encoder=FakeEncoder())
    stage = Usd.Stage.Open(str(stairs))
    assert [str(f) for f in validate_stage(stage) if f.severity == ERROR] == []
    character = stage.GetPrimAtPath("/World/Character")
    vset = character.GetVariantSets().GetVariantSet(MOTION_VARIANT_SET)
    assert vset.GetVariantNames() == ["sample_000", "sample_001"]
    for k, sample in enumerate(result.samples):
        vset.SetVariantSelection(f"sample_{k:03d}")
        root = UsdSkel.Root(stage.GetPrimAtPath("/World/Character/Motion"))
        cache = UsdSkel.Cache()
        cache.Populate(root, Usd.TraverseInstanceProxies())
        query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/World/Character/Motion/Skeleton")))
        expected, _ = forward_kinematics(sample.root_pos, sample.local_rot)
        for frame in (0, len(sample.root_pos) // 2, len(sample.root_pos) - 1):
            xf = query.ComputeJointSkelTransforms(frame)
            got = np.array([[m[3][0], m[3][1], m[3][2]] for m in xf])
            assert np.abs(got - expected[frame]).max() < 1e-4
        for layer in result.sample_layers:
            sample_stage = Usd.Stage.Open(str(layer))
            assert [str(f) for f in validate_stage(sample_stage) if f.severity == ERROR] == []
    assert stage.GetTimeCodesPerSecond() == 30 and stage.GetEndTimeCode() == max(len(s.root_pos) for s in
                                                                                   result.samples) - 1


def test_shot_layer_leaves_input_untouched_and_rerun_replaces(tiny_model, stairs, tmp_path):
    before = stairs.read_bytes()
    shot = tmp_path / "shot.usda"
    opts = GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2)
    generate(stairs, opts, output=shot, text_encoder=FakeEncoder())
    assert stairs.read_bytes() == before
    stage = Usd.Stage.Open(str(shot))
    assert stage.GetRootLayer().subLayerPaths[0] == "stairs.usda"
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and stage.GetRootLayer().timeCodesPerSecond == 30
    assert stage.GetPrimAtPath("/World/Character/Motion/Animation")
    first_runs = list((tmp_path / "shot.motion").iterdir())
    opts.samples, opts.seed = 2, 5
    generate(stairs, opts, output=shot, text_encoder=FakeEncoder())
    runs = [p for p in (tmp_path / "shot.motion").iterdir()]
    assert len(runs) == 1 and runs != first_runs  # the earlier run's folder is gone
    assert len(list(runs[0].glob("sample_*.usdc"))) == 2


def test_keep_adds_takes_beside_the_earlier_ones(tiny_model, stairs, tmp_path):
    """Animators compare takes: --keep leaves the earlier samples selectable and adds the new ones
    after them (their seeds continue), selected; without it a re-run replaces them."""
    shot = tmp_path / "shot.usda"
    opts = GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2, seed=5)
    first = generate(stairs, opts, output=shot, text_encoder=FakeEncoder())
    opts.keep, opts.samples = True, 2
    second = generate(stairs, opts, output=shot, text_encoder=FakeEncoder())
    assert [s.seed for s in second.samples] == [6, 7]
    stage = Usd.Stage.Open(str(shot))
    vset = stage.GetPrimAtPath("/World/Character").GetVariantSets().GetVariantSet(MOTION_VARIANT_SET)
    assert vset.GetVariantNames() == ["sample_000", "sample_001", "sample_002"]
    assert vset.GetVariantSelection() == "sample_001"  # the first new take
    assert first.sample_layers[0].is_file()  # the kept take's payload is still there
    for name in vset.GetVariantNames():
        vset.SetVariantSelection(name)
        assert stage.GetPrimAtPath("/World/Character/Motion/Animation")
    assert [str(f) for f in validate_stage(stage) if f.severity == ERROR] == []
    opts.keep, opts.samples = False, 1
    generate(stairs, opts, output=shot, text_encoder=FakeEncoder())
    stage = Usd.Stage.Open(str(shot))
    vset = stage.GetPrimAtPath("/World/Character").GetVariantSets().GetVariantSet(MOTION_VARIANT_SET)
    assert vset.GetVariantNames() == ["sample_000"] and len(list((tmp_path / "shot.motion").iterdir())) == 1


def test_same_seed_same_layer(tiny_model, stairs, tmp_path):
    opts = GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2, seed=3)
    a = generate(stairs, opts, output=tmp_path / "a.usda", text_encoder=FakeEncoder())
    b = generate(stairs, opts, output=tmp_path / "b.usda", text_encoder=FakeEncoder())
    assert a.sample_layers[0].read_bytes() == b.sample_layers[0].read_bytes()


def test_arrays_only_api_writes_nothing(tiny_model, stairs):
    before = sorted(p.name for p in stairs.parent.iterdir())
    result = generate(Usd.Stage.Open(str(stairs)), GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim",
                                                                   steps=2), write=False, text_encoder=FakeEncoder())
    assert result.samples[0].local_rot.shape[1:] == (22, 3, 3)
    assert sorted(p.name for p in stairs.parent.iterdir()) == before


def test_crash_mid_run_leaves_stage_unchanged(tiny_model, stairs, monkeypatch):
    from scenic_usd.stage import motion_layers

    before = stairs.read_bytes()

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(motion_layers, "compose_samples", boom)
    with pytest.raises(KeyboardInterrupt):
        generate(stairs, GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2),
                 text_encoder=FakeEncoder())
    assert stairs.read_bytes() == before
    assert not [p for p in stairs.parent.rglob("*.usdc")]  # no half-written sample layer left


def _stage_with(tmp_path, edit):
    from scenic_usd.stage.contract import open_stage, save_stage

    path = tmp_path / "s.usda"
    shutil.copy(SAMPLES / "stairs.usda", path)
    stage = open_stage(path)
    edit(stage)
    save_stage(stage)
    return path


@pytest.mark.parametrize("edit, where, needle", [
    (lambda s: [s.RemovePrim(p.GetPath()) for p in list(s.GetPrimAtPath("/World/Goals").GetChildren())],
     "/World/Goals", "no goals"),
    (lambda s: s.GetPrimAtPath("/World/Goals/Goal_001").GetAttribute("xformOp:translate").Set((30.0, 0, 0)),
     "/World/Goals/Goal_001", "off the walkable surface"),
    (lambda s: s.GetPrimAtPath("/World/Goals/Goal_001").GetAttribute("xformOp:translate").Set((3.0, 0, 2.0)),
     "/World/Goals/Goal_001", "unreachable"),
    (lambda s: s.GetPrimAtPath("/World/Goals/Goal_000").GetAttribute("xformOp:translate").Set((0.0, 0, 0.5)),
     "/World/Goals/Goal_000", "inside scene geometry"),
    (lambda s: s.GetPrimAtPath("/World/Character").GetAttribute("scenic:character:startPosition").Set((0.0, 0, 0.5)),
     "/World/Character", "inside scene geometry"),
])
def test_bad_input_names_the_prim(tiny_model, tmp_path, cli, edit, where, needle):
    path = _stage_with(tmp_path, edit)
    before = path.read_bytes()
    r = cli("generate", path, "--model", tiny_model)
    assert r.exit_code == 2, r.output
    last = [l for l in r.output.splitlines() if l.startswith("error: ")]
    assert len(last) == 1 and where in last[0] and needle in last[0], r.output
    assert path.read_bytes() == before


def test_no_scene_geometry(tiny_model, tmp_path, cli, simple_stage):
    r = cli("generate", simple_stage, "--model", tiny_model)
    assert r.exit_code == 2 and "no scene geometry" in r.output


def test_centimetre_y_up_stage_works(tiny_model, tmp_path):
    """A DCC stage in centimetres with Y up: goals and the floor are converted on read."""
    from scenic_usd.goal import Goal
    from scenic_usd.stage.character import CharacterStart, define_character
    from scenic_usd.stage.goals import add_goal

    path = tmp_path / "dcc.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    floor.CreatePointsAttr([(-400, 0, -400), (400, 0, -400), (400, 0, 400), (-400, 0, 400)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    define_character(stage, CharacterStart((0.0, 0.0, 0.0), 0.0))
    add_goal(stage, Goal((1.5, 0.0, 0.0), 0.0, "walk forward"))
    stage.GetRootLayer().Save()
    result = generate(path, GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2),
                      text_encoder=FakeEncoder(), write=False)
    assert np.isfinite(result.samples[0].root_pos).all()
    assert abs(result.samples[0].root_pos[0, 2] - 0.93) < 0.1  # pelvis height in metres, Z up


def test_cli_json(tiny_model, stairs, cli, monkeypatch):
    import scenic_usd.model.text as text

    monkeypatch.setattr(text, "SentenceEncoder", FakeEncoder)
    r = cli("generate", stairs, "--model", tiny_model, "--max-segments", "1", "--sampler", "ddim", "--steps", "2",
            "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.output[r.output.index("{"):])
    assert info["samples"][0]["frames"] > 10


def test_user_smpl_mesh_replaces_the_proxy(tiny_model, stairs, tmp_path):
    from test_smpl_model import fake_smpl

    model_file = tmp_path / "SMPL_NEUTRAL.npz"
    np.savez(model_file, **fake_smpl())
    result = generate(stairs, GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2,
                                              body_model=str(model_file)), text_encoder=FakeEncoder())
    layer = Usd.Stage.Open(str(result.sample_layers[0]))
    body = UsdGeom.Mesh(layer.GetPrimAtPath("/Character/Motion/Body"))
    assert len(body.GetPointsAttr().Get()) == 200
    binding = UsdSkel.BindingAPI(body.GetPrim())
    assert binding.GetJointIndicesPrimvar().GetElementSize() == 4
    assert [str(f) for f in validate_stage(layer) if f.severity == ERROR] == []


@pytest.mark.parametrize("name", ["stairs.usda", "flat.usda", "rough.usda", "room.usda"])
def test_every_sample_generates_valid_layers(tiny_model, tmp_path, name):
    path = tmp_path / name
    shutil.copy(SAMPLES / name, path)
    result = generate(path, GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2),
                      output=tmp_path / f"shot_{name}", text_encoder=FakeEncoder())
    stage = Usd.Stage.Open(str(result.written))
    assert [str(f) for f in validate_stage(stage) if f.severity == ERROR] == []
    for layer in result.sample_layers:
        assert [str(f) for f in validate_stage(Usd.Stage.Open(str(layer))) if f.severity == ERROR] == []


def test_written_motion_follows_the_umask(tiny_model, stairs, tmp_path):
    # issue 16: a 0700 run folder hides the payloads from a render farm or another artist
    old = os.umask(0o022)
    try:
        result = generate(stairs, GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2),
                          output=tmp_path / "shot.usda", text_encoder=FakeEncoder())
    finally:
        os.umask(old)
    run_dir = result.sample_layers[0].parent
    assert stat.S_IMODE(run_dir.stat().st_mode) == 0o755
    assert stat.S_IMODE(result.sample_layers[0].stat().st_mode) == 0o644
    assert stat.S_IMODE(result.written.stat().st_mode) == 0o644


def _arrays(tiny_model, stairs, seed):
    opts = GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2, seed=seed)
    return generate(stairs, opts, write=False, text_encoder=FakeEncoder()), opts


def test_writer_gives_up_on_a_held_stage_lock_with_one_line(tiny_model, stairs, monkeypatch):
    # issue 16: two runs on one stage must not interleave; one held too long is an error, not a loss
    import fcntl

    from scenic_usd.generate import _write
    from scenic_usd.stage import motion_layers

    result, opts = _arrays(tiny_model, stairs, 1)
    before = stairs.read_bytes()
    monkeypatch.setattr(motion_layers, "LOCK_TIMEOUT_S", 0.3)
    with open(f"{stairs}.lock", "a") as other:  # another writer holds the stage
        fcntl.flock(other, fcntl.LOCK_EX)
        with pytest.raises(InputError) as info:
            _write(result, stairs, None, opts)
    message = str(info.value)
    assert str(stairs) in message and "\n" not in message and "writing" in message
    assert stairs.read_bytes() == before
    assert not list(stairs.parent.rglob("*.usdc"))  # nothing half-written
    _write(result, stairs, None, opts)  # released: the next writer goes ahead
    assert result.written == stairs


def test_two_writers_on_one_stage_take_turns(tiny_model, stairs, monkeypatch):
    """Two runs writing one stage at once: before the lock, one run's cleanup deleted the
    payloads the other had just composed, and the character vanished."""
    import threading
    import time

    from scenic_usd.generate import _write
    from scenic_usd.stage import motion_layers

    runs = [_arrays(tiny_model, stairs, seed) for seed in (1, 2)]
    compose = motion_layers.compose_samples

    def slow_compose(*a, **k):  # widen the window in which the two writers overlap
        time.sleep(0.3)
        return compose(*a, **k)

    monkeypatch.setattr(motion_layers, "compose_samples", slow_compose)
    errors = []

    def write(result, opts):
        try:
            _write(result, stairs, None, opts)
        except BaseException as exc:  # noqa: BLE001 (reported below)
            errors.append(exc)

    threads = [threading.Thread(target=write, args=run) for run in runs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    stage = Usd.Stage.Open(str(stairs))
    character = stage.GetPrimAtPath("/World/Character")
    vset = character.GetVariantSets().GetVariantSet(MOTION_VARIANT_SET)
    assert vset.GetVariantNames() == ["sample_000"]
    assert stage.GetPrimAtPath("/World/Character/Motion/Animation")  # its payload is there
    last = [r for r, _ in runs if r.sample_layers and r.sample_layers[0].exists()]
    assert len(last) == 1  # the later run replaced the earlier, as a re-run does
    assert [str(f) for f in validate_stage(stage) if f.severity == ERROR] == []


def test_a_shot_in_a_new_folder_is_written(tiny_model, stairs, tmp_path):
    # the writer's lock lives beside the root layer: its folder may not exist yet
    result = generate(stairs, GenerateOptions(model=tiny_model, max_segments=1, sampler="ddim", steps=2),
                      output=tmp_path / "new" / "deeper" / "shot.usda", text_encoder=FakeEncoder())
    assert result.written.exists()
