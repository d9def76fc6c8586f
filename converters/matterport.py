"""Matterport3D houses (the ``house_segmentations`` / ``region_segmentations`` downloads)::

    <house>/house_segmentations/<house>.house   ASCII records, one per line (see below)
    <house>/house_segmentations/<house>.ply     triangle mesh; per face material_id, segment_id,
                                                category_id (-1: unlabelled)
    <house>/region_segmentations/regionN.ply    (optional) the same mesh cut per region
    <house>/region_segmentations/regionN.fsegs.json   {"segIndices": [segment id per face]}
    <house>/region_segmentations/regionN.semseg.json  {"segGroups": [{"label", "segments", ...}]}

The ``.house`` file starts with ``ASCII 1.1`` and has one record per line, keyed by its first
letter (``H`` house, ``L`` level, ``R`` region, ``P`` portal/panorama, ``S`` surface, ``V``
vertex, ``I`` image, ``C`` category, ``O`` object, ``E`` segment). We parse

    C category_index label_id label_name mpcat40_id mpcat40_name 0 0 0 0 0
    O object_index region_index category_index px py pz a0x a0y a0z a1x a1y a1z r0 r1 r2 0...
    R region_index level_index 0 0 label px py pz xlo ylo zlo xhi yhi zhi ...

(label names write spaces as ``#``) and skip the others. Per the dataset's documentation the
face ``category_id`` is "the index column of category_mapping.tsv", which is the C record's
``label_id``; should a file's ids only match the C records' own indices, those are used.

Output, house mode (default): one ``MeshPart`` per house, named by the house id (made a valid
prim name: ``17DRP5sb8fy`` -> ``_17DRP5sb8fy``; ``labels = {"house": [id]}``), with one
``LabelledFaces`` per category present on its faces, ``labels = {"class": [label_name],
"mpcat40": [mpcat40_name]}``. Region mode (``regions=True``, or automatically when a house has
no ``<house>.ply`` but has region meshes): one ``MeshPart`` per region (``labels = {"region":
[room type], "house": [id]}``) whose subsets are the object instances of ``regionN.semseg.json`` (via
``fsegs.json``), labelled with the annotator's label (plus the mpcat40 name when all the
object's faces share one category), or per-category subsets when those files are absent.
Matterport3D is Z-up, in metres.
"""

from __future__ import annotations

import json
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from scenic_usd.converters._ply import read_ply_mesh
from scenic_usd.converters.base import Converter, ConverterConfig, LabelledFaces, MeshPart, SceneData, mesh_part, safe_name
from scenic_usd.converters.replica import group_faces
from scenic_usd.errors import InputError

__all__ = ["MatterportConfig", "MatterportConverter", "House", "HouseCategory", "parse_house", "REGION_LABELS"]

REGION_LABELS = {
    "a": "bathroom", "b": "bedroom", "c": "closet", "d": "dining room", "e": "entryway/foyer/lobby",
    "f": "familyroom", "g": "garage", "h": "hallway", "i": "library", "j": "laundryroom/mudroom",
    "k": "kitchen", "l": "living room", "m": "meetingroom/conferenceroom", "n": "lounge", "o": "office",
    "p": "porch/terrace/deck/driveway", "r": "rec/game", "s": "stairs", "t": "toilet",
    "u": "utilityroom/toolroom", "v": "tv", "w": "workout/gym/exercise", "x": "outdoor",
    "y": "balcony", "z": "other room", "B": "bar", "C": "classroom", "D": "dining booth",
    "S": "spa/sauna", "Z": "junk", "-": "no label",
}


@dataclass
class HouseCategory:
    index: int
    label_id: int
    label_name: str
    mpcat40_id: int
    mpcat40_name: str


@dataclass
class HouseObject:
    index: int
    region_index: int
    category_index: int


@dataclass
class HouseRegion:
    index: int
    level_index: int
    label: str

    @property
    def name(self) -> str:
        return REGION_LABELS.get(self.label, self.label)


@dataclass
class House:
    path: Path
    name: str = ""
    counts: dict[str, int] = field(default_factory=dict)  # from the H record
    categories: list[HouseCategory] = field(default_factory=list)
    objects: list[HouseObject] = field(default_factory=list)
    regions: list[HouseRegion] = field(default_factory=list)


_H_COUNTS = ("images", "panoramas", "vertices", "surfaces", "segments", "objects", "categories", "regions", "portals", "levels")
_RECORDS = set("HLRPSVICOE")


