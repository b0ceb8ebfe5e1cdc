"""Forward kinematics against an independent scipy/numpy reference on real clips of every skeleton.

The reference parses the BVH text itself (its own tokenizer), turns each joint's Euler channels into rotation
matrices with ``scipy.spatial.transform.Rotation`` in the channel order the file gives, and composes 4x4
transforms in float64 numpy. The code under test is ``pomp_jax.motion.bvh.read_bvh`` (or a clip built here
from scipy quaternions) followed by the FK (float64 NumPy for clips; JAX float32 under jit).
"""

from __future__ import annotations

import json
import tarfile
from pathlib import Path

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pomp_jax.errors import ShapeError
from pomp_jax.motion.skeleton import ancestors, end_site_positions, fk_clip, fk_clip_full, forward_kinematics
from pomp_jax.motion.types import Clip, Skeleton

# Length unit of each source, in metres (the FK tolerance is 0.1 mm after this scaling).
BANDAI_M = 0.01
CMU31_M = 0.056444
DAZ_M = 0.01  # centimetres (measured by canonical.detect_scale and the 1.57 m head-to-foot chain)
TOL_M = 1e-4


# ----------------------------------------------------------------------------------------------- reference
def ref_parse_bvh(text: str):
    """Minimal independent BVH reader: (names, parents, offsets, channels, end_sites, motion (F, C), dt)."""
    tok = text.split()
    i = 0
    names, parents, offsets, channels, end_sites = [], [], [], [], []
    stack: list[int] = []
    in_end = False
    assert tok[0] == "HIERARCHY"
    i = 1
    while tok[i] != "MOTION":
        t = tok[i]
        if t in ("ROOT", "JOINT"):
            names.append(tok[i + 1])
            parents.append(stack[-1] if stack else -1)
            i += 2
        elif t == "End":
            in_end = True
            i += 2
        elif t == "{":
            if not in_end:
                stack.append(len(names) - 1)
            i += 1
        elif t == "}":
            if in_end:
                in_end = False
            else:
                stack.pop()
            i += 1
        elif t == "OFFSET":
            v = [float(x) for x in tok[i + 1 : i + 4]]
            if in_end:
                end_sites.append((stack[-1], v))
            else:
                offsets.append(v)
            i += 4
        elif t == "CHANNELS":
            n = int(tok[i + 1])
            channels.append(tok[i + 2 : i + 2 + n])
            i += 2 + n
        else:
            raise AssertionError(f"unexpected token {t!r}")
    assert tok[i + 1] == "Frames:" and tok[i + 3] == "Frame" and tok[i + 4] == "Time:"
    nf = int(tok[i + 2])
    dt = float(tok[i + 5])
    nums = np.array([float(x) for x in tok[i + 6 :]], dtype=np.float64)
    nc = sum(len(c) for c in channels)
    return names, parents, np.array(offsets), channels, end_sites, nums.reshape(nf, nc), dt


def ref_local(offsets, channels, motion):
    """Per-joint local (F, J, 3, 3) rotation matrices (scipy, float64) and (F, J, 3) translations."""
    f, j = motion.shape[0], len(channels)
    rot = np.zeros((f, j, 3, 3))
    trans = np.broadcast_to(offsets, (f, j, 3)).copy()
    col = 0
    for k, ch in enumerate(channels):
        block = motion[:, col : col + len(ch)]
        col += len(ch)
        rnames = [c for c in ch if c.endswith("rotation")]
        ridx = [n for n, c in enumerate(ch) if c.endswith("rotation")]
        pidx = {c[0]: n for n, c in enumerate(ch) if c.endswith("position")}
        for axis_i, axis in enumerate("XYZ"):
            if axis in pidx:
                trans[:, k, axis_i] = block[:, pidx[axis]]
        if rnames:
            seq = "".join(c[0].upper() for c in rnames)  # upper case: intrinsic, R = R_1 R_2 R_3
            rot[:, k] = Rotation.from_euler(seq, block[:, ridx], degrees=True).as_matrix()
        else:
            rot[:, k] = np.eye(3)
    return rot, trans


