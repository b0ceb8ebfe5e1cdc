"""The JAX / NumPy twins of the simulator boundary, each pinned by one parametrised equivalence test.

Twins: the controller's two paths (``Controller.torques`` / ``torques_np`` with ``set_points`` /
``set_points_np``), ``perturb.xfrc`` / ``xfrc_np``, ``perturb.residual_scale`` / ``residual_scale_np``,
``Controller.dof_scale`` / ``dof_scale_np``, ``clearance.substep_qpos`` / ``substep_targets``, the external
wrench on the root (``wrench.RootWrench.ratios`` / ``ratios_np``, ``wrench.user_force_active`` / ``_np``) and
the two runners (``runner.MJXRunner`` (``step.sim_step``) / ``runner.CRunner`` (``cmujoco.CSim.step``)).
``clearance.blend_poses`` is one implementation for JAX and NumPy arrays (checked here on both).
Tolerances: JAX runs float32, NumPy / C MuJoCo float64.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

sys.path.insert(0, str(Path(__file__).parent))
from sim_helpers import tiny_skeleton  # noqa: E402

from pomp_jax.motion import rotations as R  # noqa: E402
from pomp_jax.sim.character import build_character  # noqa: E402
from pomp_jax.sim.clearance import blend_poses, substep_qpos, substep_targets  # noqa: E402
from pomp_jax.sim.controller import SetPoint  # noqa: E402
from pomp_jax.sim.pd import LEGACY_PD, PDConfig  # noqa: E402
from pomp_jax.sim.perturb import Pull, Pushes, residual_scale, residual_scale_np, xfrc, xfrc_np  # noqa: E402
from pomp_jax.sim.pose import (Pose, make_pose_map, pose_to_qpos, poses_to_qpos_np, qpos_to_pose,  # noqa: E402
                               qpos_to_poses_np)
from pomp_jax.sim.runner import CRunner, MJXRunner  # noqa: E402
from pomp_jax.sim.scene import build_model, scene_xml  # noqa: E402
from pomp_jax.sim.step import SimConfig, make_sim, sim_meta  # noqa: E402
from pomp_jax.sim.wrench import RootWrench, user_force_active, user_force_active_np  # noqa: E402


@pytest.fixture(scope="module")
def tiny():
    ch = build_character(tiny_skeleton())
    return ch, build_model(ch)


def _rand_qpos(rng, m, pm):
    q = rng.normal(size=m.nq)
    q[:3] *= 0.3
    for a in [3, *pm.ball_qadr]:
        q[a:a + 4] /= np.linalg.norm(q[a:a + 4])
    return q


def _same_sign(got: np.ndarray, ref: np.ndarray, pm) -> np.ndarray:
    """``got`` (..., nq) with each quaternion flipped to the hemisphere of ``ref``'s (q and -q are one rotation)."""
    got = np.array(got, np.float64, copy=True)
    for a in [3, *pm.ball_qadr]:
        s = np.where(np.sum(got[..., a:a + 4] * ref[..., a:a + 4], -1, keepdims=True) < 0, -1.0, 1.0)
        got[..., a:a + 4] *= s
    return got


# ------------------------------------------------------------------------------------------------------
# The controller: one object, two paths

CONTROLLER_CASES = [
    pytest.param(PDConfig(root_force_limit=500.0, root_torque_limit=300.0), SetPoint(), 1.0, False, id="pd"),
    pytest.param(PDConfig(root_force_limit=500.0, root_torque_limit=300.0), SetPoint(track_velocity="all"), 1.0,
                 False, id="target-velocity"),
    pytest.param(PDConfig(root_force_limit=500.0, root_torque_limit=300.0),
                 SetPoint(track_velocity="root", interpolate_targets=True), 0.3, False, id="root-scale-interpolated"),
    pytest.param(PDConfig(), SetPoint(track_velocity="all", interpolate_targets=True), 1.0, True, id="dof-scale"),
    pytest.param(PDConfig(damping_in_model=False, damping_ratio=1.0, root_force_limit=50.0, root_torque_limit=30.0),
                 SetPoint(track_velocity="all"), 0.5, True, id="explicit-damping"),
]


