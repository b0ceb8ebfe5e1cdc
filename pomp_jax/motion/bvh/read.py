"""BVH (Biovision Hierarchy) reading: ``parse_bvh(text, ...)`` / ``read_bvh(path, ...)`` -> Clip.

See docs/bvh.md for the supported format and errors.

Reading follows the CHANNELS line of every joint (any rotation order, position channels on any joint, joints
with no or only some channels). A joint's local rotation is the product of its rotation channels in the listed
order, ``R = R_{c0}(a0) @ R_{c1}(a1) @ R_{c2}(a2)`` (angles in degrees in the file); its local translation is its
position channels where present and its OFFSET on the other axes. Malformed input raises
:class:`~pomp_jax.errors.MotionFormatError` naming the file, the 1-based line and what was expected.

Everything here is host-side NumPy float64; the MOTION block is parsed in one vectorised call and the
Euler -> quaternion conversion is vectorised over frames and joints.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np

from pomp_jax.errors import MotionFormatError
from pomp_jax.motion import rotations as rot
from pomp_jax.motion.limits import DEFAULT_LIMITS, InputLimits
from pomp_jax.motion.types import Clip, Skeleton

__all__ = ["parse_bvh", "read_bvh", "CHANNEL_NAMES", "DEFAULT_ROOT_CHANNELS", "DEFAULT_JOINT_CHANNELS"]

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANONICAL = {n.lower(): n for n in CHANNEL_NAMES}
DEFAULT_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
DEFAULT_JOINT_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")
_AXIS = {"X": 0, "Y": 1, "Z": 2}
# Strict decimal number (what BVH writers emit); anything else in MOTION is reported as non-numeric.
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
_NONFINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.ASCII | re.IGNORECASE)
_INT = re.compile(r"[+-]?\d+", re.ASCII)
_FRAMES = re.compile(r"frames\s*:\s*(.*)", re.IGNORECASE)
_FRAME_TIME = re.compile(r"frame\s*time\s*:\s*(.*)", re.IGNORECASE)
# Frame rates within this relative distance of an integer are snapped to it (headers store e.g. 0.0333333).
_FPS_SNAP = 1e-4


# ----------------------------------------------------------------------------------------------------------
# Reading


class _Cursor:
    """Token cursor over the header lines that remembers the 1-based line of each token."""

    def __init__(self, lines: list[str]) -> None:
        self.lines = lines
        self.i = -1
        self.toks: list[str] = []
        self.k = 0

    @property
    def line(self) -> int:
        return max(self.i, 0) + 1

    def next(self) -> str | None:
        while self.k >= len(self.toks):
            self.i += 1
            if self.i >= len(self.lines):
                self.i = len(self.lines) - 1 if self.lines else 0
                self.toks, self.k = [], 0
                return None
            self.toks, self.k = self.lines[self.i].split(), 0
        tok = self.toks[self.k]
        self.k += 1
        return tok

    def rest_of_line(self) -> list[str]:
        rest = self.toks[self.k:]
        self.k = len(self.toks)
        return rest

    def peek_same_line(self) -> str | None:
        return self.toks[self.k] if self.k < len(self.toks) else None


def _short(tok: str, n: int = 40) -> str:
    return repr(tok if len(tok) <= n else tok[:n] + "...")


class _Header:
    """Result of parsing HIERARCHY and the MOTION header lines."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[tuple[float, float, float] | None] = []
        self.offset_lines: list[int] = []
        self.channels: list[tuple[str, ...]] = []
        self.open_lines: list[int] = []
        self.end_sites: list[tuple[int, tuple[float, float, float]]] = []
        self.end_site_lines: list[int] = []
        self.frames = 0
        self.frames_line = 0
        self.frame_time = 0.0
        self.frame_time_line = 0
        self.data_start = 0          # 0-based index of the first line after "Frame Time:"


