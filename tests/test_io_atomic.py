"""Atomic writes (``scenic_usd.io.atomic``) and the dataset writers that go through them: the file
appears whole or not at all, a failure leaves the previous file and no temporary behind."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from scenic_usd.io import atomic
from scenic_usd.io.atomic import savez_atomic, write_text_atomic


class _Unconvertible:
    """An "array" that fails halfway through ``np.savez`` (after earlier members were written)."""

    def __init__(self, exc: BaseException):
        self.exc = exc

    def __array__(self, *args, **kwargs):
        raise self.exc


def _entries(folder):
    return sorted(p.name for p in folder.iterdir())


def _shard_arrays(n: int) -> dict:
    from scenic_usd.train.synthetic import synthetic_windows

    arrays = synthetic_windows(n)
    arrays.setdefault("boxes", np.zeros((n, 16, 8), np.float32))  # format 2
    return arrays


def test_savez_atomic_writes_exactly_the_path(tmp_path):
    out = savez_atomic(tmp_path / "sub" / "part.bin", a=np.arange(6, dtype=np.float32).reshape(2, 3), s=np.array("x"))
    assert out == tmp_path / "sub" / "part.bin"
    assert _entries(tmp_path / "sub") == ["part.bin"]  # no ".npz" appended, no temporary left
    with np.load(out, mmap_mode="r") as z:
        np.testing.assert_array_equal(z["a"], np.arange(6).reshape(2, 3))
        assert str(z["s"]) == "x"
    with zipfile.ZipFile(out) as zf:  # uncompressed, so the readers can memory-map the members
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_STORED}
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    assert (out.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777)  # not mkstemp's 0600


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()], ids=["error", "interrupt"])
def test_failed_savez_leaves_the_old_file_and_no_temporary(tmp_path, exc):
    path = tmp_path / "data.npz"
    savez_atomic(path, a=np.zeros(3))
    with pytest.raises(type(exc)):
        savez_atomic(path, a=np.ones(1000), b=_Unconvertible(exc))
    assert _entries(tmp_path) == ["data.npz"]
    with np.load(path) as z:
        np.testing.assert_array_equal(z["a"], np.zeros(3))


def _fail_renames(monkeypatch):
    """From now on the final rename fails (a full disk, a vanished folder): the temporary is
    already written when it does."""

    def fail(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic.os, "replace", fail)


def test_patch_db_save_is_atomic(tmp_path, monkeypatch):
    from scenic_usd.data.patches import PatchDB

    db = PatchDB(np.zeros((2, 4, 4), np.float32), np.array(["flat", "slope"]), np.zeros((2, 5), np.float32),
                 meta={"v": 1})
    path = db.save(tmp_path / "patches.npz")
    assert _entries(tmp_path) == ["patches.npz"]
    back = PatchDB.load(path)
    assert back.counts() == {"flat": 1, "slope": 1} and back.meta == {"v": 1}
    _fail_renames(monkeypatch)
    with pytest.raises(OSError, match="No space"):
        PatchDB(np.ones((1, 4, 4), np.float32), np.array(["x"]), np.zeros((1, 5), np.float32)).save(path)
    assert _entries(tmp_path) == ["patches.npz"]
    assert len(PatchDB.load(path)) == 2


def test_write_shard_is_atomic(tmp_path, monkeypatch):
    from scenic_usd.data.shards import write_shard

    arrays = _shard_arrays(2)
    _fail_renames(monkeypatch)
    (tmp_path / "train").mkdir()
    with pytest.raises(OSError, match="No space"):
        write_shard(tmp_path / "train" / "shard_00000.npz", arrays)
    assert _entries(tmp_path / "train") == []


def test_write_shard_round_trip(tmp_path):
    from scenic_usd.data.shards import SHARD_KEYS, read_shard, write_shard

    arrays = _shard_arrays(3)
    path = write_shard(tmp_path / "train" / "shard_00000.npz", arrays)
    assert _entries(tmp_path / "train") == ["shard_00000.npz"]
    back = read_shard(path)
    for k in SHARD_KEYS:
        np.testing.assert_array_equal(np.asarray(back[k]), np.asarray(arrays[k]), err_msg=k)


def test_build_json_writes_are_atomic(tmp_path, monkeypatch):
    from scenic_usd.data.build import _write_json

    path = tmp_path / "meta.json"
    _write_json(path, {"a": 1})
    assert json.loads(path.read_text()) == {"a": 1} and _entries(tmp_path) == ["meta.json"]
    _fail_renames(monkeypatch)
    with pytest.raises(OSError, match="No space"):
        _write_json(path, {"a": 2})
    assert json.loads(path.read_text()) == {"a": 1} and _entries(tmp_path) == ["meta.json"]


def test_write_text_atomic_leaves_nothing_on_failure(tmp_path, monkeypatch):
    _fail_renames(monkeypatch)
    with pytest.raises(OSError, match="No space"):
        write_text_atomic(tmp_path / "x.json", "{}")
    assert _entries(tmp_path) == []
