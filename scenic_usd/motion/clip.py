"""``MotionClip``: one SMPL22 motion in the internal convention (metres, Z up, usually 30 fps).

Fields
------
root_pos   (T, 3) pelvis position, metres, Z up.
local_rot  (T, 22, 3, 3) SMPL22 local rotation matrices (identity = the rest T-pose facing +X).
fps        frames per second (float).
contacts   (T, 4) float in {0, 1}: left heel (ankle 7), right heel (ankle 8), left toe (foot 10),
           right toe (foot 11); None until computed (``compute_contacts``).
labels     (T,) per-frame class names (numpy str array; "" = unlabelled) or None.
texts      (T,) per-frame text or None.
name, source (the file it came from), meta (a JSON-able dict).

Shards: ``to_arrays()`` gives plain numpy arrays (strings as numpy ``str`` arrays, ``meta`` as a
JSON string) for ``np.savez``; ``to_arrays(strings="utf8")`` encodes every string field as a
uint8 array of UTF-8 JSON, so the result is all-numeric and can go to safetensors.
``from_arrays`` reads either.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace

import numpy as np

from scenic_usd.body.kinematics import forward_kinematics
from scenic_usd.body.skeleton import FOOT_JOINTS, SMPL22
from scenic_usd.motion._rot import nearest_frames, resample_rotations, resample_times

__all__ = ["MotionClip", "CONTACT_JOINTS", "CONTACT_NAMES", "MIRROR_M"]

CONTACT_JOINTS = FOOT_JOINTS  # left_ankle, right_ankle, left_foot, right_foot
CONTACT_NAMES = ("left_heel", "right_heel", "left_toe", "right_toe")
_CONTACT_MIRROR = (1, 0, 3, 2)
MIRROR_M = np.diag([1.0, -1.0, 1.0])  # reflection y -> -y (the body's sagittal XZ plane)
_STRING_KEYS = ("labels", "texts", "name", "source", "meta")


def _swap_left_right_words(text: str) -> str:
    def sub(m: re.Match) -> str:
        w = m.group(0)
        out = {"left": "right", "right": "left"}[w.lower()]
        return out.capitalize() if w[0].isupper() else out

    return re.sub(r"\b(left|right)\b", sub, text, flags=re.IGNORECASE)


@dataclass(eq=False)
class MotionClip:
    root_pos: np.ndarray
    local_rot: np.ndarray
    fps: float = 30.0
    contacts: np.ndarray | None = None
    labels: np.ndarray | None = None
    texts: np.ndarray | None = None
    name: str = ""
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.root_pos = np.asarray(self.root_pos, dtype=np.float64)
        self.local_rot = np.asarray(self.local_rot, dtype=np.float64)
        self.fps = float(self.fps)
        t = self.root_pos.shape[0]
        if self.root_pos.shape != (t, 3) or self.local_rot.shape != (t, SMPL22.num_joints, 3, 3):
            raise ValueError(f"root_pos must be (T, 3) and local_rot (T, 22, 3, 3); got {self.root_pos.shape}, "
                             f"{self.local_rot.shape}")
        if not self.fps > 0:
            raise ValueError(f"fps must be positive, got {self.fps}")
        if self.contacts is not None:
            self.contacts = np.asarray(self.contacts, dtype=np.float64)
            if self.contacts.shape != (t, 4):
                raise ValueError(f"contacts must be (T, 4), got {self.contacts.shape}")
        for key in ("labels", "texts"):
            v = getattr(self, key)
            if v is not None:
                v = np.asarray(v, dtype=str)
                if v.shape != (t,):
                    raise ValueError(f"{key} must be (T,), got {v.shape}")
                setattr(self, key, v)

    # ------------------------------------------------------------------ basics
    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def duration(self) -> float:
        """Seconds spanned, first to last frame: (T - 1) / fps."""
        return max(self.num_frames - 1, 0) / self.fps

    def global_positions(self) -> np.ndarray:
        """(T, 22, 3) joint positions by forward kinematics on SMPL22."""
        return forward_kinematics(self.root_pos, self.local_rot)[0]

    def global_rotations(self) -> np.ndarray:
        return forward_kinematics(self.root_pos, self.local_rot)[1]

    def copy(self) -> MotionClip:
        c = lambda a: None if a is None else a.copy()  # noqa: E731
        return replace(self, root_pos=self.root_pos.copy(), local_rot=self.local_rot.copy(), contacts=c(self.contacts),
                       labels=c(self.labels), texts=c(self.texts), meta=json.loads(json.dumps(self.meta, default=str)))

    # ------------------------------------------------------------------ edits
    def slice(self, a: int, b: int) -> MotionClip:
        """Frames a..b-1 (Python slice semantics)."""
        s = slice(a, b)
        c = lambda v: None if v is None else v[s].copy()  # noqa: E731
        return replace(self, root_pos=self.root_pos[s].copy(), local_rot=self.local_rot[s].copy(),
                       contacts=c(self.contacts), labels=c(self.labels), texts=c(self.texts), meta=dict(self.meta))

    def resample(self, fps: float) -> MotionClip:
        """Same span at ``fps``: root linear, rotations slerped per joint; labels, texts and
        contacts take the nearest source frame."""
        fps = float(fps)
        if abs(fps - self.fps) <= 1e-9 * fps:
            return self.copy()
        src_t, new_t = resample_times(self.num_frames, self.fps, fps)
        root = np.stack([np.interp(new_t, src_t, self.root_pos[:, k]) for k in range(3)], axis=-1)
        rot = resample_rotations(self.local_rot, self.fps, new_t)
        near = nearest_frames(self.num_frames, self.fps, new_t)
        c = lambda v: None if v is None else v[near].copy()  # noqa: E731
        meta = dict(self.meta)
        meta.setdefault("resampled_from_fps", self.fps)
        return MotionClip(root, rot, fps, c(self.contacts), c(self.labels), c(self.texts), self.name, self.source, meta)

    def mirror(self) -> MotionClip:
        """Left-right mirror: joints swapped by SMPL22's mirror map, y -> -y.

        Positions reflect through the XZ plane; each rotation becomes R' = M R M with
        M = diag(1, -1, 1) (a proper rotation again). Contacts swap sides, labels stay, and
        "left"/"right" swap in the texts. Mirroring twice gives the clip back exactly.
        """
        mirror = list(SMPL22.mirror)
        rot = MIRROR_M @ self.local_rot[:, mirror] @ MIRROR_M
        root = self.root_pos * np.array([1.0, -1.0, 1.0])
        contacts = None if self.contacts is None else self.contacts[:, list(_CONTACT_MIRROR)].copy()
        texts = None if self.texts is None else np.array([_swap_left_right_words(s) for s in self.texts], dtype=str)
        meta = dict(self.meta)
        meta["mirrored"] = not bool(meta.get("mirrored", False))
        labels = None if self.labels is None else self.labels.copy()
        return MotionClip(root, rot, self.fps, contacts, labels, texts, self.name, self.source, meta)

    def place_on_ground(self, height: float = 0.0, percentile: float = 1.0) -> MotionClip:
        """Shift vertically so the ``percentile`` of the lowest foot joint per frame sits at ``height``."""
        pos = self.global_positions()
        low = np.percentile(pos[:, list(CONTACT_JOINTS), 2].min(1), percentile)
        out = self.copy()
        out.root_pos[:, 2] += height - low
        return out

    def compute_contacts(self, **opts) -> MotionClip:
        """Fill ``contacts`` from the foot joints (``contacts.foot_contacts`` options)."""
        from scenic_usd.motion.contacts import foot_contacts

        self.contacts = foot_contacts(self.global_positions()[:, list(CONTACT_JOINTS)], self.fps, **opts)
        return self

    # ------------------------------------------------------------------ shards
    def to_arrays(self, strings: str = "str") -> dict[str, np.ndarray]:
        """Plain arrays for a shard. strings="str": numpy str arrays (npz); "utf8": uint8 UTF-8 JSON."""
        out: dict[str, np.ndarray] = {
            "root_pos": self.root_pos.astype(np.float32),
            "local_rot": self.local_rot.astype(np.float32),
            "fps": np.array(self.fps, dtype=np.float64),
        }
        if self.contacts is not None:
            out["contacts"] = self.contacts.astype(np.float32)
        str_vals: dict[str, object] = {"name": self.name, "source": self.source,
                                       "meta": json.dumps(self.meta, default=str, sort_keys=True)}
        if self.labels is not None:
            str_vals["labels"] = self.labels
        if self.texts is not None:
            str_vals["texts"] = self.texts
        for k, v in str_vals.items():
            if strings == "str":
                out[k] = np.asarray(v, dtype=str)
            elif strings == "utf8":
                payload = json.dumps(v.tolist() if isinstance(v, np.ndarray) else v)
                out[k] = np.frombuffer(payload.encode("utf-8"), dtype=np.uint8).copy()
            else:
                raise ValueError(f"strings must be 'str' or 'utf8', got {strings!r}")
        return out

    @classmethod
    def from_arrays(cls, arrays: dict) -> MotionClip:
        """Inverse of ``to_arrays`` (either string encoding); arrays may be numpy or torch."""
        def get(k):
            v = arrays[k]
            return v.numpy() if hasattr(v, "numpy") and not isinstance(v, np.ndarray) else np.asarray(v)

        def text(k, default=None):
            if k not in arrays:
                return default
            v = get(k)
            if v.dtype == np.uint8:
                return json.loads(bytes(v.tobytes()).decode("utf-8"))
            return v.tolist() if v.ndim else str(v)

        meta = text("meta", "{}")
        return cls(
            root_pos=get("root_pos").astype(np.float64),
            local_rot=get("local_rot").astype(np.float64),
            fps=float(get("fps")),
            contacts=get("contacts").astype(np.float64) if "contacts" in arrays else None,
            labels=None if "labels" not in arrays else np.asarray(text("labels"), dtype=str),
            texts=None if "texts" not in arrays else np.asarray(text("texts"), dtype=str),
            name=text("name", ""),
            source=text("source", ""),
            meta=json.loads(meta) if isinstance(meta, str) else dict(meta),
        )
