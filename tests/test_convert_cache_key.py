"""The converters' cache key hashes the files the converter reads, and only those.

``Converter.input_files`` lists them; ``cache_key`` hashes their bytes. An audit hook records
every file each converter really opens while reading a fixture, so the list cannot drift from
what ``load`` does: a file read but not listed would let an edit to it go unnoticed (a stale
stage is kept), a file listed but not read (a Replica scene's textures/) reconverts for nothing.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from fixtures_scenes import write_hps, write_laserhuman, write_matterport, write_replica
from scenic_usd.converters.base import CONVERTER_VERSION
from scenic_usd.converters.hps import HPSConverter
from scenic_usd.converters.laserhuman import LaserHumanConverter
from scenic_usd.converters.matterport import MatterportConverter
from scenic_usd.converters.mesh import MeshConverter
from scenic_usd.converters.replica import ReplicaConverter
from scenic_usd.io.hashing import update_with_file

_RECORDERS: list[list[str]] = []


def _audit(event: str, args) -> None:
    if event == "open" and _RECORDERS and isinstance(args[0], (str, bytes, os.PathLike)):
        for rec in _RECORDERS:
            rec.append(os.fsdecode(args[0]))


sys.addaudithook(_audit)  # hooks cannot be removed: this one records only inside opened_files()


@contextlib.contextmanager
def opened_files(root: Path):
    """The regular files under ``root`` opened inside the block (resolved)."""
    rec: list[str] = []
    found: set[Path] = set()
    _RECORDERS.append(rec)
    try:
        yield found
    finally:
        _RECORDERS.remove(rec)
        root = root.resolve()
        for name in rec:
            p = Path(name).resolve()
            if p.is_file() and (p == root or root in p.parents):
                found.add(p)


def _listed(conv, source: Path) -> set[Path]:
    return {Path(f).resolve() for f in conv.input_files(source)}


def _touch(path: Path, extra: bytes = b"\n") -> None:
    with open(path, "ab") as fh:
        fh.write(extra)


def _replica(tmp_path) -> Path:
    root = tmp_path / "room_0"
    write_replica(root)
    (root / "textures" / "0-color-ptex.hdr").write_bytes(b"\x00" * 64)  # what a release holds, never read
    (root / "glass.sur").write_text("0\n")
    (root / "preseg.json").write_text("{}")
    return root


def _cases(tmp_path):
    """(name, converter, source, root of what it may read) for each folder converter's layouts."""
    rep = _replica(tmp_path / "rep")
    mp = tmp_path / "mp"
    write_matterport(mp, regions=True)
    (mp / "undistorted_color_images").mkdir()
    (mp / "undistorted_color_images" / "img0.jpg").write_bytes(b"\xff\xd8" + b"\x00" * 32)
    hps = tmp_path / "hps"
    info = write_hps(hps)
    sub = hps / "hps_smpl"
    sub.mkdir()
    shutil.copy(info["pickle"], sub / "SUB5_MPI_Etage6_walk.pkl")  # a pickle one level down, no SUB5.json
    lh = tmp_path / "lh"
    write_laserhuman(lh)
    return [
        ("replica folder", ReplicaConverter(), rep, rep),
        ("replica mesh.ply", ReplicaConverter(), rep / "mesh.ply", rep),
        ("replica semantic=False", ReplicaConverter(ReplicaConverter.Config(semantic=False)), rep, rep),
        ("matterport house", MatterportConverter(), mp, mp),
        ("matterport regions", MatterportConverter(MatterportConverter.Config(regions=True)), mp, mp),
        ("hps folder", HPSConverter(), hps, hps),
        ("hps zip", HPSConverter(), info["zip"], hps),
        ("hps motions=False", HPSConverter(HPSConverter.Config(motions=False)), hps, hps),
        ("laserhuman (default: every file)", LaserHumanConverter(), lh, lh),
    ]


def test_input_files_are_what_load_opens(tmp_path, recwarn):
    for name, conv, source, root in _cases(tmp_path):
        with opened_files(root) as opened:
            conv.read(source)
        listed = _listed(conv, source)
        assert opened, name
        assert opened <= listed, f"{name}: read but not hashed: {sorted(map(str, opened - listed))}"
        if not name.startswith("laserhuman"):
            assert listed == opened, f"{name}: hashed but never read: {sorted(map(str, listed - opened))}"