def parse_house(path: Path) -> House:
    """Parse the C, O, R and H records of a ``.house`` file (others are skipped)."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise InputError(path, f"cannot read ({e.strerror or e})") from None
    lines = text.splitlines()
    first = next((ln.split() for ln in lines if ln.strip()), None)
    if not first or not (first[0] == "ASCII" or first[0] in _RECORDS):
        raise InputError(path, "not a Matterport .house file (it should start with 'ASCII 1.1')")
    house = House(path)
    for n, line in enumerate(lines, 1):
        t = line.split()
        if not t or t[0] == "ASCII":
            continue
        rec = t[0]
        try:
            if rec == "H":
                house.name = t[1] if len(t) > 1 else ""
                nums = [int(x) for x in t[3:3 + len(_H_COUNTS)]]
                house.counts = dict(zip(_H_COUNTS, nums))
            elif rec == "C":
                if len(t) < 6:
                    raise ValueError("too few fields")
                house.categories.append(HouseCategory(int(t[1]), int(t[2]), t[3].replace("#", " "), int(t[4]), t[5].replace("#", " ")))
            elif rec == "O":
                if len(t) < 4:
                    raise ValueError("too few fields")
                house.objects.append(HouseObject(int(t[1]), int(t[2]), int(t[3])))
            elif rec == "R":
                if len(t) < 6:
                    raise ValueError("too few fields")
                house.regions.append(HouseRegion(int(t[1]), int(t[2]), t[5]))
        except (ValueError, IndexError) as e:
            raise InputError(path, f"line {n}: malformed {rec} record ({e}): {line.strip()[:80]!r}") from None
    for key, got in (("categories", len(house.categories)), ("objects", len(house.objects)), ("regions", len(house.regions))):
        want = house.counts.get(key)
        if want is not None and want != got:
            warnings.warn(f"{path}: the H record announces {want} {key} but the file has {got} (truncated?)", stacklevel=2)
    return house


@dataclass
class MatterportConfig(ConverterConfig):
    house: str = ""  # convert only this house id when the folder holds several
    regions: bool = False  # one mesh per region (region_segmentations) instead of the house mesh


@dataclass
class _HouseFiles:
    house_id: str
    house: Path | None
    ply: Path | None
    region_dir: Path | None


def _house_dirs(source: Path) -> list[Path]:
    """Folders that may hold ``<house>.house`` files."""
    if source.is_file():
        return [source.parent]
    dirs = []
    for cand in [source / "house_segmentations", source, *sorted(source.glob("*/house_segmentations"))]:
        if cand.is_dir() and cand not in dirs:
            dirs.append(cand)
    return dirs


def _find_houses(source: Path) -> list[_HouseFiles]:
    out: dict[str, _HouseFiles] = {}
    if source.is_file():
        if source.suffix.lower() not in (".house", ".ply"):
            return []
        cands = [source.with_suffix(".house"), source.with_suffix(".ply")]
        dirs = []
    else:
        cands = []
        dirs = _house_dirs(source)
        for d in dirs:
            if d == source and d.name != "house_segmentations" and not any(d.glob("*.house")):
                continue
            cands += sorted(d.glob("*.house")) + sorted(d.glob("*.ply"))
    for c in cands:
        hid = c.stem
        if c.suffix.lower() == ".ply" and c.parent.name != "house_segmentations" and not c.with_suffix(".house").exists():
            continue  # some other PLY next to the .house files
        hf = out.setdefault(hid, _HouseFiles(hid, None, None, None))
        if c.suffix.lower() == ".house" and c.is_file():
            hf.house = c
        elif c.suffix.lower() == ".ply" and c.is_file():
            hf.ply = c
    for hf in out.values():
        base = (hf.house or hf.ply).parent
        for rd in (base.parent / "region_segmentations", base / "region_segmentations"):
            if rd.is_dir() and any(rd.glob("region*.ply")):
                hf.region_dir = rd
                break
    return [out[k] for k in sorted(out)]


def _region_only(source: Path) -> Path | None:
    if source.is_dir():
        for rd in (source / "region_segmentations", source):
            if rd.is_dir() and any(rd.glob("region*.ply")):
                return rd
    return None


class MatterportConverter(Converter):
    name: ClassVar[str] = "matterport3d"
    description: ClassVar[str] = "Matterport3D house folder (house_segmentations/<house>.house + .ply)"
    priority: ClassVar[int] = 10
    Config: ClassVar[type[ConverterConfig]] = MatterportConfig

    @classmethod
    def recognises(cls, source: Path) -> bool:
        source = Path(source)
        if source.is_file():
            return source.suffix.lower() == ".house"
        if not source.is_dir():
            return False
        for d in _house_dirs(source):
            if any(d.glob("*.house")):
                return True
        rd = source / "region_segmentations"
        return rd.is_dir() and any(rd.glob("region*.ply"))

    def input_files(self, source: Path) -> list[Path]:
        """The chosen houses' ``.house`` files and their house mesh or (``regions``, or no house
        mesh) region meshes with their ``fsegs``/``semseg`` files; the release's other downloads
        (images, panoramas, camera poses) are not read."""
        source = Path(source)
        if not source.exists():
            return []
        houses = self._houses(source)
        if not houses:
            rd = _region_only(source)
            return _region_files(rd) if rd is not None else []
        files: list[Path] = []
        for hf in houses:
            if hf.house is None:
                continue  # load stops here: nothing of this house is read
            files.append(hf.house)
            if self.config.regions or hf.ply is None:  # type: ignore[attr-defined]
                files += _region_files(hf.region_dir) if hf.region_dir is not None else []
            else:
                files.append(hf.ply)
        return files

    def _houses(self, source: Path) -> list[_HouseFiles]:
        houses = _find_houses(source)
        if self.config.house:  # type: ignore[attr-defined]
            houses = [h for h in houses if h.house_id == self.config.house]  # type: ignore[attr-defined]
        return houses

    def load(self, source: Path) -> SceneData:
        source = Path(source)
        cfg: MatterportConfig = self.config  # type: ignore[assignment]
        if not source.exists():
            raise InputError(source, "not found")
        houses = self._houses(source)
        if cfg.house and not houses:
            raise InputError(source, f"no house '{cfg.house}' here")
        meshes: list[MeshPart] = []
        if not houses:
            rd = _region_only(source)
            if rd is None:
                raise InputError(source, "no Matterport3D data: expected house_segmentations/<house>.house and <house>.ply")
            warnings.warn(f"{source}: no .house file; region meshes are converted without category names", stacklevel=2)
            meshes += _region_meshes(rd, None, source.name)
        for hf in houses:
            if hf.house is None:
                expect = (hf.ply or source).with_suffix(".house")
                raise InputError(expect, f"missing: {hf.house_id}.house (the category labels of {hf.house_id}.ply) is not next to it")
            house = parse_house(hf.house)
            use_regions = cfg.regions or hf.ply is None
            if use_regions:
                if hf.region_dir is None:
                    expect = hf.house.with_suffix(".ply")
                    raise InputError(expect, f"missing: the house mesh {hf.house_id}.ply belongs next to {hf.house.name}"
                                     + (" (and region_segmentations/ has no region meshes)" if cfg.regions else ""))
                meshes += _region_meshes(hf.region_dir, house, hf.house_id)
            else:
                meshes.append(_house_mesh(hf, house))
        return SceneData(dataset="matterport3d", format="house+ply", source_file=str(source),
                         meters_per_unit=1.0, up=(0.0, 0.0, 1.0), meshes=meshes)


def _category_lookup(house: House | None, ids: np.ndarray, where) -> dict[int, HouseCategory]:
    """Map face category ids to C records (by label_id, as documented, or by C index)."""
    if house is None:
        return {}
    by_label = {c.label_id: c for c in house.categories}
    by_index = {c.index: c for c in house.categories}
    wanted = [int(i) for i in np.unique(ids) if i >= 0]
    hit_label = sum(i in by_label for i in wanted)
    hit_index = sum(i in by_index for i in wanted)
    table = by_label if hit_label >= hit_index else by_index
    missing = [i for i in wanted if i not in table]
    if missing:
        warnings.warn(f"{where}: {len(missing)} face category ids have no C record in {house.path.name} "
                      f"(e.g. {missing[:5]}); labelled category_<id>", stacklevel=3)
    return table


def _category_subsets(category_ids: np.ndarray, table: dict[int, HouseCategory]) -> list[LabelledFaces]:
    subsets = []
    for cid, faces in group_faces(category_ids.astype(np.int64, copy=False)):
        if cid < 0:
            continue
        cat = table.get(cid)
        if cat is not None:
            labels = {"class": [cat.label_name], "mpcat40": [cat.mpcat40_name]}
            name = f"category_{cid}_{cat.label_name}"
        else:
            labels = {"class": [f"category_{cid}"]}
            name = f"category_{cid}"
        subsets.append(LabelledFaces(safe_name(name, "category"), faces, labels))
    return subsets


def _face_prop(ply, name: str, where: Path) -> np.ndarray:
    arr = ply.face_props.get(name)
    if arr is None:
        raise InputError(where, f"'face' element has no '{name}' property")
    if arr.dtype.kind not in "iu":
        raise InputError(where, f"face property '{name}' is {arr.dtype}, expected an integer type")
    return arr


def _house_mesh(hf: _HouseFiles, house: House) -> MeshPart:
    ply = read_ply_mesh(hf.ply, faces="required")
    cats = _face_prop(ply, "category_id", hf.ply)
    part = mesh_part(ply, safe_name(hf.house_id, "house"))
    part.labels = {"house": [hf.house_id]}
    part.subsets = _category_subsets(cats, _category_lookup(house, cats, hf.ply))
    return part


_REGION_RE = re.compile(r"^region(\d+)\.ply$", re.IGNORECASE)


def _read_json(path: Path, key: str) -> list:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read ({e})") from None
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON (line {e.lineno}: {e.msg})") from None
    if not isinstance(data, dict) or not isinstance(data.get(key), list):
        raise InputError(path, f"expected a JSON object with a '{key}' list")
    return data[key]


def _region_plys(region_dir: Path) -> list[tuple[int, Path]]:
    """(index, path) of the region meshes ``regionN.ply``, by index."""
    found = [(int(m.group(1)), p) for p in region_dir.glob("region*.ply") if (m := _REGION_RE.match(p.name))]
    return sorted(found, key=lambda ip: ip[0])


def _region_labels(ply_path: Path, idx: int) -> tuple[Path, Path] | None:
    """``regionN.fsegs.json`` and ``regionN.semseg.json`` when both are there (else none is read)."""
    fsegs = ply_path.with_name(f"region{idx}.fsegs.json")
    semseg = ply_path.with_name(f"region{idx}.semseg.json")
    return (fsegs, semseg) if fsegs.is_file() and semseg.is_file() else None


def _region_files(region_dir: Path) -> list[Path]:
    """Every file ``_region_meshes`` reads in ``region_dir``."""
    files = []
    for idx, ply_path in _region_plys(region_dir):
        files += [ply_path, *(_region_labels(ply_path, idx) or ())]
    return files


def _region_meshes(region_dir: Path, house: House | None, house_id: str) -> list[MeshPart]:
    prefix = safe_name(house_id, "house")
    regions = {r.index: r for r in house.regions} if house is not None else {}
    parts = []
    for idx, ply_path in _region_plys(region_dir):
        ply = read_ply_mesh(ply_path, faces="required")
        part = mesh_part(ply, f"{prefix}_region{idx}")
        part.labels = {"house": [house_id]} if house_id else {}
        if idx in regions:
            part.labels["region"] = [regions[idx].name]
        cats = ply.face_props.get("category_id")
        table = _category_lookup(house, cats, ply_path) if cats is not None and cats.dtype.kind in "iu" else {}
        labels = _region_labels(ply_path, idx)
        if labels is not None:
            part.subsets = _object_subsets(ply_path, ply.n_faces, *labels, cats, table)
        elif cats is not None and cats.dtype.kind in "iu":
            part.subsets = _category_subsets(cats, table)
        parts.append(part)
    return parts


def _object_subsets(ply_path: Path, n_faces: int, fsegs: Path, semseg: Path, cats, table) -> list[LabelledFaces]:
    seg_indices = _read_json(fsegs, "segIndices")
    if len(seg_indices) != n_faces:
        raise InputError(fsegs, f"segIndices has {len(seg_indices)} entries but {ply_path.name} has {n_faces} faces")
    try:
        segs = np.asarray(seg_indices, dtype=np.int64)
    except (TypeError, ValueError):
        raise InputError(fsegs, "segIndices must be integers") from None
    groups = _read_json(semseg, "segGroups")
    # Each segment belongs to the first group listing it, so the subsets never overlap (the
    # writer authors them as one nonOverlapping GeomSubset family).
    seg_group: dict[int, int] = {}
    meta = []
    for gi, g in enumerate(groups):
        if not isinstance(g, dict) or not isinstance(g.get("segments"), list):
            raise InputError(semseg, f"segGroups[{gi}] has no 'segments' list")
        try:
            members = [int(x) for x in g["segments"]]
        except (TypeError, ValueError):
            raise InputError(semseg, f"segGroups[{gi}].segments must be integers") from None
        for m in members:
            seg_group.setdefault(m, gi)
        meta.append((str(g.get("label", "") or "unknown"), g.get("objectId", g.get("id", gi))))
    uniq, inverse = np.unique(segs, return_inverse=True)
    face_group = np.array([seg_group.get(int(u), -1) for u in uniq], dtype=np.int64)[inverse.reshape(-1)]
    subsets = []
    for gi, faces in group_faces(face_group):
        if gi < 0:
            continue
        label, oid = meta[gi]
        labels = {"class": [label], "object_id": [str(oid)]}
        if cats is not None and table:
            fc = np.unique(cats[faces])
            if len(fc) == 1 and int(fc[0]) in table:
                labels["mpcat40"] = [table[int(fc[0])].mpcat40_name]
        subsets.append(LabelledFaces(safe_name(f"object_{oid}_{label}", "object"), faces, labels))
    return subsets