def ref_fk(parents, rot, trans):
    """Compose 4x4 homogeneous transforms root to leaf in float64: (F, J, 4, 4) global transforms."""
    f, j = rot.shape[:2]
    local = np.zeros((f, j, 4, 4))
    local[..., :3, :3] = rot
    local[..., :3, 3] = trans
    local[..., 3, 3] = 1.0
    glob = np.zeros_like(local)
    for k, p in enumerate(parents):
        glob[:, k] = local[:, k] if p < 0 else glob[:, p] @ local[:, k]
    return glob


def clip_from_reference(names, parents, offsets, channels, end_sites, motion, dt) -> Clip:
    """A Clip built from the reference parse (scipy quaternions), for testing FK apart from the loader."""
    rot, trans = ref_local(offsets, channels, motion)
    q = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat(scalar_first=True).reshape(rot.shape[:2] + (4,))
    sk = Skeleton(tuple(names), tuple(parents), offsets, tuple(tuple(c) for c in channels),
                  tuple((p, tuple(o)) for p, o in end_sites))
    return Clip(sk, q, trans, 1.0 / dt, name="ref")


# --------------------------------------------------------------------------------------------- fixtures
def _first_bvh_member(archive: Path) -> tuple[str, str]:
    with tarfile.open(archive, "r:xz") as tar:
        for m in tar:
            if m.isfile() and m.name.endswith(".bvh"):
                return m.name, tar.extractfile(m).read().decode("utf-8", errors="replace")
    raise AssertionError(f"no .bvh member in {archive}")


BVH_CASES = {
    "bandai1": (lambda root: root / "bandai-namco" / "bandai-namco-1.tar.xz", BANDAI_M, 22),
    "bandai2": (lambda root: root / "bandai-namco" / "bandai-namco-2.tar.xz", BANDAI_M, 22),
    "cmu31": (lambda root: root / "cmu" / "cmu31-120fps" / "131_01.bvh", CMU31_M, 31),
    "daz43": (lambda root: root / "cmu" / "daz43-60fps" / "08_04_60fps.bvh", DAZ_M, 43),
}


def _bvh_text(path: Path) -> str:
    if path.suffix == ".xz":
        return _first_bvh_member(path)[1]
    return path.read_text()


@pytest.fixture(scope="module", params=sorted(BVH_CASES))
def bvh_case(request, data_root):
    where, unit, joints = BVH_CASES[request.param]
    path = where(data_root)
    text = _bvh_text(path)
    return request.param, path, text, unit, joints


# ---------------------------------------------------------------------------------------------- tests
def test_fk_matches_scipy_reference_on_reference_clip(bvh_case):
    """JAX FK on scipy-built quaternions == float64 4x4 composition (FK checked apart from any loader)."""
    name, _, text, unit, joints = bvh_case
    parsed = ref_parse_bvh(text)
    names, parents, offsets, channels, end_sites, motion, dt = parsed
    assert len(names) == joints
    rot, trans = ref_local(offsets, channels, motion)
    ref = ref_fk(parents, rot, trans)
    clip = clip_from_reference(*parsed)
    grot, gpos = fk_clip_full(clip)
    err_m = np.abs(gpos - ref[..., :3, 3]).max() * unit
    assert err_m < TOL_M, f"{name}: max joint position error {err_m * 1e3:.4f} mm"
    # global rotations agree too (up to quaternion sign)
    ref_q = Rotation.from_matrix(ref[..., :3, :3].reshape(-1, 3, 3)).as_quat(scalar_first=True)
    dots = np.abs(np.sum(ref_q * grot.reshape(-1, 4), axis=-1))
    assert dots.min() > 1 - 1e-5, f"{name}: global rotation mismatch, min |<q_ref, q>| {dots.min()}"
    # End Sites: parent transform applied to the offset
    if end_sites:
        es = np.asarray(end_site_positions(clip.skeleton, grot, gpos))
        ref_es = np.stack([ref[:, p, :3, :3] @ np.asarray(o) + ref[:, p, :3, 3] for p, o in end_sites], axis=1)
        assert np.abs(es - ref_es).max() * unit < TOL_M