def test_replica_key_ignores_textures_and_follows_the_files_it_reads(tmp_path):
    root = _replica(tmp_path)
    conv = ReplicaConverter()
    key = conv.cache_key(root)
    assert conv.cache_key(root) == key  # deterministic
    copy = tmp_path / "elsewhere" / root.name
    shutil.copytree(root, copy)
    assert conv.cache_key(copy) == key  # the same scene in another folder: paths are relative
    _touch(root / "textures" / "0-color-ptex.hdr")
    (root / "textures" / "new.png").write_bytes(b"x")
    _touch(root / "glass.sur")
    assert conv.cache_key(root) == key
    for used in ("mesh.ply", "habitat/mesh_semantic.ply", "habitat/info_semantic.json"):
        before = conv.cache_key(root)
        _touch(root / used, b" ")
        assert conv.cache_key(root) != before, used
    before = conv.cache_key(root)
    (root / "habitat" / "info_semantic.json").unlink()  # an optional file going away changes what is read
    assert conv.cache_key(root) != before
    assert ReplicaConverter(ReplicaConverter.Config(semantic=False)).cache_key(root) != conv.cache_key(root)


def test_matterport_key_ignores_other_downloads(tmp_path):
    write_matterport(tmp_path, regions=True)
    conv, regions = MatterportConverter(), MatterportConverter(MatterportConverter.Config(regions=True))
    key, rkey = conv.cache_key(tmp_path), regions.cache_key(tmp_path)
    (tmp_path / "matterport_skybox_images").mkdir()
    (tmp_path / "matterport_skybox_images" / "pano.jpg").write_bytes(b"jpeg")
    assert (conv.cache_key(tmp_path), regions.cache_key(tmp_path)) == (key, rkey)
    _touch(tmp_path / "region_segmentations" / "region1.semseg.json", b" ")
    assert conv.cache_key(tmp_path) == key  # house mode reads the house mesh, not the regions
    assert regions.cache_key(tmp_path) != rkey
    _touch(tmp_path / "house_segmentations" / "17DRP5sb8fy.house")
    assert conv.cache_key(tmp_path) != key


def test_hps_zip_key_follows_the_motion_pickles_beside_it(tmp_path):
    info = write_hps(tmp_path)
    conv = HPSConverter()
    key = conv.cache_key(info["zip"])
    (tmp_path / "notes.txt").write_text("unrelated")
    assert conv.cache_key(info["zip"]) == key
    for used in (info["pickle"], tmp_path / "SUB4.json"):
        before = conv.cache_key(info["zip"])
        _touch(used, b" ")
        assert conv.cache_key(info["zip"]) != before, used.name


def _old_key(conv, source: Path) -> str:
    """The key as computed before ``input_files`` existed (every file of a folder)."""
    h = hashlib.sha256()
    h.update(f"{conv.name}:{CONVERTER_VERSION}:".encode())
    h.update(json.dumps(asdict(conv.config), sort_keys=True, default=str).encode())
    files = sorted(p for p in source.rglob("*") if p.is_file()) if source.is_dir() else [source]
    for f in files:
        h.update(os.fsencode(f.relative_to(source) if source.is_dir() else f.name))
        update_with_file(h, f)
    return h.hexdigest()


def test_converters_reading_what_they_are_given_keep_their_keys(tmp_path):
    mesh = tmp_path / "box.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert MeshConverter().cache_key(mesh) == _old_key(MeshConverter(), mesh)
    write_laserhuman(tmp_path / "lh", lidar=False)
    assert LaserHumanConverter().cache_key(tmp_path / "lh") == _old_key(LaserHumanConverter(), tmp_path / "lh")


def test_laserhuman_hashes_its_lidar_frames_only_when_it_reads_them(tmp_path):
    from scenic_usd.converters.laserhuman import LaserHumanConfig

    root = tmp_path / "lh"
    write_laserhuman(root)
    frame = next(p for p in root.rglob("*") if p.is_file() and "pc_img_folder" in p.parts)
    plain, lidar = LaserHumanConverter(), LaserHumanConverter(LaserHumanConfig(lidar_frames=2))
    assert lidar.cache_key(root) == _old_key(lidar, root)  # it reads them: every file counts
    before = (plain.cache_key(root), lidar.cache_key(root))
    _touch(frame, b"\0")
    assert plain.cache_key(root) == before[0] and lidar.cache_key(root) != before[1]


def test_convert_skips_when_only_an_unread_file_changed(tmp_path):
    from scenic_usd.convert import convert

    root = _replica(tmp_path)
    out = tmp_path / "room.usda"
    first = convert(root, out, fmt="replica")
    assert not first.skipped
    _touch(root / "textures" / "0-color-ptex.hdr")
    assert convert(root, out, fmt="replica").skipped
    _touch(root / "habitat" / "info_semantic.json", b" ")
    again = convert(root, out, fmt="replica")
    assert not again.skipped and again.key != first.key


@pytest.mark.parametrize("missing", ["nothing-here", "empty"])
def test_input_files_do_not_raise_for_bad_sources(tmp_path, missing):
    source = tmp_path / missing
    if missing == "empty":
        source.mkdir()
    for conv in (ReplicaConverter(), MatterportConverter(), HPSConverter()):
        assert conv.input_files(source) == []  # read() is where the source is rejected
        assert len(conv.cache_key(source)) == 64