def _parse_offset(vals: list[str], err, what: str) -> tuple[float, float, float]:
    if len(vals) != 3:
        err(f"OFFSET of {what} has {len(vals)} value(s) {' '.join(map(_short, vals[:6]))}; expected 3 numbers")
    out = []
    for v in vals:
        if _NUMBER.fullmatch(v) is None:
            if _NONFINITE.fullmatch(v):
                err(f"OFFSET of {what} has a NaN or infinite value {_short(v)}; expected finite numbers")
            err(f"OFFSET of {what} has the non-numeric value {_short(v)}; expected 3 numbers")
        x = float(v)
        if not math.isfinite(x):
            err(f"OFFSET of {what} has the out-of-range value {_short(v)}; expected finite numbers")
        out.append(x)
    return (out[0], out[1], out[2])


def _parse_channels(vals: list[str], err, what: str) -> tuple[str, ...]:
    if not vals:
        err(f"CHANNELS of {what} has no count; expected 'CHANNELS <n> <name> ...'")
    count, names = vals[0], vals[1:]
    if _INT.fullmatch(count) is None or int(count) < 0:
        err(f"CHANNELS of {what}: count {_short(count)} is not a non-negative integer; "
            "expected 'CHANNELS <n> <name> ...'")
    n = int(count)
    if n != len(names):
        err(f"CHANNELS of {what} declares {n} channel(s) but lists {len(names)} name(s); "
            "expected the count to match the names on the line")
    out: list[str] = []
    for name in names:
        canon = _CANONICAL.get(name.lower())
        if canon is None:
            err(f"unknown channel name {_short(name)} for {what}; expected one of {', '.join(CHANNEL_NAMES)}")
        if canon in out:
            err(f"channel {canon} listed twice for {what}; expected each channel at most once")
        out.append(canon)
    return tuple(out)