def test_fk_of_read_bvh_matches_scipy_reference(bvh_case):
    """The project's BVH loader + JAX FK == independent scipy reference, < 0.1 mm on every joint/frame."""
    bvh = pytest.importorskip("pomp_jax.motion.bvh")
    name, path, text, unit, joints = bvh_case
    clip = bvh.parse_bvh(text, source=str(path))
    names, parents, offsets, channels, end_sites, motion, dt = ref_parse_bvh(text)
    assert clip.skeleton.names == tuple(names)
    assert clip.skeleton.parents == tuple(parents)
    rot, trans = ref_local(offsets, channels, motion)
    ref = ref_fk(parents, rot, trans)
    gpos = fk_clip(clip)
    diff = np.abs(gpos - ref[..., :3, 3]) * unit
    err_m = diff.max()
    print(f"\nFK vs scipy {name}: {gpos.shape[0]} frames x {joints} joints, max {err_m * 1e6:.2f} um, "
          f"mean {diff.mean() * 1e6:.3f} um")  # shown with pytest -s; numbers quoted in docs/motion.md
    assert err_m < TOL_M, f"{name}: max joint position error {err_m * 1e3:.4f} mm"


def test_fk_deepmimic_matches_scipy_reference(data_root):
    """DeepMimic loader + JAX FK == scipy composition of the raw JSON numbers (revolute about local Z)."""
    from pomp_jax.motion.deepmimic import read_deepmimic

    motion_path = data_root / "deepmimic" / "motions" / "humanoid3d_walk.txt"
    char_path = data_root / "deepmimic" / "characters" / "humanoid3d.txt"
    clip = read_deepmimic(motion_path, char_path)
    joints = json.loads(char_path.read_text())["Skeleton"]["Joints"]
    frames = np.array(json.loads(motion_path.read_text())["Frames"], dtype=np.float64)
    f = frames.shape[0]
    glob = np.zeros((f, len(joints), 4, 4))
    col = 1
    for k, jd in enumerate(joints):
        local = np.tile(np.eye(4), (f, 1, 1))
        if jd["Parent"] < 0:
            local[:, :3, 3] = frames[:, col : col + 3]
            local[:, :3, :3] = Rotation.from_quat(frames[:, col + 3 : col + 7], scalar_first=True).as_matrix()
            col += 7
        else:
            local[:, :3, 3] = [jd["AttachX"], jd["AttachY"], jd["AttachZ"]]
            if jd["Type"] == "spherical":
                local[:, :3, :3] = Rotation.from_quat(frames[:, col : col + 4], scalar_first=True).as_matrix()
                col += 4
            elif jd["Type"] == "revolute":
                local[:, :3, :3] = Rotation.from_rotvec(frames[:, col, None] * np.array([0.0, 0.0, 1.0])).as_matrix()
                col += 1
        glob[:, k] = local if jd["Parent"] < 0 else glob[:, jd["Parent"]] @ local
    assert col == frames.shape[1]
    gpos = fk_clip(clip)
    err = np.abs(gpos - glob[..., :3, 3]).max()
    print(f"\nFK vs scipy deepmimic walk: {f} frames x {len(joints)} joints, max {err * 1e6:.2f} um, "
          f"mean {np.abs(gpos - glob[..., :3, 3]).mean() * 1e6:.3f} um")
    assert err < TOL_M, f"deepmimic walk: max joint position error {err * 1e3:.4f} mm"


def _toy_skeleton() -> Skeleton:
    return Skeleton(("root", "a", "b", "c"), (-1, 0, 1, 0), np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 2.0]]),
                    end_sites=((2, (0.0, 0.0, 0.5)),))


