"""scenic_usd.model.runtime: every runtime matches eager within 1e-4; the ONNX export is cached,
checked on every load and falls back to eager cleanly."""

import copy
import shutil

import pytest
import torch

from scenic_usd.model import runtime as rtm
from scenic_usd.model.denoiser import Denoiser, DenoiserConfig
from scenic_usd.model.runtime import TOLERANCE, check_inputs, make_runtime

SMALL = dict(width=32, layers=2, heads=2)
# the optional inputs absent: no scene tokens, no skip connection (alpha_bar unused); a goal token
BARE = DenoiserConfig(**SMALL, scene_embedding=False, canonicalization=False, skip_connection=False)


def _calls(model, batch):
    """(args, kwargs) pairs at ``batch``: with and without text_drop, and in the pipeline's
    style (t and alpha_bar as one value for all windows, inputs the model does not use passed)."""
    kw = check_inputs(model, batch, seed=7)
    out = [((), kw), ((), {k: v for k, v in kw.items() if k != "text_drop"})]
    pos = (kw["x_t"], int(kw["t"][0]), kw["seed"], kw["text"], kw.get("scene"), kw.get("goal", torch.zeros(batch, 5)))
    out.append((pos, {"alpha_bar": 0.5 if "alpha_bar" in kw else None, "text_drop": torch.tensor([True] * batch)}))
    return out


def _assert_matches(rt, model, batches=(1, 4)):
    for b in batches:
        for args, kw in _calls(model, b):
            with torch.inference_mode():
                ref = model(*args, **kw)
            got = rt(*args, **kw)
            assert got.shape == ref.shape == (b, 40, 139)
            assert (got - ref).abs().max().item() <= TOLERANCE, (rt.kind, b, sorted(kw))


@pytest.fixture(scope="module")
def bare():
    torch.manual_seed(0)
    return Denoiser(BARE).eval()


@pytest.fixture(scope="module")
def shipped():
    from scenic_usd.generate import DEFAULT_MODEL
    from scenic_usd.model.bundle import load_model

    return load_model(DEFAULT_MODEL)[0]


@pytest.fixture(scope="module")
def onnx_cache(tmp_path_factory):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    return tmp_path_factory.mktemp("onnx")


@pytest.fixture(scope="module")
def bare_onnx(bare, onnx_cache):
    rt = make_runtime(bare, "onnx", cache_dir=onnx_cache)
    assert rt.kind == "onnx"
    return rt


def test_eager_is_the_model_and_returns_ordinary_tensors(bare):
    rt = make_runtime(bare, "eager")
    assert rt.kind == "eager" and rt.model is bare
    _assert_matches(rt, bare, batches=(1,))
    out = rt(**check_inputs(bare, 1))
    assert not out.is_inference()  # guidance may take it into autograd
    with pytest.raises(ValueError, match="unknown runtime"):
        make_runtime(bare, "tensorrt")


def test_onnx_matches_eager_without_the_optional_inputs(bare, bare_onnx):
    assert bare_onnx.names == ("x_t", "t", "seed", "text", "goal", "text_drop")
    _assert_matches(bare_onnx, bare)
    kw = check_inputs(bare, 1)
    with pytest.raises(ValueError, match="needs the goal vector"):  # the model's own error
        bare_onnx(kw["x_t"], kw["t"], kw["seed"], kw["text"])


def test_onnx_matches_eager_on_the_shipped_model(shipped, onnx_cache):
    rt = make_runtime(shipped, "auto", cache_dir=onnx_cache)
    assert rt.kind == "onnx"  # what auto picks where onnxruntime is installed
    assert rt.names == ("x_t", "t", "seed", "text", "scene", "text_drop", "alpha_bar")
    _assert_matches(rt, shipped)
    kw = check_inputs(shipped, 1)
    with pytest.raises(ValueError, match="needs alpha_bar"):
        rt(kw["x_t"], kw["t"], kw["seed"], kw["text"], kw["scene"])


def test_the_cache_is_reused(bare, bare_onnx, onnx_cache, monkeypatch):
    (cached,) = onnx_cache.glob(f"denoiser-{rtm.cache_key(bare)[:32]}.onnx")
    assert cached == bare_onnx.path
    monkeypatch.setattr(rtm, "export_onnx", lambda m: pytest.fail("exported again"))
    rt = make_runtime(bare, "onnx", cache_dir=onnx_cache)
    assert rt.kind == "onnx"
    _assert_matches(rt, bare, batches=(1,))
    # other weights are another file
    other = copy.deepcopy(bare)
    with torch.no_grad():
        other.out.bias += 1.0
    assert rtm.cache_key(other) != rtm.cache_key(bare)


