"""One dataset window as a USD stage (terrain mesh + animated skeleton), for looking at the data
(``scenic-usd dataset export-usd``).

The stage side of the dataset: it reads a window through ``scenic_usd.data`` (arrays only, no
USD there) and writes it through the stage layer's public writers: the patch becomes a
``SceneData`` mesh for the shared scene writer, the motion goes through the UsdSkel writer.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from scenic_usd.errors import InputError


_BOX_QUADS = np.array([[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]])


def _box_part(box, name: str):
    """A window's box (seat, obstacle, step...) as a closed mesh labelled with its kind."""
    from scenic_usd.converters.base import MeshPart
    from scenic_usd.motion._rot import yaw_matrix

    bits = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], np.float64) * 2 - 1  # corner k: +-x, y, z
    verts = (bits * np.asarray(box.half)) @ yaw_matrix(box.yaw).T + np.asarray(box.centre)
    return MeshPart(name, verts.astype(np.float32), np.full(6, 4, np.int32), _BOX_QUADS.reshape(-1).astype(np.int32),
                    labels={"class": [box.kind]})


def export_window(dataset_dir: str | os.PathLike, split: str, index: int, out: str | os.PathLike) -> Path:
    from scenic_usd.body.proxy import default_proxy
    from scenic_usd.body.rotations import rotation_6d_to_matrix
    from scenic_usd.converters.base import MeshPart, SceneData, TextAnnotation
    from scenic_usd.converters.heightmap import heightgrid_to_mesh
    from scenic_usd.data.objects import unpack_boxes
    from scenic_usd.data.shards import load_split
    from scenic_usd.stage.character import CharacterStart
    from scenic_usd.stage.contract import CHARACTER, open_stage, save_stage
    from scenic_usd.stage.scene_writer import WriteOptions, write_scene_stage
    from scenic_usd.stage.skel_writer import MotionProvenance, SkelMotion, author_skel_motion, text_ranges

    arrays = load_split(dataset_dir, split)
    n = len(arrays["root_pos"])
    if index >= n:
        raise InputError("--index", f"the {split} split has {n} windows (0..{n - 1})")
    patch = np.asarray(arrays["patch"][index], np.float64)
    cell = float(arrays["patch_cell"])
    size = patch.shape[0]
    origin = (-(size - 1) / 2 * cell, -(size - 1) / 2 * cell)
    verts, faces = heightgrid_to_mesh(patch, cell, origin, base_depth=0.2)
    texts = [str(arrays["texts"][i]) for i in np.asarray(arrays["text_ids"][index])]
    boxes = unpack_boxes(arrays["boxes"][index])
    source = str(arrays["sources"][int(arrays["source_ids"][index])])
    data = SceneData(
        dataset="scenic-dataset", format="window", source_file=f"{dataset_dir}:{split}[{index}] from {source}",
        meshes=[MeshPart("terrain", verts.astype(np.float32), np.full(len(faces), 3, np.int32),
                         faces.reshape(-1).astype(np.int32), labels={"class": ["terrain"]})]
        + [_box_part(b, f"{b.kind}_{k}") for k, b in enumerate(boxes)],
        texts=[TextAnnotation(t, start_frame=a, end_frame=b) for t, a, b in text_ranges(texts)],
    )
    root = np.asarray(arrays["root_pos"][index], np.float64)
    rot = rotation_6d_to_matrix(np.asarray(arrays["rot6d"][index], np.float64))
    start = CharacterStart(position=(float(root[0, 0]), float(root[0, 1]), 0.0))
    path = write_scene_stage(data, out, WriteOptions(start=start))
    stage = open_stage(path)
    motion = SkelMotion(root, rot, np.asarray(arrays["contacts"][index]), text_ranges(texts))
    author_skel_motion(stage, motion, default_proxy(), MotionProvenance(model_id="dataset window"), root=CHARACTER)
    stage.SetEndTimeCode(len(root) - 1)
    return save_stage(stage)