def _parse_header(lines: list[str], src: str, limits: InputLimits = DEFAULT_LIMITS) -> _Header:
    h = _Header()
    cur = _Cursor(lines)
    names: dict[str, int] = {}
    depth = [0]                       # joints open on the stack
    ncols = [0]

    def err(msg: str, line: int | None = None):
        raise MotionFormatError(msg, path=src, line=cur.line if line is None else line)

    tok = cur.next()
    if tok is None:
        err("empty file; expected a BVH file starting with HIERARCHY", line=1)
    if tok.upper() != "HIERARCHY":
        err(f"found {_short(tok)}; expected HIERARCHY (missing HIERARCHY section)")
    if cur.rest_of_line():
        err("unexpected text after HIERARCHY; expected HIERARCHY alone on its line")
    tok = cur.next()
    if tok is None:
        err("file ends after HIERARCHY; expected 'ROOT <name>'")
    if tok.upper() != "ROOT":
        err(f"found {_short(tok)}; expected 'ROOT <name>'")

    # stack entries: ("joint", index) or ("end", parent index, open line, [offset])
    stack: list[tuple] = []

    def open_joint(kind: str, parent: int) -> None:
        name = cur.peek_same_line()
        if name is None:
            err(f"{kind} without a name; expected '{kind} <name>'")
        cur.next()
        if name in ("{", "}"):
            err(f"{kind} without a name; expected '{kind} <name>'")
        if name in names:
            first = h.open_lines[names[name]]
            err(f"duplicate joint name {_short(name)} (first defined at line {first}); expected unique names")
        limits.check_joints(len(h.names) + 1, src, line=cur.line)
        if depth[0] > limits.max_depth:
            err(f"{kind} {_short(name)} is nested {depth[0]} levels deep; expected at most {limits.max_depth} "
                "(raise --max-depth to accept it)")
        line = cur.line
        brace = cur.next()
        if brace != "{":
            err(f"found {_short(brace) if brace is not None else 'end of file'} after {kind} {name}; "
                "expected '{'")
        names[name] = len(h.names)
        h.names.append(name)
        h.parents.append(parent)
        h.offsets.append(None)
        h.offset_lines.append(line)
        h.channels.append(())
        h.open_lines.append(line)
        stack.append(("joint", len(h.names) - 1))
        depth[0] += 1

    open_joint("ROOT", -1)
    seen_channels: set[int] = set()
    while stack:
        tok = cur.next()
        top = stack[-1]
        if top[0] == "joint":
            j = top[1]
            what = f"joint {h.names[j]}"
        else:
            j = top[1]
            what = f"the End Site of {h.names[j]}"
        if tok is None:
            err(f"file ends inside {what} (opened at line {h.open_lines[j] if top[0] == 'joint' else top[2]}); "
                "expected '}' (unbalanced braces) and a MOTION section")
        up = tok.upper()
        if up == "OFFSET":
            vals = cur.rest_of_line()
            if top[0] == "end":
                if top[3]:
                    err(f"second OFFSET in {what}; expected one OFFSET")
                top[3].append(_parse_offset(vals, err, what))
                top[3].append(cur.line)
            else:
                if h.offsets[j] is not None:
                    err(f"second OFFSET in {what}; expected one OFFSET per joint")
                h.offsets[j] = _parse_offset(vals, err, what)
                h.offset_lines[j] = cur.line
        elif up == "CHANNELS":
            if top[0] == "end":
                err(f"CHANNELS in {what}; End Sites have no channels, expected OFFSET or '}}'")
            if j in seen_channels:
                err(f"second CHANNELS line in {what}; expected one per joint")
            seen_channels.add(j)
            h.channels[j] = _parse_channels(cur.rest_of_line(), err, what)
            ncols[0] += len(h.channels[j])
            if ncols[0] > limits.max_channels:
                err(f"more than {limits.max_channels} channels in all; expected at most {limits.max_channels} "
                    "(raise --max-channels to accept it)")
        elif up == "JOINT":
            if top[0] == "end":
                err(f"JOINT inside {what}; expected OFFSET or '}}'")
            open_joint("JOINT", j)
        elif up == "END":
            if top[0] == "end":
                err(f"End Site inside {what}; expected OFFSET or '}}'")
            if (cur.peek_same_line() or "").upper() == "SITE":
                cur.next()
            line = cur.line
            brace = cur.next()
            if brace != "{":
                err(f"found {_short(brace) if brace is not None else 'end of file'} after End Site; "
                    "expected '{'")
            stack.append(("end", j, line, []))
        elif tok == "}":
            stack.pop()
            if top[0] == "joint":
                depth[0] -= 1
            if top[0] == "end":
                if not top[3]:
                    err(f"{what} (opened at line {top[2]}) has no OFFSET; expected 'OFFSET x y z'")
                h.end_sites.append((j, top[3][0]))
                h.end_site_lines.append(top[3][1])
            elif h.offsets[j] is None:
                err(f"{what} (opened at line {h.open_lines[j]}) has no OFFSET; expected 'OFFSET x y z'")
        elif up == "MOTION":
            err(f"MOTION while {what} is still open (unbalanced braces); expected '}}'")
        elif up == "ROOT":
            err(f"ROOT inside {what}; expected JOINT, End Site or '}}'")
        elif tok == "{":
            err(f"unexpected '{{' in {what} (unbalanced braces); expected OFFSET, CHANNELS, JOINT, End Site "
                "or '}'")
        else:
            err(f"found {_short(tok)} in {what}; expected OFFSET, CHANNELS, JOINT, End Site or '}}'")

    root_closed = cur.line
    tok = cur.next()
    if tok is None:
        err("file ends after the hierarchy; expected a MOTION section (missing MOTION)")
    up = tok.upper()
    if up == "ROOT":
        err("a second ROOT; expected MOTION (only one skeleton per file is supported)")
    if up != "MOTION":
        err(f"found {_short(tok)} after the root joint closed at line {root_closed} (unbalanced braces?); "
            "expected MOTION")
    if cur.rest_of_line():
        err("unexpected text after MOTION; expected MOTION alone on its line")

    # Frames: and Frame Time: on the next non-blank lines.
    i = cur.i + 1

    def next_nonblank(i: int) -> int:
        while i < len(lines) and not lines[i].strip():
            i += 1
        return i

    i = next_nonblank(i)
    if i >= len(lines):
        err("file ends after MOTION; expected 'Frames: <count>'", line=len(lines))
    m = _FRAMES.fullmatch(lines[i].strip())
    if m is None:
        err(f"found {_short(lines[i].strip())}; expected 'Frames: <count>' (missing Frames: line)", line=i + 1)
    val = m.group(1).strip()
    if _INT.fullmatch(val) is None:
        err(f"frame count {_short(val)} is not an integer; expected 'Frames: <count>'", line=i + 1)
    if len(val) > 18:
        err(f"frame count {_short(val)} is too large; expected 'Frames: <count>'", line=i + 1)
    h.frames, h.frames_line = int(val), i + 1
    if h.frames < 0:
        err(f"negative frame count {h.frames}; expected a count >= 0", line=i + 1)
    limits.check_frames(h.frames, src, line=i + 1, what="frames declared by 'Frames:'")
    i = next_nonblank(i + 1)
    if i >= len(lines):
        err("file ends after Frames:; expected 'Frame Time: <seconds>'", line=len(lines))
    m = _FRAME_TIME.fullmatch(lines[i].strip())
    if m is None:
        err(f"found {_short(lines[i].strip())}; expected 'Frame Time: <seconds>' (missing Frame Time: line)",
            line=i + 1)
    val = m.group(1).strip()
    if _NUMBER.fullmatch(val) is None:
        err(f"frame time {_short(val)} is not a number; expected 'Frame Time: <seconds>'", line=i + 1)
    h.frame_time, h.frame_time_line = float(val), i + 1
    if not math.isfinite(h.frame_time) or h.frame_time < 0:
        err(f"frame time {val} is negative or out of range; expected a positive number of seconds", line=i + 1)
    h.data_start = i + 1
    return h


