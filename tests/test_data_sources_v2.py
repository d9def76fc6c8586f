"""The source registry of ``data.sources`` on the real data folder: what each source finds, how
it can be switched off, and what a loaded clip of each new kind carries."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from conftest import SHARED_DATA
from scenic_usd.data.objects import Box, ObjectTrack
from scenic_usd.data.sources import SOURCES, discover_clips, load_clip
from scenic_usd.errors import InputError
from scenic_usd.motion.labels import LABELS

pytestmark = pytest.mark.skipif(not (SHARED_DATA / "bandai").is_dir(), reason="shared/data (2026-12-17) not available")


@pytest.fixture(scope="module")
def specs():
    return discover_clips(SHARED_DATA)


def test_every_source_is_found(specs):
    n = collections.Counter(s.source for s in specs)
    assert n["bandai"] == 1311 and n["lafan1"] == 20 and n["samp"] == 78 and n["stairs"] == 101
    assert n["cmu"] == 17 + 17 and 30 <= n["quaternius"] <= 42
    assert set(n) <= set(SOURCES)
    styles = {s.style for s in specs if s.style}
    assert len(styles) >= 15 and {"elderly", "exhausted", "proud", "michael-jackson", "zombie"} <= styles
    # a stair clip shares its walk's split group; a glTF clip is one animation of the file
    st = next(s for s in specs if s.source == "stairs")
    assert st.split_id == st.path.split(str(SHARED_DATA) + "/")[1] and st.variant in ("up", "down")
    q = next(s for s in specs if s.source == "quaternius")
    assert "#" in q.rel and q.rel.endswith(q.variant)


def test_sources_can_be_switched_off():
    specs = discover_clips(SHARED_DATA, skip=("bandai", "stairs", "samp", "lafan1", "quaternius"))
    assert {s.source for s in specs} == {"pfnn", "cmu", "terrainrlsim"}
    with pytest.raises(InputError, match="unknown source"):
        discover_clips(SHARED_DATA, skip=("bandia",))


def test_samp_clip_has_sit_frames_and_a_seat(specs):
    spec = next(s for s in specs if s.rel == "samp/highstool004.npz")
    clip, info = load_clip(spec)
    assert clip.meta["terrain"] == "floor" and {"sit", "walk"} <= set(clip.labels) <= set(LABELS)
    assert any("high stool" in t for t in set(clip.texts))
    tracks = [ObjectTrack.from_dict(d) for d in clip.meta["objects"]]
    seat = next(t.box for t in tracks if t.box.kind == "seat")
    assert 0.45 < seat.top < 0.65  # high stools: 0.53-0.56 m
    seated = clip.global_positions()[clip.labels == "sit", 0]
    assert np.median(np.linalg.norm(seated[:, :2] - np.array(seat.centre[:2]), axis=1)) < 0.3


def test_gltf_loop_is_tiled_and_labelled(specs):
    spec = next(s for s in specs if s.variant == "Crouch_Fwd_Loop")
    clip, _ = load_clip(spec)
    assert clip.num_frames >= 8 * 30 - 1 and set(clip.labels) == {"crouch"}
    assert clip.meta["terrain"] == "floor"
    assert np.median(clip.root_pos[:, 2]) < 0.7  # crouched pelvis


def test_bandai_clip_is_styled(specs):
    spec = next(s for s in specs if s.rel.endswith("dataset-1_walk-back_tired_001.bvh.gz"))
    clip, _ = load_clip(spec)
    assert spec.style == "exhausted" and clip.meta["style"] == "exhausted"
    walk_texts = set(clip.texts[clip.labels == "walk"])
    assert len(walk_texts) == 1 and "backwards" in walk_texts.pop()


@pytest.mark.slow
def test_stairs_and_lafan1_obstacles(specs):
    spec = next(s for s in specs if s.source == "stairs")
    clip, info = load_clip(spec)
    boxes = [Box.from_dict(d["box"]) for d in clip.meta["objects"]]
    assert set(clip.labels) == {"climb"} and boxes and all(b.kind == "step" for b in boxes)
    spec = next(s for s in specs if s.rel == "lafan1/obstacles3_subject4.bvh.gz")
    clip, info = load_clip(spec)
    assert info["obstacles"] >= 5 and "climb" in set(clip.labels)
