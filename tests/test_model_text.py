import zlib

import numpy as np
import pytest
import torch

from scenic_usd.model import text as text_mod
from scenic_usd.model.text import (
    RAW_DIM,
    TEXT_DIM,
    TextConditioner,
    TextEmbeddingCache,
    TextPCA,
    blend_text_sequence,
)

torch.set_num_threads(1)


class FakeEncoder:
    def __init__(self):
        self.seen = []

    def __call__(self, texts):
        self.seen.append(list(texts))
        return np.stack([np.random.default_rng(zlib.crc32(t.encode())).normal(size=RAW_DIM) for t in texts]).astype(np.float32)


def test_cache_encodes_each_text_once(tmp_path):
    enc = FakeEncoder()
    cache = TextEmbeddingCache(enc, tmp_path / "cache.npz")
    a = cache.get(["walk", "run", "walk"])
    assert a.shape == (3, RAW_DIM) and np.array_equal(a[0], a[2])
    b = cache.get(["run", "walk", " walk  "])  # whitespace-normalised keys
    assert enc.seen == [["run", "walk"]]
    assert np.array_equal(b[0], a[1])
    cache.get(["hop", "run"])
    assert enc.seen[-1] == ["hop"]
    # a fresh cache from the npz file needs no encoder for known texts
    def boom(texts):
        raise AssertionError("the encoder must not be called")

    again = TextEmbeddingCache(boom, tmp_path / "cache.npz")
    assert np.array_equal(again.get(["walk", "hop"])[0], a[0])
    with np.load(tmp_path / "cache.npz", allow_pickle=False) as z:
        assert z["texts"].dtype.kind == "U"


def test_pca_and_conditioner():
    enc = FakeEncoder()
    texts = [f"text {i}" for i in range(100)]
    raw = TextEmbeddingCache(enc).get(texts)
    pca = TextPCA.fit(raw)
    z = pca.transform(raw)
    assert z.shape == (100, TEXT_DIM) and np.isclose((z ** 2).mean(), 1.0, rtol=1e-3)
    again = TextPCA.from_arrays(pca.to_arrays())
    assert np.allclose(again.transform(raw), z)
    small = TextPCA.fit(raw[:5])  # fewer texts than dimensions: remaining axes are zero
    assert small.transform(raw[:5]).shape == (5, TEXT_DIM)
    assert np.allclose(small.components[5:], 0)
    cond = TextConditioner(pca, TextEmbeddingCache(enc), known={"text 0": z[0]})
    calls = len(enc.seen)
    out = cond.embed(["text 0", "text 1", "text 1"])
    assert np.allclose(out[0], z[0]) and np.allclose(out[1], z[1], atol=1e-5)
    assert len(enc.seen) == calls + 1 and enc.seen[-1] == ["text 1"]
    cond.embed(["text 1"])
    assert len(enc.seen) == calls + 1


def test_blend_ramps_linearly_over_ten_frames():
    emb = torch.zeros(1, 40, 2)
    ids = torch.zeros(1, 40, dtype=torch.long)
    emb[0, 20:] = torch.tensor([1.0, -1.0])
    ids[0, 20:] = 1
    out, state = blend_text_sequence(emb, ids, 10)
    assert torch.equal(out[0, :20], torch.zeros(20, 2))
    assert torch.allclose(out[0, 20:30, 0], torch.arange(1, 11) / 10.0)
    assert torch.allclose(out[0, 30:], emb[0, 30:])
    # carrying the state across two calls gives the same sequence
    a, s = blend_text_sequence(emb[:, :25], ids[:, :25], 10)
    b, _ = blend_text_sequence(emb[:, 25:], ids[:, 25:], 10, s)
    assert torch.allclose(torch.cat([a, b], 1), out)


def test_blend_closed_form_windows_match_the_frame_loop():
    """Windows without a text change take the closed-form ramp; carried across windows, with
    changes in some and not others, the result is the frame-by-frame loop's over the whole."""
    g = torch.Generator().manual_seed(0)
    ids = torch.tensor([[0] * 37 + [1] * 50 + [2] * 3 + [0] * 30, [4] * 65 + [5] * 55])
    emb = torch.randn(2, 6, 3, generator=g)[torch.arange(2)[:, None], ids]
    whole, _ = blend_text_sequence(emb, ids, 10)
    parts, state = [], None
    for lo in range(0, 120, 30):
        part, state = blend_text_sequence(emb[:, lo:lo + 30], ids[:, lo:lo + 30], 10, state)
        parts.append(part)
    torch.testing.assert_close(torch.cat(parts, 1), whole)


@pytest.mark.slow
def test_real_encoder_loads_once_and_embeds():
    cache = TextEmbeddingCache()
    e = cache.get(["a person walks forward", "a person runs", "a person walks forward"])
    assert e.shape == (3, RAW_DIM) and np.allclose(np.linalg.norm(e, axis=1), 1.0, atol=1e-4)
    assert float(e[0] @ e[1]) < 0.999
    loads = text_mod.ENCODER_LOADS
    TextEmbeddingCache().get(["walk like a zombie"])
    assert text_mod.ENCODER_LOADS == loads == 1
