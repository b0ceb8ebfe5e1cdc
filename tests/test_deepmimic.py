"""DeepMimic loader on all 20 real clips, plus named errors for malformed input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pomp_jax.errors import MotionFormatError, PompInputError
from pomp_jax.motion.deepmimic import read_deepmimic, read_deepmimic_character
from pomp_jax.motion.skeleton import fk_clip

NAMES = ["backflip", "cartwheel", "crawl", "dance_a", "dance_b", "dance_spin", "getup_facedown", "getup_faceup",
         "jog", "jump", "kick", "punch", "roll", "run", "sideflip", "spin", "spinkick", "stealthy_walk", "walk",
         "zombie_walk"]
CHAR_JOINTS = ("root", "chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
               "right_wrist", "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow", "left_wrist")


@pytest.fixture(scope="module")
def dm(data_root):
    root = data_root / "deepmimic"
    return root, read_deepmimic_character(root / "characters" / "humanoid3d.txt")


def test_character_skeleton(dm):
    _, ch = dm
    sk = ch.skeleton
    assert sk.names == CHAR_JOINTS
    assert sk.parents == (-1, 0, 1, 0, 3, 4, 1, 6, 7, 0, 9, 10, 1, 12, 13)
    assert ch.types[4] == "revolute" and ch.types[8] == "fixed" and ch.types[1] == "spherical"
    assert ch.num_params == 44
    np.testing.assert_allclose(sk.offsets[4], [0.0, -0.421546, 0.0])


def test_all_real_clips_load_and_are_plausible(dm):
    root, ch = dm
    files = sorted((root / "motions").glob("humanoid3d_*.txt"))
    assert [f.stem.removeprefix("humanoid3d_") for f in files] == NAMES
    for f in files:
        clip = read_deepmimic(f, ch)
        assert clip.num_frames >= 20, f.name
        assert clip.fps in (16.0, 24.0, 30.0, 60.0, 120.0), (f.name, clip.fps)
        assert np.isfinite(clip.rotations).all() and np.isfinite(clip.translations).all()
        np.testing.assert_allclose(np.linalg.norm(clip.rotations, axis=-1), 1.0, atol=1e-9)
        gp = fk_clip(clip)
        assert np.isfinite(gp).all()
        y = gp[..., 1]
        # ankles (end effectors) near the ground at some point, nothing far below it
        assert y.min() > -0.15, (f.name, y.min())
        ankles = [ch.skeleton.index("left_ankle"), ch.skeleton.index("right_ankle")]
        assert y[:, ankles].min() < 0.2, f.name
        # neck height: standing clips reach ~1.2-1.6 m; the crawl stays low
        top = np.percentile(y.max(axis=1), 95)
        if f.stem.endswith("crawl"):
            assert 0.2 < top < 0.8, (f.name, top)
        else:
            assert 1.0 < top < 2.0, (f.name, top)


def test_revolute_knee_bends_about_local_z(dm):
    """A revolute angle rotates about local Z: knee angle -> quaternion (cos a/2, 0, 0, sin a/2)."""
    root, ch = dm
    clip = read_deepmimic(root / "motions" / "humanoid3d_walk.txt", ch)
    frames = np.array(json.loads((root / "motions" / "humanoid3d_walk.txt").read_text())["Frames"])
    knee_col = 1 + 7 + 4 + 4 + 4  # dt, root, chest, neck, right_hip
    a = frames[:, knee_col]
    q = clip.rotations[:, ch.skeleton.index("right_knee")]
    q = q * np.sign(q[:, :1])
    np.testing.assert_allclose(q[:, 0], np.cos(a / 2) * np.sign(np.cos(a / 2)), atol=1e-9)
    np.testing.assert_allclose(q[:, 3], np.sin(a / 2) * np.sign(np.cos(a / 2)), atol=1e-9)
    assert np.abs(q[:, 1:3]).max() == 0.0
    assert np.ptp(a) > 0.5  # the knee really bends in a walk
    assert clip.fps == 30.0 and clip.num_frames == len(frames)


def test_nonuniform_keyframes_are_resampled(dm):
    """humanoid3d_roll has keyframes of 1/60 and 2/60 s: sampled uniformly at 60 fps over the same duration."""
    root, ch = dm
    path = root / "motions" / "humanoid3d_roll.txt"
    frames = np.array(json.loads(path.read_text())["Frames"])
    duration = frames[:-1, 0].sum()
    clip = read_deepmimic(path, ch)
    assert clip.fps == 60.0
    assert clip.num_frames == int(np.floor(duration * 60 + 1e-9)) + 1
    times = np.concatenate([[0.0], np.cumsum(frames[:-1, 0])])
    long = int(np.argmax(frames[:-1, 0]))  # the one 2/60 s segment
    assert frames[long, 0] > 1.5 * np.median(frames[:-1, 0])
    # a clip frame inside the long segment is the linear blend of its two keyframes (root position)
    k = long + 1
    a = (k / 60.0 - times[long]) / (times[long + 1] - times[long])
    assert 0.2 < a < 0.8
    want = frames[long, 1:4] + a * (frames[long + 1, 1:4] - frames[long, 1:4])
    np.testing.assert_allclose(clip.translations[k, 0], want, atol=1e-9)
    # and it is NOT simply the raw row k (which would be the next keyframe, shifted in time)
    assert np.abs(clip.translations[k + 1, 0] - frames[k + 1, 1:4]).max() > 1e-4
    np.testing.assert_allclose(clip.translations[0, 0], frames[0, 1:4], atol=1e-9)


# ------------------------------------------------------------------------------------ malformed input
def _write(tmp: Path, name: str, obj) -> Path:
    p = tmp / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


def test_malformed_motion_errors_name_file_and_field(dm, tmp_path):
    root, ch = dm
    good = json.loads((root / "motions" / "humanoid3d_walk.txt").read_text())

    p = _write(tmp_path, "bad_json.txt", "{ not json")
    with pytest.raises(MotionFormatError, match=r"bad_json\.txt:1: invalid JSON"):
        read_deepmimic(p, ch)

    p = _write(tmp_path, "no_frames.txt", {"Loop": "wrap"})
    with pytest.raises(MotionFormatError, match=r"no_frames\.txt \[Frames\]"):
        read_deepmimic(p, ch)

    short = dict(good, Frames=[good["Frames"][0], good["Frames"][1][:-1]])
    p = _write(tmp_path, "short_row.txt", short)
    with pytest.raises(MotionFormatError, match=r"short_row\.txt \[Frames\[1\]\]: row has 43 values; expected 44"):
        read_deepmimic(p, ch)

    rows = [list(r) for r in good["Frames"][:3]]
    rows[2][10] = "x"
    p = _write(tmp_path, "text_value.txt", dict(good, Frames=rows))
    with pytest.raises(MotionFormatError, match=r"text_value\.txt \[Frames\[2\]\[10\]\]"):
        read_deepmimic(p, ch)

    rows = [list(r) for r in good["Frames"][:3]]
    rows[1][8:12] = [0.0, 0.0, 0.0, 0.0]  # chest quaternion zero
    p = _write(tmp_path, "zero_quat.txt", dict(good, Frames=rows))
    with pytest.raises(MotionFormatError, match=r"zero_quat\.txt \[Frames\[1\]\[8:12\]\].*chest"):
        read_deepmimic(p, ch)

    rows = [list(r) for r in good["Frames"][:3]]
    rows[0][0] = 0.0
    p = _write(tmp_path, "zero_dt.txt", dict(good, Frames=rows))
    with pytest.raises(MotionFormatError, match=r"zero_dt\.txt \[Frames\[0\]\[0\]\]"):
        read_deepmimic(p, ch)

    with pytest.raises(MotionFormatError, match=r"missing\.txt: cannot read"):
        read_deepmimic(tmp_path / "missing.txt", ch)


def test_malformed_character_errors(dm, tmp_path):
    root, _ = dm
    good = json.loads((root / "characters" / "humanoid3d.txt").read_text())

    def variant(name, edit):
        obj = json.loads(json.dumps(good))
        edit(obj["Skeleton"]["Joints"])
        return _write(tmp_path, name, obj)

    p = variant("bad_parent.txt", lambda js: js[4].__setitem__("Parent", 7))
    with pytest.raises(MotionFormatError, match=r"bad_parent\.txt \[Skeleton\.Joints\[4\]\.Parent\]"):
        read_deepmimic_character(p)
    p = variant("bad_type.txt", lambda js: js[4].__setitem__("Type", "ball"))
    with pytest.raises(MotionFormatError, match=r"bad_type\.txt \[Skeleton\.Joints\[4\]\.Type\]"):
        read_deepmimic_character(p)
    p = variant("bad_attach.txt", lambda js: js[2].__setitem__("AttachY", "tall"))
    with pytest.raises(MotionFormatError, match=r"bad_attach\.txt \[Skeleton\.Joints\[2\]\.AttachY\]"):
        read_deepmimic_character(p)
    p = variant("theta.txt", lambda js: js[2].__setitem__("AttachThetaZ", 0.3))
    with pytest.raises(MotionFormatError, match=r"theta\.txt \[Skeleton\.Joints\[2\]\.AttachTheta\]"):
        read_deepmimic_character(p)
    p = _write(tmp_path, "empty.txt", {"Skeleton": {"Joints": []}})
    with pytest.raises(MotionFormatError, match=r"empty\.txt \[Skeleton\.Joints\]"):
        read_deepmimic_character(p)


# ------------------------------------------------------------------- FK against the character's geometry
def _chain_sum(joints: list[dict], j: int) -> np.ndarray:
    """Position of joint j in the zero pose: its Attach offsets summed up the chain (root excluded)."""
    p = np.zeros(3)
    while joints[j]["Parent"] >= 0:
        p += [joints[j]["AttachX"], joints[j]["AttachY"], joints[j]["AttachZ"]]
        j = joints[j]["Parent"]
    return p


def test_fk_matches_the_character_files_geometry(dm):
    """FK of the loader against what humanoid3d.txt implies, read straight from its JSON.

    1. zero pose: every joint at its Attach offsets summed along the chain;
    2. on every frame of real clips, each limb capsule of BodyDefs (thigh, shin, upper arm, forearm: attached
       to joint j, axis along j's local Y) contains the next joint: the child joint lies on the capsule's axis
       (placed by j's FK rotation) and the capsule's centre is near the middle of the bone; the capsule's length
       (cylinder Param1 + diameter Param0) matches the bone;
    3. the foot boxes (attached to the ankles) reach DeepMimic's floor y = 0 in the walk and the jog, and the
       ankles never go below the sole height (5 cm: box centre 2.25 cm below the ankle, half height 2.75 cm).
    """
    from pomp_jax.motion import rotations as R
    from pomp_jax.motion.skeleton import fk_clip_full, forward_kinematics

    root, ch = dm
    raw = json.loads((root / "characters" / "humanoid3d.txt").read_text())
    joints = raw["Skeleton"]["Joints"]
    sk = ch.skeleton
    # 1. zero pose
    j_n = sk.num_joints
    rot = np.tile([1.0, 0.0, 0.0, 0.0], (1, j_n, 1))
    trans = np.asarray(sk.offsets, np.float64)[None].copy()
    trans[0, 0] = [0.3, 0.9, -0.2]
    gp = np.asarray(forward_kinematics(sk, rot, trans)[1])[0]
    want = np.stack([_chain_sum(joints, j) for j in range(j_n)]) + [0.3, 0.9, -0.2]
    np.testing.assert_allclose(gp, want, atol=1e-6)
    assert abs(gp[sk.index("left_ankle"), 1] - (0.9 - 0.421546 - 0.40987)) < 1e-6

    # 2. limb capsules on real poses
    bodies = {b["ID"]: b for b in raw["BodyDefs"]}
    limbs = [(j, k) for k, jd in enumerate(joints) for j in [jd["Parent"]]
             if j >= 0 and bodies[j]["Shape"] == "capsule" and sk.children(j) == [k]]
    assert sorted(sk.names[j] for j, _ in limbs) == sorted(["right_hip", "right_knee", "right_shoulder", "right_elbow",
                                                            "left_hip", "left_knee", "left_shoulder", "left_elbow"])
    for name in ("walk", "cartwheel", "roll"):
        clip = read_deepmimic(root / "motions" / f"humanoid3d_{name}.txt", ch)
        gr, gp = (np.asarray(a, np.float64) for a in fk_clip_full(clip))
        for j, k in limbs:
            b = bodies[j]
            centre = gp[:, j] + R.quat_rotate(gr[:, j], np.array([b["AttachX"], b["AttachY"], b["AttachZ"]]))
            axis = R.quat_rotate(gr[:, j], np.array([0.0, 1.0, 0.0]))
            bone = gp[:, k] - gp[:, j]
            length = np.linalg.norm(bone, axis=-1)
            off_axis = np.linalg.norm(np.cross(gp[:, k] - centre, axis), axis=-1)
            assert off_axis.max() < 1e-4, (name, sk.names[j], off_axis.max())
            mid = np.linalg.norm(centre - (gp[:, j] + gp[:, k]) / 2, axis=-1)
            assert mid.max() < 0.01, (name, sk.names[j], mid.max())
            capsule = b["Param1"] + b["Param0"]
            assert abs(capsule - length.mean()) < 0.05, (sk.names[j], capsule, length.mean())
            np.testing.assert_allclose(length, np.linalg.norm(sk.offsets[k]), atol=1e-5)

    # 3. foot boxes on the floor
    for name in ("walk", "jog"):
        clip = read_deepmimic(root / "motions" / f"humanoid3d_{name}.txt", ch)
        gr, gp = (np.asarray(a, np.float64) for a in fk_clip_full(clip))
        lowest = []
        for ankle in ("left_ankle", "right_ankle"):
            j = sk.index(ankle)
            b = bodies[j]
            half = np.array([b["Param0"], b["Param1"], b["Param2"]]) / 2
            corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
            corners = corners + [b["AttachX"], b["AttachY"], b["AttachZ"]]
            pts = gp[:, j, None] + R.quat_rotate(gr[:, j, None], corners[None])
            lowest.append(pts[..., 1].min(axis=1))
            sole = b["AttachY"] - half[1]
            assert abs(sole + 0.05) < 1e-9
            assert gp[:, j, 1].min() > -sole - 0.01, (name, ankle)
        assert abs(np.min(lowest)) < 0.01, (name, np.min(lowest))


# ---------------------------------------------------------------------------- the prepare pipeline
def test_deepmimic_labels_from_names():
    from pomp_jax.motion.dataset import deepmimic_labels_from_name

    assert deepmimic_labels_from_name("humanoid3d_getup_faceup") == {"content": "getup-faceup"}
    assert deepmimic_labels_from_name("humanoid3d_walk") == {"content": "walk"}
    assert deepmimic_labels_from_name("humanoid3d_dance_a") == {"content": "dance-a"}
    assert deepmimic_labels_from_name("atlas_roll", "atlas") == {"content": "roll"}
    assert deepmimic_labels_from_name("roll") == {"content": "roll"}


def test_prepare_deepmimic_folder_labels_and_errors(dm, tmp_path):
    """DeepMimic motions in a folder: found by content, character found in ../characters, canonical (+Z
    forward, 60 fps), labelled from the names; malformed files become named failures."""
    from pomp_jax.motion.dataset import PreparedDataset, iter_sources, prepare

    root, _ = dm
    motions = tmp_path / "dm" / "motions"
    motions.mkdir(parents=True)
    (tmp_path / "dm" / "characters").mkdir()
    (tmp_path / "dm" / "characters" / "humanoid3d.txt").write_bytes(
        (root / "characters" / "humanoid3d.txt").read_bytes())
    for n in ("run", "jog"):
        (motions / f"humanoid3d_{n}.txt").write_bytes((root / "motions" / f"humanoid3d_{n}.txt").read_bytes())
    good = json.loads((root / "motions" / "humanoid3d_run.txt").read_text())
    _write(motions, "humanoid3d_short_row.txt", dict(good, Frames=[good["Frames"][0], good["Frames"][1][:-2]]))
    _write(motions, "humanoid3d_truncated.txt", '{"Loop": "wrap", "Frames": [[0.03, 1, 2,')
    _write(motions, "notes.txt", "plain notes, not a motion")                 # passed over
    _write(motions, "other.txt", {"Skeleton": {"Joints": []}})               # a JSON without Frames: passed over
    items = list(iter_sources(motions))
    assert [i.name for i in items] == ["humanoid3d_jog", "humanoid3d_run", "humanoid3d_short_row",
                                       "humanoid3d_truncated"]
    assert {i.kind for i in items} == {"deepmimic"}
    assert items[0].character == str(tmp_path / "dm" / "characters" / "humanoid3d.txt")

    out = tmp_path / "out"
    summary = prepare(motions, out, progress=False)
    assert summary.written == 2 and len(summary.failed) == 2
    errors = {f["source"].split("/")[-1]: f["error"] for f in summary.failed}
    assert "humanoid3d_short_row.txt [Frames[1]]: row has 42 values; expected 44" in errors["humanoid3d_short_row.txt"]
    assert "humanoid3d_truncated.txt:1: invalid JSON" in errors["humanoid3d_truncated.txt"]
    ds = PreparedDataset(out)
    assert ds.clip_names() == ["humanoid3d_jog", "humanoid3d_run"]
    assert ds.vocab["content"] == ["jog", "run"]
    rec = ds.manifest["clips"]["humanoid3d_run"]
    assert rec["fps"] == 60.0 and rec["frames"] == 2 * 24 + 1     # 25 keyframes at 30 fps -> 0.8 s at 60 fps
    c = ds.clip("humanoid3d_run", ["root_position", "root_yaw", "positions"])
    # canonical: the character runs along +Z (DeepMimic's +X), ground at the ankles
    d = c["root_position"][-1] - c["root_position"][0]
    assert d[2] > 2.0 * abs(d[0]) and d[2] > 1.0, d

    # no character beside the motions: a named failure listing where it looked; --deepmimic-character fixes it
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "humanoid3d_jog.txt").write_bytes((root / "motions" / "humanoid3d_jog.txt").read_bytes())
    with pytest.raises(Exception, match="no clip could be prepared"):
        prepare(lone, tmp_path / "out2", progress=False)
    fail = json.loads((tmp_path / "out2" / "manifest.json").read_text())["failures"]["humanoid3d_jog"]["error"]
    assert "no DeepMimic character file found" in fail and "characters/humanoid3d.txt" in fail
    assert "--deepmimic-character" in fail
    s = prepare(lone, tmp_path / "out2", progress=False,
                deepmimic_character=root / "characters" / "humanoid3d.txt")
    assert s.written == 1
    with pytest.raises(PompInputError, match=r"nope\.txt \[--deepmimic-character\]"):
        list(iter_sources(lone, deepmimic_character=tmp_path / "nope.txt"))