def _random_pose(seed, lead, j):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=lead + (j, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q, rng.normal(size=lead + (j, 3)).astype(np.float32)


def test_fk_jit_vmap_and_leading_dims_agree():
    sk = _toy_skeleton()
    q, t = _random_pose(0, (3, 5), sk.num_joints)
    gr, gp = jax.jit(forward_kinematics)(sk, q, t)  # skeleton passed as a pytree argument
    assert gr.shape == (3, 5, 4, 4) and gp.shape == (3, 5, 4, 3)
    vr, vp = jax.jit(jax.vmap(jax.vmap(lambda a, b: forward_kinematics(sk, a, b))))(q, t)
    np.testing.assert_allclose(vp, gp, atol=1e-6)
    np.testing.assert_allclose(vr, gr, atol=1e-6)
    # a chain check by hand: joint b = t0 + R0 t1 + R0 R1 t2
    r = Rotation.from_quat(np.asarray(q[0, 0]), scalar_first=True).as_matrix()
    tt = np.asarray(t[0, 0])
    want_b = tt[0] + r[0] @ tt[1] + r[0] @ r[1] @ tt[2]
    np.testing.assert_allclose(gp[0, 0, 2], want_b, atol=1e-5)
    # end site of b
    es = jax.jit(lambda a, b: end_site_positions(sk, a, b))(gr, gp)
    want_es = want_b + r[0] @ r[1] @ r[2] @ np.array([0, 0, 0.5])
    np.testing.assert_allclose(es[0, 0, 0], want_es, atol=1e-5)


def test_fk_is_differentiable():
    sk = _toy_skeleton()
    q, t = _random_pose(1, (2,), sk.num_joints)
    g = jax.jit(jax.grad(lambda tt: forward_kinematics(sk, q, tt)[1][..., 2, 0].sum()))(t)
    # d pos_b.x / d root translation x is 1
    np.testing.assert_allclose(g[:, 0, 0], 1.0, atol=1e-6)
    assert np.all(np.isfinite(g))


def test_fk_shape_errors_are_named():
    sk = _toy_skeleton()
    with pytest.raises(ShapeError, match="rotations"):
        forward_kinematics(sk, np.zeros((2, 3, 4)), np.zeros((2, 4, 3)))
    with pytest.raises(ShapeError, match="translations"):
        forward_kinematics(sk, np.zeros((2, 4, 4)), np.zeros((2, 4, 2)))
    bad = Skeleton(("a", "b"), (1, -1), np.zeros((2, 3)))
    with pytest.raises(ShapeError, match="parent"):
        forward_kinematics(bad, np.zeros((4,)) + np.array([[1.0, 0, 0, 0]] * 2), np.zeros((2, 3)))


@pytest.mark.parametrize("lead", [(), (700,), (3, 5)])
def test_fk_numpy_and_jax_agree(lead):
    """The one FK: NumPy inputs give float64 NumPy, JAX inputs (jitted) give JAX; both agree to 1e-5."""
    sk = _toy_skeleton()
    q, t = _random_pose(2, lead, sk.num_joints)
    nr, npos = forward_kinematics(sk, q, t)
    assert isinstance(npos, np.ndarray) and npos.dtype == np.float64 and nr.dtype == np.float64
    jr, jpos = jax.jit(lambda a, b: forward_kinematics(sk, a, b))(q, t)
    assert isinstance(jpos, jax.Array)
    np.testing.assert_allclose(npos, np.asarray(jpos), atol=1e-5)
    np.testing.assert_allclose(nr, np.asarray(jr), atol=1e-5)
    es_n = end_site_positions(sk, nr, npos)
    assert isinstance(es_n, np.ndarray)
    np.testing.assert_allclose(es_n, np.asarray(end_site_positions(sk, jr, jpos)), atol=1e-5)
    if len(lead) == 1:
        clip = Clip(sk, np.asarray(q), np.asarray(t), 30.0)
        np.testing.assert_allclose(fk_clip(clip), npos, atol=1e-12)


def test_ancestors_nearest_first():
    parents = (-1, 0, 1, 0, 3, 4)
    assert ancestors(parents, 5) == [4, 3, 0]
    assert ancestors(parents, 2) == [1, 0]
    assert ancestors(parents, 0) == []