def _channel_labels(h: _Header) -> list[str]:
    return [f"{h.names[j]}.{c}" for j in range(len(h.names)) for c in h.channels[j]]


def _parse_rows_slow(lines: list[str], h: _Header, ncols: int, src: str) -> tuple[np.ndarray, list[int]]:
    """Line-by-line MOTION parser: exact diagnostics. Returns the (F, C) data and each row's 1-based line."""
    labels = None
    rows: list[list[float]] = []
    row_lines: list[int] = []
    for idx in range(h.data_start, len(lines)):
        toks = lines[idx].split()
        if not toks:
            continue
        line = idx + 1
        if len(rows) >= h.frames:
            raise MotionFormatError(
                f"data row beyond the {h.frames} frame(s) declared by 'Frames:' (line {h.frames_line}); "
                f"expected exactly {h.frames} rows", path=src, line=line)
        if len(toks) != ncols:
            raise MotionFormatError(
                f"frame {len(rows) + 1} has {len(toks)} value(s); expected {ncols} (one per channel)",
                path=src, line=line)
        vals = []
        for c, t in enumerate(toks):
            x = float(t) if _NUMBER.fullmatch(t) else None
            if x is None or not math.isfinite(x):
                labels = labels or _channel_labels(h)
                kind = ("a NaN or infinite value" if (x is not None or _NONFINITE.fullmatch(t))
                        else "the non-numeric value")
                raise MotionFormatError(
                    f"frame {len(rows) + 1} has {kind} {_short(t)} in column {c + 1} ({labels[c]}); "
                    "expected a finite number", path=src, line=line)
            vals.append(x)
        rows.append(vals)
        row_lines.append(line)
    if len(rows) < h.frames:
        raise MotionFormatError(
            f"MOTION is truncated: 'Frames: {h.frames}' (line {h.frames_line}) but only {len(rows)} data row(s) "
            f"follow; expected {h.frames} rows of {ncols} values", path=src, line=max(len(lines), 1))
    data = np.asarray(rows, dtype=np.float64).reshape(len(rows), ncols)
    return data, row_lines