@pytest.mark.parametrize("pd, setpoint, root_scale, pulled", CONTROLLER_CASES)
def test_controller_jax_and_numpy_paths_agree(tiny, pd, setpoint, root_scale, pulled):
    """Random states and targets: the JAX path's set points (substeps, nq) and target velocity (nv,) equal
    the NumPy path's to 1e-5 (float32 vs float64), its generalised forces the NumPy path's to rtol 1e-4,
    atol 1e-3 N (m) at every substep; the forces are not trivially small."""
    ch, m0 = tiny
    cfg = SimConfig(fps=30.0, substeps=4, pd=pd, pull_gain_scales=(0.0, 0.25, 0.5))
    meta, kp, kd = sim_meta(ch, build_model(ch), cfg)
    pm = meta.pose_map
    c_np = meta.controller(kp, kd, setpoint)
    c_jx = meta.controller(jnp.asarray(kp), jnp.asarray(kd), setpoint)
    rng = np.random.default_rng(0)
    pull = None
    if pulled:
        hand = mujoco.mj_name2id(meta.mj_model, mujoco.mjtObj.mjOBJ_BODY, ch.skeleton.names[-1])
        pull = Pull(np.array([hand]), np.zeros((1, 3)), np.ones(1), np.ones(1), np.array([True]))
    dof_np, dof_jx = c_np.dof_scale_np(pull), c_jx.dof_scale(pull)
    assert (dof_np is None) == (not pulled) and (dof_jx is None) == (not pulled)
    if pulled:
        np.testing.assert_allclose(np.asarray(dof_jx), dof_np)
        assert dof_np.min() == 0.0
    for trial in range(3):
        prev, tq = _rand_qpos(rng, meta.mj_model, pm), _rand_qpos(rng, meta.mj_model, pm)
        tq = prev + 0.1 * (tq - prev)                               # a small step between frames
        for a in [3, *pm.ball_qadr]:
            tq[a:a + 4] /= np.linalg.norm(tq[a:a + 4])
        q, v = _rand_qpos(rng, meta.mj_model, pm), rng.normal(size=pm.nv)
        _, tqs_np, tv_np = c_np.set_points_np(tq, prev)
        _, tqs_jx, tv_jx = c_jx.set_points(jnp.asarray(tq, jnp.float32), jnp.asarray(prev, jnp.float32),
                                           jnp.int32(1))
        tqs_np = np.asarray(tqs_np)
        np.testing.assert_allclose(_same_sign(np.asarray(tqs_jx), tqs_np, pm), tqs_np, atol=1e-5)
        assert (tv_np is None) == (tv_jx is None)
        if tv_np is not None:
            np.testing.assert_allclose(np.asarray(tv_jx), tv_np, rtol=1e-4, atol=1e-4)
        for k in range(cfg.substeps):
            a = c_np.torques_np(q, v, tqs_np[k], tv_np, root_scale, dof_np)
            b = c_jx.torques(jnp.asarray(q), jnp.asarray(v), jnp.asarray(tqs_np[k]),
                             None if tv_np is None else jnp.asarray(tv_np), jnp.float32(root_scale),
                             None if dof_jx is None else dof_jx)
            assert np.abs(a).max() > 1.0
            np.testing.assert_allclose(a, np.asarray(b), rtol=1e-4, atol=1e-3)
        if pd.root_force_limit > 0:                                 # the residual saturates at the scaled limit
            far = tq.copy()
            far[:3] += [2.0, 0.0, 0.0]
            f = c_np.torques_np(q, np.zeros(pm.nv), far, None, root_scale)[0:3]
            np.testing.assert_allclose(np.linalg.norm(f), pd.root_force_limit * root_scale, rtol=1e-9)


# ------------------------------------------------------------------------------------------------------
# The other twins


def _xfrc(tiny, rng):
    _, m = tiny
    pushes = Pushes(np.array([1, 2, 1]), np.array([3, 0, 5]), np.array([6, 2, 6]), rng.normal(size=(3, 3)) * 100,
                    rng.normal(size=(3, 3)) * 10)
    pull = Pull(np.array([3, 4]), rng.normal(size=(2, 3)), np.array([300.0, 50.0]), np.array([50.0, 1e4]),
                np.array([True, True]))
    xpos = rng.normal(size=(m.nbody, 3))
    out = []
    for f in (0, 2, 5):
        a = xfrc_np(m.nbody, f, xpos, pushes, pull)
        b = xfrc(m.nbody, jnp.int32(f), jnp.asarray(xpos, jnp.float32),
                 jax.tree_util.tree_map(lambda x: jnp.asarray(x), pushes),
                 jax.tree_util.tree_map(lambda x: jnp.asarray(x), pull))
        out.append((a, np.asarray(b)))
    return out, dict(rtol=1e-5, atol=1e-3)