def test_a_corrupted_cache_file_is_exported_again(bare, bare_onnx, tmp_path, monkeypatch):
    path = tmp_path / bare_onnx.path.name
    path.write_bytes(bare_onnx.path.read_bytes()[:5000])  # truncated: not a readable model
    good, exports = bare_onnx.path.read_bytes(), []
    monkeypatch.setattr(rtm, "export_onnx", lambda m: exports.append(m) or good)  # the real export is tested above
    rt = make_runtime(bare, "onnx", cache_dir=tmp_path)
    assert rt.kind == "onnx" and len(exports) == 1
    assert path.read_bytes() == good  # replaced in place
    _assert_matches(rt, bare, batches=(1,))
    assert list(tmp_path.iterdir()) == [path]  # no temporary left beside it


def test_a_wrong_graph_fails_the_check_and_falls_back_to_eager(bare, bare_onnx, tmp_path, monkeypatch):
    other = copy.deepcopy(bare)
    with torch.no_grad():
        other.out.bias += 0.01  # a cached graph of other weights under this model's name
    shutil.copy(bare_onnx.path, tmp_path / f"denoiser-{rtm.cache_key(other)[:32]}.onnx")

    def broken(m):
        raise RuntimeError("the exporter broke\nsecond line")

    monkeypatch.setattr(rtm, "export_onnx", broken)
    with pytest.warns(RuntimeWarning, match=r"runtime 'onnx' unavailable \(cached file: differs from eager by 0\.01 "
                      r"\(> 0\.0001\); export: RuntimeError: the exporter broke\); using eager$") as rec:
        rt = make_runtime(other, "onnx", cache_dir=tmp_path)
    assert rt.kind == "eager" and "\n" not in str(rec[0].message)
    assert not list(tmp_path.iterdir())  # the bad file is gone
    # the check alone, with the wrong graph
    wrong = rtm.OnnxRuntime(other, bare_onnx.path.read_bytes(), bare_onnx.names)
    assert rtm.max_difference(wrong, other) > TOLERANCE


def test_auto_without_onnxruntime_is_eager_and_silent(bare, monkeypatch, recwarn):
    monkeypatch.setattr(rtm, "onnx_available", lambda: False)
    assert make_runtime(bare, "auto").kind == "eager"
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
    with pytest.warns(RuntimeWarning, match="not installed"):
        assert make_runtime(bare, "onnx").kind == "eager"


def test_onnx_session_follows_the_torch_thread_count(bare, bare_onnx):
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(threads + 1)
        _assert_matches(bare_onnx, bare, batches=(1,))
        assert bare_onnx._threads == threads + 1
    finally:
        torch.set_num_threads(threads)


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("SCENIC_USD_CACHE", str(tmp_path / "c"))
    assert rtm.default_cache_dir() == tmp_path / "c" / "onnx"
    monkeypatch.delenv("SCENIC_USD_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert rtm.default_cache_dir() == tmp_path / "scenic-usd" / "onnx"


@pytest.mark.slow
def test_compile_matches_eager(bare):
    """torch.compile (inductor) takes 10-50 s on 2 shared cores: one small model, two batches."""
    if shutil.which("g++") is None and shutil.which("c++") is None:
        pytest.skip("torch.compile's CPU backend needs a C++ compiler")
    rt = make_runtime(bare, "compile")
    assert rt.kind == "compile"
    for b in (1, 4):
        kw = check_inputs(bare, b, seed=7)
        with torch.inference_mode():
            ref = bare(**kw)
        assert (rt(**kw) - ref).abs().max().item() <= TOLERANCE


def test_text_guided_mixes_the_passes_row_by_row():
    """text_guided: scale 1 everywhere is the plain call; otherwise x0_u + s (x0_c - x0_u) on
    the frames after the seed, each row with its own scale, the fixed inputs doubled once."""
    from scenic_usd.model.runtime import text_guided

    def fake(x_t, t, seed, text, goal=None, alpha_bar=None, text_drop=None):
        dropped = torch.zeros(len(x_t)) if text_drop is None else text_drop.float()
        return x_t * 2 + (1 - dropped)[:, None, None] * text.mean(-1, keepdim=True) + goal[:, None, :1]

    g = torch.Generator().manual_seed(0)
    x, seed = torch.randn(2, 6, 3, generator=g), torch.randn(2, 2, 3, generator=g)
    text, goal = torch.randn(2, 6, 4, generator=g), torch.randn(2, 5, generator=g)
    t, ab = torch.tensor([3, 3]), torch.tensor([0.5, 0.5])
    plain = fake(x, t, seed, text, goal=goal, alpha_bar=ab)
    torch.testing.assert_close(text_guided(fake, 1.0, seed, text, goal=goal)(x, t, alpha_bar=ab), plain)
    out = text_guided(fake, [1.0, 3.0], seed, text, goal=goal)(x, t, alpha_bar=ab)
    uncond = x * 2 + goal[:, None, :1]
    expect = uncond + torch.tensor([1.0, 3.0])[:, None, None] * (plain - uncond)
    torch.testing.assert_close(out[:, 2:], expect[:, 2:])
    torch.testing.assert_close(out[:, :2], seed)