def _parse_rows(lines: list[str], h: _Header, ncols: int, src: str) -> np.ndarray:
    if ncols == 0:
        for idx in range(h.data_start, len(lines)):
            if lines[idx].strip():
                raise MotionFormatError("data row in a file whose hierarchy declares no channels; expected none",
                                        path=src, line=idx + 1)
        if h.frames:
            raise MotionFormatError(f"'Frames: {h.frames}' but the hierarchy declares no channels; expected "
                                    "'Frames: 0' (nothing to animate)", path=src, line=h.frames_line)
        return np.zeros((0, 0))
    data = None
    if h.frames > 0:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                data = np.loadtxt(lines[h.data_start:], dtype=np.float64, comments=None, ndmin=2)
        except Exception:  # noqa: BLE001 - any failure: the exact diagnostics come from the slow path
            data = None
    if data is not None and data.shape == (h.frames, ncols) and np.isfinite(data).all():
        return data
    data, _ = _parse_rows_slow(lines, h, ncols, src)
    return data


def _complete_order(axes: str) -> str:
    """Complete 0-3 distinct axis letters to a 3-letter Tait-Bryan order (missing axes appended)."""
    return axes + "".join(a for a in "XYZ" if a not in axes)


def _row_line(lines: list[str], h: _Header, frame: int) -> int:
    seen = -1
    for idx in range(h.data_start, len(lines)):
        if lines[idx].strip():
            seen += 1
            if seen == frame:
                return idx + 1
    return h.data_start


def _check_line_lengths(text: str, lines: list[str], src: str, limits: InputLimits) -> None:
    """MotionFormatError naming the first line longer than ``limits.max_line_chars``."""
    if len(text) <= limits.max_line_chars:
        return
    lengths = np.fromiter(map(len, lines), np.int64, len(lines))
    over = np.nonzero(lengths > limits.max_line_chars)[0]
    if over.size:
        i = int(over[0])
        raise MotionFormatError(f"line of {int(lengths[i])} characters; expected at most {limits.max_line_chars} "
                                "(raise --max-line-chars to accept it)", path=src, line=i + 1)


def parse_bvh(text: str | bytes, *, source: str = "<string>", scale: float = 1.0, fps: float | None = None,
              limits: InputLimits = DEFAULT_LIMITS) -> Clip:
    """Parse BVH text into a :class:`Clip`.

    Args:
        text: the whole file as a string (LF, CRLF or CR line ends; tabs or spaces); bytes are decoded as
            UTF-8, falling back to Latin-1.
        source: file name used in error messages and as ``Clip.source``; the clip name is its stem.
        scale: multiplies every length (OFFSETs, End Sites and position channels), e.g. 0.01 for cm -> m.
        fps: frames per second overriding the header's ``Frame Time`` (e.g. 60 for the CMU Daz clips).
        limits: largest input accepted (joints, depth, channels, line length, frames); beyond it a
            MotionFormatError names the line, before any slow work.

    Returns a Clip with ``rotations`` (F, J, 4) unit quaternions (w, x, y, z), sign-continuous along frames
    with w >= 0 in the first frame, ``translations`` (F, J, 3), and a Skeleton that keeps each joint's
    channel list and the End Sites.

    Raises:
        MotionFormatError: malformed input (names the file, the 1-based line and what was expected).
        ValueError: ``scale`` or ``fps`` is not a positive finite number.
    """
    scale = _positive("scale", scale)
    if fps is not None:
        fps = _positive("fps", fps)
    src = str(source)
    if isinstance(text, (bytes, bytearray, memoryview)):
        text = _decode(bytes(text))
    if text.startswith("\ufeff"):
        text = text[1:]
    lines = text.splitlines()
    _check_line_lengths(text, lines, src, limits)
    h = _parse_header(lines, src, limits)
    if fps is None:
        if h.frame_time <= 0:
            raise MotionFormatError(f"frame time {h.frame_time}; expected a positive number of seconds "
                                    "(or pass fps=...)", path=src, line=h.frame_time_line)
        fps_val = 1.0 / h.frame_time
        if not math.isfinite(fps_val):
            raise MotionFormatError(f"frame time {h.frame_time} is too small; expected a positive number "
                                    "of seconds", path=src, line=h.frame_time_line)
        near = round(fps_val)
        if near > 0 and abs(fps_val - near) <= _FPS_SNAP * fps_val:
            fps_val = float(near)
    else:
        fps_val = float(fps)

    with np.errstate(over="ignore", invalid="ignore"):
        return _build_clip(lines, h, src, scale, fps_val)