def _residual_scale(tiny, rng):
    pushes = Pushes(np.array([1, 2]), np.array([10, 40]), np.array([13, 41]),
                    np.array([[300.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), np.zeros((2, 3)))
    jp = jax.tree_util.tree_map(jnp.asarray, pushes)
    a = np.array([residual_scale_np(pushes, f, 5, 0.3) for f in range(50)])
    b = np.array([float(residual_scale(jp, jnp.int32(f), 5, 0.3)) for f in range(50)])
    np.testing.assert_allclose(a[[9, 10, 17, 18, 40]], [1.0, 0.3, 0.3, 1.0, 1.0])   # a zero push (40) is ignored
    assert residual_scale_np(None, 10, 5, 0.3) == 1.0 and float(residual_scale(None, jnp.int32(10), 5, 0.3)) == 1.0
    return [(a, b)], dict(rtol=1e-7, atol=0.0)


def _dof_scale(tiny, rng):
    ch, _ = tiny
    meta, kp, kd = sim_meta(ch, build_model(ch), SimConfig(pull_gain_scales=(0.0, 0.25, 0.5)))
    c = meta.controller(kp, kd)
    pull = Pull(np.array([3, meta.mj_model.nbody - 1]), np.zeros((2, 3)), np.ones(2), np.ones(2),
                np.array([True, False]))
    return [(c.dof_scale_np(pull), np.asarray(c.dof_scale(jax.tree_util.tree_map(jnp.asarray, pull))))], \
        dict(rtol=0.0, atol=0.0)


def _substep(tiny, rng):
    ch, m = tiny
    meta, _, _ = sim_meta(ch, build_model(ch), SimConfig(substeps=8))
    pm = meta.pose_map
    q0 = _rand_qpos(rng, m, pm)
    q1 = q0 + 0.1 * rng.normal(size=m.nq)
    for a in [3, *pm.ball_qadr]:
        q1[a:a + 4] /= np.linalg.norm(q1[a:a + 4])
    k = 8
    ref = substep_targets(meta.mj_model, q0, q1, k, meta.frame_dt)
    w = (np.arange(k) + 1) / k
    got = np.asarray(jax.vmap(lambda wk: substep_qpos(pm, jnp.asarray(q0), jnp.asarray(q1), wk))(jnp.asarray(w)))
    np.testing.assert_allclose(ref[-1, :3], q1[:3], atol=1e-9)                 # ends on the frame's target
    assert np.abs(ref[0] - q1).max() > 0.01 and np.abs(ref[0] - q0).max() > 0.001  # and moves between the two
    return [(ref, _same_sign(got, ref, pm))], dict(rtol=0.0, atol=1e-5)


def _blend(tiny, rng):
    a = Pose(rng.normal(size=3), R.quat_normalize(rng.normal(size=(5, 4))))
    b = Pose(rng.normal(size=3), R.quat_normalize(rng.normal(size=(5, 4))))
    out = []
    for w in (0.0, 0.3, 1.0):
        n = blend_poses(a, b, w)
        j = blend_poses(Pose(jnp.asarray(a.root_pos), jnp.asarray(a.rotations)),
                        Pose(jnp.asarray(b.root_pos), jnp.asarray(b.rotations)), jnp.float32(w))
        assert isinstance(n.root_pos, np.ndarray) and n.root_pos.dtype == np.float64
        out += [(n.root_pos, np.asarray(j.root_pos)), (n.rotations, np.asarray(j.rotations))]
    return out, dict(rtol=0.0, atol=1e-5)


def _root_wrench(tiny, rng):
    """The measure on the same state in C MuJoCo (float64) and MJX (float32): random applied forces on a
    character in the air, without and with a weld of its root to the world (a non-contact constraint: the weld's
    force is solved by each engine: measured within 2e-5 relative)."""
    ch, m0 = tiny
    welded = mujoco.MjModel.from_xml_string(
        scene_xml(ch).replace("</worldbody>", '</worldbody>\n  <equality><weld body1="Hips"/></equality>'))
    out = []
    for m in (m0, welded):
        rw = RootWrench.of(m)
        assert rw.constraints == (m is welded)
        d = mujoco.MjData(m)
        d.qpos[2] += 1.0
        d.qpos[0] += 0.05                                    # off the weld's anchor: the weld pulls
        d.qvel[:] = 0.1 * rng.normal(size=m.nv)
        d.qfrc_applied[:] = 100.0 * rng.normal(size=m.nv)
        mujoco.mj_forward(m, d)
        assert d.ncon == 0
        mx = jax.jit(mjx.forward)(mjx.put_model(m), mjx.put_data(m, d))
        a = np.array(rw.ratios_np(m, d))
        b = np.array([float(x) for x in jax.jit(rw.ratios)(mx)])
        assert a.min() > 0.05
        out.append((a, b))
    return out, dict(rtol=1e-4, atol=1e-6)


def _user_force_active(tiny, rng):
    pushes = Pushes(np.array([1, 2]), np.array([10, 40]), np.array([13, 41]),
                    np.array([[300.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), np.zeros((2, 3)))
    jp = jax.tree_util.tree_map(jnp.asarray, pushes)
    pull = Pull(np.array([3]), np.zeros((1, 3)), np.ones(1), np.ones(1), np.array([False]))
    out = []
    for pl in (None, pull, pull._replace(active=np.array([True]))):
        jl = None if pl is None else jax.tree_util.tree_map(jnp.asarray, pl)
        a = np.array([user_force_active_np(f, pushes, pl) for f in range(50)])
        b = np.array([bool(user_force_active(jnp.int32(f), jp, jl)) for f in range(50)])
        if pl is None or not pl.active[0]:
            np.testing.assert_array_equal(np.flatnonzero(a), [10, 11, 12])    # the zero push (40) is none
        else:
            assert a.all()
        out.append((a, b))
    assert not user_force_active_np(10, None, None) and not bool(user_force_active(jnp.int32(10), None, None))
    return out, dict(rtol=0.0, atol=0.0)


@pytest.mark.parametrize("make", [pytest.param(_xfrc, id="xfrc"), pytest.param(_residual_scale, id="residual_scale"),
                                  pytest.param(_dof_scale, id="dof_scale"), pytest.param(_substep, id="substep"),
                                  pytest.param(_blend, id="blend_poses"), pytest.param(_root_wrench, id="root_wrench"),
                                  pytest.param(_user_force_active, id="user_force_active")])
def test_numpy_twin_equals_the_jax_one(tiny, make):
    pairs, tol = make(tiny, np.random.default_rng(3))
    for a, b in pairs:
        np.testing.assert_allclose(b, a, **tol)


# ------------------------------------------------------------------------------------------------------
# The two runners

RUN_FRAMES = 30


def test_mjx_runner_matches_the_c_runner():
    """``MJXRunner.step`` (float32 MJX) vs ``CRunner.step`` (float64 C MuJoCo), same model, controller and set
    point conditioning, 3 characters (one pushed 40 N s, one pulled by the head) over 30 frames: root within
    1 cm (the pulled one: over 10 frames; 10 cm over 30), the push counted as a 40 N s impulse in both to 2 %,
    vertical impulse totals within 2 %; the external wrench on the root: the push / pull flags equal, no
    residual force (the limit is 0) in either, the residual torque the same over the first 3 frames and, once
    it saturates (the standing body tips; float32 vs float64 sets the onset a few frames apart), over the last
    10 within 2 %."""
    ch = build_character(tiny_skeleton())
    sim = make_sim(ch, config=SimConfig(fps=30.0, substeps=8, pd=replace(LEGACY_PD, root_torque_limit=1000.0)))
    B, J = 3, ch.num_joints
    pose = Pose(jnp.asarray(ch.ref_root_pos, jnp.float32), jnp.tile(jnp.array([1.0, 0, 0, 0]), (J, 1)))
    targets = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + a.shape), pose)
    hips, head = sim.body_id("Hips"), sim.body_id("Head")
    pushes = Pushes(jnp.full((B, 1), hips, jnp.int32), jnp.full((B, 1), 5, jnp.int32), jnp.full((B, 1), 6, jnp.int32),
                    jnp.array([[[0, 0, 0.0]], [[40.0 * 30.0, 0, 0]], [[0, 0, 0.0]]]), jnp.zeros((B, 1, 3)))
    pull = Pull(jnp.full((B, 1), head, jnp.int32), jnp.tile(jnp.array([[0.0, 1.6, 3.0]]), (B, 1, 1)),
                jnp.full((B, 1), 300.0), jnp.full((B, 1), 120.0), jnp.array([[False], [False], [True]]))
    sp = SetPoint(track_velocity="root", interpolate_targets=True)
    mjx_runner, c_runner = MJXRunner(sim, setpoint=sp), CRunner.from_sim(sim, B, setpoint=sp)
    step = jax.jit(MJXRunner.step)
    ms, cs = mjx_runner.reset(targets), c_runner.reset(targets)
    m_root, c_root, m_imp, c_imp, m_w, c_w = [], [], [], [], [], []
    for _ in range(RUN_FRAMES):
        ms, mo = step(mjx_runner, ms, targets, pushes, pull)
        cs, co = c_runner.step(cs, targets, pushes, pull)
        assert not np.asarray(mo.failed).any() and not co.failed.any()
        m_root.append(np.asarray(mo.pose.root_pos))
        c_root.append(co.pose.root_pos)
        m_imp.append(np.asarray(mo.impulses))
        c_imp.append(co.impulses)
        m_w.append([np.asarray(a) for a in mo.wrench])
        c_w.append(list(co.wrench))
    m_root, c_root, m_imp, c_imp = map(np.stack, (m_root, c_root, m_imp, c_imp))
    err = np.abs(m_root - c_root).max(-1)                            # (frames, B)
    assert err[:, :2].max() < 0.01, err
    # the pulled character drifts apart faster (measured 5 mm at frame 10, 6.2 cm at frame 30, the same before
    # the controller became one object): a pull toward a point ahead keeps it walking off its balance
    assert err[:10, 2].max() < 0.01 and err[:, 2].max() < 0.1, err
    assert m_root[-1, 1, 0] - m_root[-1, 0, 0] > 0.02 and c_root[-1, 1, 0] - c_root[-1, 0, 0] > 0.02
    root_c = ch.colliders.index("root")
    for imp in (m_imp, c_imp):
        np.testing.assert_allclose(imp[5, 1, root_c, 0] - imp[5, 0, root_c, 0], 40.0, rtol=0.02)
    np.testing.assert_allclose(m_imp[..., 1].sum((0, 2)), c_imp[..., 1].sum((0, 2)), rtol=0.02)
    (m_f, m_t, m_p), (c_f, c_t, c_p) = ([np.stack([w[i] for w in ws]) for i in range(3)] for ws in (m_w, c_w))
    assert m_f.shape == c_f.shape == (RUN_FRAMES, B, 8)                          # every substep of every frame
    np.testing.assert_array_equal(m_p, c_p)
    np.testing.assert_array_equal(np.flatnonzero(c_p[:, 1, 0]), [5])             # the push's one frame
    assert not c_p[:, 0].any() and c_p[:, 2].all()                              # a zero push is none; the pull
    assert np.all(m_f == 0.0) and np.all(c_f == 0.0)
    np.testing.assert_allclose(m_t[:3], c_t[:3], atol=1e-3)
    assert c_t[-10:, :2].mean() > 1.0
    np.testing.assert_allclose(m_t[-10:, :2].mean(), c_t[-10:, :2].mean(), rtol=0.02)


# ------------------------------------------------------------------------------------------------------
# Pose <-> qpos: the JAX (one pose, float32) and the batched float64 NumPy conversions

def test_pose_qpos_conversions_jax_and_numpy_agree(tiny):
    """``pose_to_qpos`` / ``qpos_to_pose`` (JAX) against ``poses_to_qpos_np`` / ``qpos_to_poses_np`` on random
    poses, both ways, to float32 precision (atol 1e-5 on qpos, on quaternions up to sign)."""
    ch, m = tiny
    pm = replace(make_pose_map(ch, m), height_offset=0.05)
    rng = np.random.default_rng(3)
    for _ in range(5):
        root = rng.normal(size=3)
        rot = rng.normal(size=(pm.num_joints, 4))
        rot /= np.linalg.norm(rot, axis=-1, keepdims=True)
        q_np = poses_to_qpos_np(pm, root[None], rot[None])[0]
        q_jx = np.asarray(pose_to_qpos(pm, Pose(jnp.asarray(root, jnp.float32), jnp.asarray(rot, jnp.float32))))
        np.testing.assert_allclose(_same_sign(q_jx, q_np, pm), q_np, atol=1e-5)
        r_np, rot_np = qpos_to_poses_np(pm, q_np[None])
        back = qpos_to_pose(pm, jnp.asarray(q_np, jnp.float32))
        np.testing.assert_allclose(np.asarray(back.root_pos), r_np[0], atol=1e-5)
        dots = np.abs(np.sum(np.asarray(back.rotations) * rot_np[0], axis=-1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-5)
