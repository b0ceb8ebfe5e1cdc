"""DeepMimic motion files (JSON ``Frames``) on a DeepMimic character file (e.g. ``humanoid3d.txt``).

Character file: ``{"Skeleton": {"Joints": [{"ID", "Name", "Type", "Parent", "AttachX/Y/Z",
"AttachThetaX/Y/Z", ...}, ...]}, "BodyDefs": [...], ...}``; joint types ``none`` (the root), ``spherical``
(4 numbers: quaternion w, x, y, z), ``revolute`` (1 number: angle in radians about the joint's local Z axis,
as in DeepMimic's ``cKinTree::ChildParentTransRevolute``), ``fixed`` (0 numbers), ``prismatic`` (1 number:
translation along local X) and ``planar`` (3 numbers: X and Y translation, then rotation about Z).

Motion file: ``{"Loop": ..., "Frames": [[dt, root position (3), root quaternion (4), joint params...], ...]}``
where ``dt`` is the duration of the segment from this frame to the next; metres, Y up, the character faces +X
(DeepMimic's heading reference axis), so ``canonicalize(clip, forward="+x")`` turns it to the project's +Z.

Nonzero ``AttachTheta`` angles are rejected (DeepMimic's Euler convention for them is not needed by any
shipped character; the humanoid3d joints all have zero).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import MotionFormatError
from .limits import DEFAULT_LIMITS, InputLimits
from .rotations import quat_slerp
from .types import Clip, Skeleton

__all__ = ["DeepMimicCharacter", "read_deepmimic_character", "read_deepmimic", "parse_deepmimic",
           "is_deepmimic_motion", "find_deepmimic_character", "JOINT_PARAM_SIZES", "DEFAULT_CHARACTER"]

JOINT_PARAM_SIZES = {"none": 7, "spherical": 4, "revolute": 1, "fixed": 0, "prismatic": 1, "planar": 3}


class DeepMimicCharacter:
    """Parsed character: ``skeleton`` (offsets in metres), per-joint ``types``, and the raw JSON."""

    def __init__(self, skeleton: Skeleton, types: tuple[str, ...], raw: dict, path: str) -> None:
        self.skeleton = skeleton
        self.types = types
        self.raw = raw
        self.path = path

    @property
    def num_params(self) -> int:
        """Numbers per motion frame, including the leading dt."""
        return 1 + sum(JOINT_PARAM_SIZES[t] if p >= 0 else 7 for t, p in zip(self.types, self.skeleton.parents))


#: character file name used when a motion's name does not name its character (``humanoid3d_walk`` does)
DEFAULT_CHARACTER = "humanoid3d.txt"


def is_deepmimic_motion(data: bytes) -> bool:
    """Whether file bytes look like a DeepMimic motion: a JSON object (first non-blank byte ``{``) with a
    ``"Frames"`` key. Cheap (no parse); a file that passes but is malformed fails later with a named error."""
    head = data.lstrip()[:1]
    return head == b"{" and b'"Frames"' in data


def find_deepmimic_character(motion_path: str | Path, roots: tuple[str | Path, ...] = ()) -> tuple[Path | None,
                                                                                                   list[Path]]:
    """The character file of a motion, by DeepMimic's layout: ``characters/NAME.txt`` in the motion's folder,
    its parent (``data/motions`` beside ``data/characters``) or any of ``roots``, where NAME is the motion
    name's first ``_``-separated part (``humanoid3d_walk`` -> ``humanoid3d``), else ``humanoid3d``.
    Returns (the first that exists or None, every path tried)."""
    motion_path = Path(motion_path)
    prefix = motion_path.stem.split("_")[0]
    names = [f"{prefix}.txt"] + ([DEFAULT_CHARACTER] if f"{prefix}.txt" != DEFAULT_CHARACTER else [])
    tried: list[Path] = []
    for d in (motion_path.parent, motion_path.parent.parent, *map(Path, roots)):
        for n in names:
            c = d / "characters" / n
            if c not in tried:
                tried.append(c)
                if c.is_file():
                    return c, tried
    return None, tried


def _load_json(path: Path, text: str | bytes | None = None):
    if text is None:
        try:
            text = path.read_text()
        except OSError as e:
            raise MotionFormatError(f"cannot read file: {e.strerror or e}", path=path) from None
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise MotionFormatError(f"not UTF-8 text (byte {e.start}); expected JSON", path=path) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise MotionFormatError(f"invalid JSON: {e.msg}", path=path, line=e.lineno) from None
    except RecursionError:
        raise MotionFormatError("JSON nested too deeply; expected an object of rows of numbers", path=path) from None


def _number(v, path, field) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise MotionFormatError(f"value {v!r}; expected a finite number", path=path, field=field)
    return float(v)


def read_deepmimic_character(character_path: str | Path) -> DeepMimicCharacter:
    """Parse a DeepMimic character file into a Skeleton (names, parents, attach offsets in metres)."""
    path = Path(character_path)
    raw = _load_json(path)
    joints = raw.get("Skeleton", {}).get("Joints") if isinstance(raw, dict) else None
    if not isinstance(joints, list) or not joints:
        raise MotionFormatError("no joints; expected a non-empty list", path=path, field="Skeleton.Joints")
    names, parents, offsets, types = [], [], [], []
    for j, jd in enumerate(joints):
        where = f"Skeleton.Joints[{j}]"
        if not isinstance(jd, dict):
            raise MotionFormatError(f"{type(jd).__name__}; expected an object", path=path, field=where)
        name = jd.get("Name", f"joint{j}")
        if not isinstance(name, str) or not name:
            raise MotionFormatError(f"name {name!r}; expected a non-empty string", path=path, field=where + ".Name")
        if "ID" in jd and jd["ID"] != j:
            raise MotionFormatError(f"ID {jd['ID']!r}; expected {j} (joints listed in ID order)", path=path,
                                    field=where + ".ID")
        parent = jd.get("Parent")
        if isinstance(parent, bool) or not isinstance(parent, (int, float)) or int(parent) != parent \
                or not -1 <= int(parent) < j:
            raise MotionFormatError(f"parent {parent!r}; expected an integer in [-1, {j - 1}]", path=path,
                                    field=where + ".Parent")
        jtype = jd.get("Type")
        if jtype not in JOINT_PARAM_SIZES:
            raise MotionFormatError(f"type {jtype!r}; expected one of {', '.join(JOINT_PARAM_SIZES)}",
                                    path=path, field=where + ".Type")
        if int(parent) >= 0 and jtype == "none":
            raise MotionFormatError("type 'none' on a non-root joint; expected spherical, revolute, fixed, "
                                    "prismatic or planar", path=path, field=where + ".Type")
        off = [_number(jd.get(k, 0.0), path, f"{where}.{k}") for k in ("AttachX", "AttachY", "AttachZ")]
        theta = [_number(jd.get(k, 0.0), path, f"{where}.{k}")
                 for k in ("AttachThetaX", "AttachThetaY", "AttachThetaZ")]
        if any(abs(t) > 0 for t in theta):
            raise MotionFormatError(f"AttachTheta {theta}; only zero attach rotations are supported", path=path,
                                    field=where + ".AttachTheta")
        names.append(name)
        parents.append(int(parent))
        offsets.append(off if int(parent) >= 0 else [0.0, 0.0, 0.0])  # DeepMimic zeroes the root attach
        types.append(jtype)
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise MotionFormatError(f"joint name {dup!r} appears twice; expected unique names", path=path,
                                field="Skeleton.Joints")
    skeleton = Skeleton(tuple(names), tuple(parents), np.asarray(offsets, dtype=np.float64))
    return DeepMimicCharacter(skeleton, tuple(types), raw, str(path))


def _axis_angle_quat(axis: int, angle: np.ndarray) -> np.ndarray:
    q = np.zeros(angle.shape + (4,))
    q[..., 0] = np.cos(angle / 2)
    q[..., 1 + axis] = np.sin(angle / 2)
    return q


def _resample_keyframes(times: np.ndarray, rotations: np.ndarray, translations: np.ndarray, fps: float):
    """Sample keyframes at ``times`` (F,) uniformly at k / fps (slerp / lerp), k = 0..floor(T fps)."""
    n = int(np.floor(times[-1] * fps + 1e-9)) + 1
    t = np.arange(n) / fps
    i1 = np.clip(np.searchsorted(times, t, side="right"), 1, len(times) - 1)
    i0 = i1 - 1
    a = np.clip((t - times[i0]) / (times[i1] - times[i0]), 0.0, 1.0)
    r = quat_slerp(rotations[i0], rotations[i1], np.broadcast_to(a[:, None], (n, rotations.shape[1])))
    tr = translations[i0] + a[:, None, None] * (translations[i1] - translations[i0])
    return r, tr


def read_deepmimic(motion_path: str | Path, character_path: str | Path | DeepMimicCharacter, *,
                   fps: float | None = None, limits: InputLimits = DEFAULT_LIMITS) -> Clip:
    """Read a DeepMimic motion file on its character into a Clip (see :func:`parse_deepmimic`)."""
    return parse_deepmimic(None, character_path, source=motion_path, fps=fps, limits=limits)


def parse_deepmimic(text: str | bytes | None, character_path: str | Path | DeepMimicCharacter, *,
                    source: str | Path = "<string>", fps: float | None = None,
                    limits: InputLimits = DEFAULT_LIMITS) -> Clip:
    """Parse a DeepMimic motion (JSON text, or None to read the file ``source``) on its character into a Clip
    (metres, Y up, the character faces +X).

    fps: frame rate; default 1 / median dt, snapped to an integer within 0.1% (files store 0.016666 for
    60 fps). Rows are keyframes lasting ``dt``; where the dts differ by more than 1% (humanoid3d_roll) the
    keyframes are re-sampled uniformly at ``fps`` (slerp / lerp), otherwise rows are frames as they are. Quaternions are normalised (the files
    store 6 decimals) and made sign-continuous over frames.
    Raises MotionFormatError naming the file and the field (``Frames[i][k]``) for malformed input or input
    beyond ``limits`` (joints, frames as stored and after the keyframe resampling).
    """
    char = character_path if isinstance(character_path, DeepMimicCharacter) else \
        read_deepmimic_character(character_path)
    path = Path(source)
    raw = _load_json(path, text)
    frames = raw.get("Frames") if isinstance(raw, dict) else None
    if not isinstance(frames, list) or not frames:
        raise MotionFormatError("no frames; expected a non-empty list of rows", path=path, field="Frames")
    limits.check_joints(char.skeleton.num_joints, str(char.path), field="Skeleton.Joints")
    limits.check_frames(len(frames), str(path), field="Frames", what="rows")
    width = char.num_params
    for i, row in enumerate(frames):
        if not isinstance(row, list) or len(row) != width:
            n = len(row) if isinstance(row, list) else type(row).__name__
            raise MotionFormatError(f"row has {n} values; expected {width} for character "
                                    f"{Path(char.path).name} (dt, root 7, joint params)", path=path,
                                    field=f"Frames[{i}]")
    try:
        data = np.asarray(frames, dtype=np.float64)
    except (TypeError, ValueError):
        data = None
    if data is None or not np.isfinite(data).all():
        for i, row in enumerate(frames):
            for k, v in enumerate(row):
                _number(v, path, f"Frames[{i}][{k}]")
    f = data.shape[0]
    dts = data[:, 0]
    seg = dts[:-1] if f > 1 else dts  # the last frame's dt is unused by DeepMimic
    if f > 1 and not (seg > 0).all():
        i = int(np.argmax(~(seg > 0)))
        raise MotionFormatError(f"dt {seg[i]!r}; expected a positive frame duration", path=path,
                                field=f"Frames[{i}][0]")
    uniform = f < 2 or np.abs(seg - seg[0]).max() <= 0.01 * seg[0]
    if fps is None:
        if f < 2 and not (seg[0] > 0):
            raise MotionFormatError(f"dt {seg[0]!r}; expected a positive frame duration (or pass fps=)",
                                    path=path, field="Frames[0][0]")
        fps = 1.0 / float(np.median(seg))
        near = round(fps)
        if near > 0 and abs(fps - near) <= 1e-3 * fps:  # files store dt = 0.016666 for 60 fps
            fps = float(near)
    sk = char.skeleton
    j_n = sk.num_joints
    rotations = np.zeros((f, j_n, 4))
    rotations[..., 0] = 1.0
    translations = np.broadcast_to(np.asarray(sk.offsets), (f, j_n, 3)).copy()
    col = 1
    for j, (jtype, parent) in enumerate(zip(char.types, sk.parents)):
        if parent < 0:
            translations[:, j] = data[:, col:col + 3]
            q, qcol = data[:, col + 3:col + 7], col + 3
            col += 7
        elif jtype == "spherical":
            q, qcol = data[:, col:col + 4], col
            col += 4
        elif jtype == "revolute":
            q, qcol = _axis_angle_quat(2, data[:, col]), None
            col += 1
        elif jtype == "prismatic":
            translations[:, j, 0] += data[:, col]
            q, qcol = None, None
            col += 1
        elif jtype == "planar":
            translations[:, j, 0] += data[:, col]
            translations[:, j, 1] += data[:, col + 1]
            q, qcol = _axis_angle_quat(2, data[:, col + 2]), None
            col += 3
        else:  # fixed
            q, qcol = None, None
        if q is not None:
            n = np.linalg.norm(q, axis=-1)
            if qcol is not None and (n < 0.5).any():
                i = int(np.argmax(n < 0.5))
                raise MotionFormatError(f"quaternion of joint {sk.names[j]!r} has norm {n[i]:.3g}; expected a unit "
                                        "quaternion (w, x, y, z)", path=path, field=f"Frames[{i}][{qcol}:{qcol + 4}]")
            rotations[:, j] = q / n[:, None]
    # sign continuity over frames, w >= 0 in the first frame
    rotations[0] = np.where(rotations[0, :, :1] < 0, -rotations[0], rotations[0])
    d = np.sum(rotations[1:] * rotations[:-1], axis=-1)
    sign = np.concatenate([np.ones((1, j_n)), np.cumprod(np.where(d < 0, -1.0, 1.0), axis=0)])
    rotations = rotations * sign[..., None]
    labels = {"loop": raw.get("Loop")} if isinstance(raw.get("Loop"), str) else {}
    if not uniform:  # keyframes with varying durations (humanoid3d_roll): sample uniformly at fps
        limits.check_frames(math.floor(float(np.sum(seg)) * fps + 1e-9) + 1 if math.isfinite(float(np.sum(seg)) * fps)
                            else math.inf, str(path), field="Frames", what="frames after resampling the keyframes")
        rotations, translations = _resample_keyframes(np.concatenate([[0.0], np.cumsum(seg)]), rotations,
                                                      translations, float(fps))
    return Clip(skeleton=sk, rotations=rotations, translations=translations, fps=float(fps), name=path.stem,
                labels=labels, source=str(path))