def _positive(what: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = float("nan")
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{what} {value!r}: expected a positive finite number")
    return x


def _build_clip(lines: list[str], h: _Header, src: str, scale: float, fps_val: float) -> Clip:
    J = len(h.names)
    ncols = sum(len(c) for c in h.channels)
    data = _parse_rows(lines, h, ncols, src)
    F = data.shape[0]

    offsets = np.asarray(h.offsets, dtype=np.float64).reshape(J, 3) * scale
    bad = ~np.isfinite(offsets).all(axis=1)
    if bad.any():
        j = int(np.argmax(bad))
        raise MotionFormatError(f"OFFSET of joint {h.names[j]} overflows after scaling by {scale}; expected "
                                "finite lengths", path=src, line=h.offset_lines[j])

    rotations = np.empty((F, J, 4), dtype=np.float64)
    rotations[...] = (1.0, 0.0, 0.0, 0.0)
    translations = np.empty((F, J, 3), dtype=np.float64)
    translations[...] = offsets
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    col = 0
    for j, chans in enumerate(h.channels):
        rot_axes, rot_cols = "", []
        for c in chans:
            axis = c[0]
            if c.endswith("position"):
                translations[:, j, _AXIS[axis]] = data[:, col] * scale
            else:
                rot_axes += axis
                rot_cols.append(col)
            col += 1
        if rot_axes:
            order = _complete_order(rot_axes)
            js, cols = groups.setdefault(order, ([], []))
            js.append(j)
            cols.append(rot_cols + [-1] * (3 - len(rot_cols)))
    for order, (js, cols) in groups.items():
        idx = np.asarray(cols)                                   # (Jg, 3); -1 = axis without a channel
        ang = np.where(idx >= 0, data[:, np.maximum(idx, 0)], 0.0)   # (F, Jg, 3) degrees
        rotations[:, js] = rot.euler_to_quat(np.deg2rad(ang), order)
    if F:
        rotations[0] = np.where(rotations[0, :, :1] < 0, -rotations[0], rotations[0])
        rotations = rot.quat_continuity(rotations, axis=0)
    fin = np.isfinite(translations).all(axis=(1, 2)) & np.isfinite(rotations).all(axis=(1, 2))
    if not fin.all():
        f = int(np.argmin(fin))
        raise MotionFormatError(f"frame {f + 1} overflows after scaling by {scale}; expected finite values",
                                path=src, line=_row_line(lines, h, f))

    end_sites = tuple((p, (o[0] * scale, o[1] * scale, o[2] * scale)) for p, o in h.end_sites)
    for (p, o), line in zip(end_sites, h.end_site_lines):
        if not all(math.isfinite(v) for v in o):
            raise MotionFormatError(f"the End Site OFFSET of {h.names[p]} overflows after scaling by {scale}; "
                                    "expected finite lengths", path=src, line=line)
    skeleton = Skeleton(names=tuple(h.names), parents=tuple(h.parents), offsets=offsets,
                        channels=tuple(h.channels), end_sites=end_sites)
    name = "" if src == "<string>" else _stem(src)
    return Clip(skeleton=skeleton, rotations=rotations, translations=translations, fps=fps_val, name=name,
                source=None if src == "<string>" else src)


def _stem(src: str) -> str:
    """Clip name from a source: the file stem; for 'archive.tar.xz:member.bvh' the member's stem."""
    tail = src
    if ":" in src and not re.match(r"^[A-Za-z]:[\\/][^:]*$", src):
        tail = src.rsplit(":", 1)[-1]
    return Path(tail).stem


def read_bvh(path, *, scale: float = 1.0, fps: float | None = None, limits: InputLimits = DEFAULT_LIMITS) -> Clip:
    """Read a BVH file (UTF-8, falling back to Latin-1). See :func:`parse_bvh`."""
    p = Path(path)
    return parse_bvh(_decode(p.read_bytes()), source=str(p), scale=scale, fps=fps, limits=limits)


def _decode(raw: bytes) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")
