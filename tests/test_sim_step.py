"""MJX stepping on a tiny character: batch + perturbations + faults, C MuJoCo agreement, contact forces
against mj_contactForce, and the stop-gradient boundary. One compiled model shared by the module."""

from __future__ import annotations

import copy

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

sys.path.insert(0, str(Path(__file__).parent))
from sim_helpers import tiny_skeleton  # noqa: E402


def qangle(q):
    return jnp.linalg.norm(quat_to_axis_angle(q), axis=-1)


from pomp_jax import nn  # noqa: E402
from pomp_jax.sim.character import build_character  # noqa: E402
from pomp_jax.sim.cmujoco import CSim  # noqa: E402
from pomp_jax.sim.contacts import (  # noqa: E402
    c_geom_contact_forces, c_geom_contact_forces_batch, geom_contact_forces)
from pomp_jax.sim.faults import guarded_step  # noqa: E402
from dataclasses import replace  # noqa: E402

from pomp_jax.sim.pd import LEGACY_PD  # noqa: E402
from pomp_jax.sim.perturb import Pull, Pushes  # noqa: E402
from pomp_jax.sim.pose import Pose  # noqa: E402
from pomp_jax.motion.rotations import quat_conj as qconj, quat_mul as qmul, quat_to_axis_angle  # noqa: E402
from pomp_jax.sim.step import SimConfig, make_sim, sim_init, sim_step  # noqa: E402

FRAMES = 100
B = 3
G = 9.81


@pytest.fixture(scope="module")
def setup():
    ch = build_character(tiny_skeleton())
    # torque-only root residual keeps the legless-arm character upright; its weight is carried by the ground
    sim = make_sim(ch, config=SimConfig(fps=30.0, substeps=8, pd=replace(LEGACY_PD, root_torque_limit=1000.0)))
    J = ch.num_joints
    pose = Pose(jnp.asarray(ch.ref_root_pos, jnp.float32), jnp.tile(jnp.array([1.0, 0, 0, 0]), (J, 1)))
    hips, head = sim.body_id("Hips"), sim.body_id("Head")
    pushes = Pushes(body=jnp.array([[hips], [hips], [hips]], jnp.int32),
                    start=jnp.array([[10], [10], [10]], jnp.int32), stop=jnp.array([[11], [11], [11]], jnp.int32),
                    force=jnp.array([[[0, 0, 0.0]], [[40.0 * 30.0, 0, 0]], [[0, 0, 0.0]]]),  # 40 N s on char 1
                    torque=jnp.zeros((B, 1, 3)))
    pull = Pull(body=jnp.full((B, 1), head, jnp.int32), target=jnp.tile(jnp.array([[0.0, 1.6, 3.0]]), (B, 1, 1)),
                stiffness=jnp.full((B, 1), 300.0), max_force=jnp.full((B, 1), 120.0),
                active=jnp.array([[False], [False], [True]]))
    targets = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + a.shape), pose)
    state0 = jax.vmap(lambda p: sim_init(sim, p))(targets)
    step = jax.jit(jax.vmap(guarded_step, in_axes=(None, 0, 0, 0, 0)))
    st, traj, imps, flags, states = state0, [], [], [], []
    for _ in range(FRAMES):
        st, p, imp, flag, _ = step(sim, st, targets, pushes, pull)
        traj.append(p)
        imps.append(imp)
        flags.append(flag)
        states.append(st)
    traj = jax.tree_util.tree_map(lambda *a: np.stack(a), *traj)
    return dict(ch=ch, sim=sim, pose=pose, targets=targets, pushes=pushes, pull=pull, step=step, traj=traj,
                imps=np.stack(imps), flags=np.stack(flags), states=states)


def test_batch_standing_push_and_pull(setup):
    traj, imps, flags = setup["traj"], setup["imps"], setup["flags"]
    assert traj.root_pos.shape == (FRAMES, B, 3) and traj.rotations.shape == (FRAMES, B, 11, 4)
    assert imps.shape == (FRAMES, B, len(setup["ch"].colliders), 3)
    assert not flags.any()
    start = np.asarray(setup["pose"].root_pos)
    # the unperturbed character stands (the PD-held knees give a little under its weight)
    assert np.abs(traj.root_pos[-1, 0, [0, 2]] - start[[0, 2]]).max() < 0.03
    assert 0.0 < start[1] - traj.root_pos[-1, 0, 1] < 0.10
    # the pushed one moved along +x (canonical) after the push; the pulled one moved toward +z
    assert traj.root_pos[40, 1, 0] - traj.root_pos[40, 0, 0] > 0.1
    assert np.abs(traj.root_pos[9, 1] - traj.root_pos[9, 0]).max() < 1e-4     # identical before the push
    assert traj.root_pos[-1, 2, 2] - traj.root_pos[-1, 0, 2] > 0.05
    # the push counts as a contact impulse on the pushed body's collider (world axes): 40 N s along +x
    root_c = setup["ch"].colliders.index("root")
    np.testing.assert_allclose(imps[10, 1, root_c, 0] - imps[10, 0, root_c, 0], 40.0, rtol=0.02)


def test_contact_impulses_carry_the_weight(setup):
    imps = setup["imps"][30:, 0]                    # (frames, colliders, 3), root frame ~ world (upright)
    mass = float(setup["sim"].meta.mj_model.body_subtreemass[1])
    mean_up = imps[..., 1].sum(-1).mean()
    assert abs(mean_up - mass * G / 30.0) < 0.05 * mass * G / 30.0
    names = setup["ch"].colliders
    feet = [names.index("leftfoot"), names.index("rightfoot")]
    others = [i for i in range(len(names)) if i not in feet]
    assert np.abs(imps[:, others]).max() < 1e-3 and imps[:, feet, 1].min() > 0


def test_mjx_matches_c_mujoco_over_100_frames(setup):
    """MJX (float32, JAX PD) vs C MuJoCo (float64, numpy PD), same MJCF and PD law: root within 2.5 cm and
    joints within 0.05 rad over 100 frames (the character sags ~6 cm under the legacy gains; float32 vs
    float64 PD makes the two sags differ by ~1.8 cm at the end)."""
    c = CSim.of(setup["sim"])
    c.reset(setup["pose"])
    root, rot = [], []
    for _ in range(FRAMES):
        p, _ = c.step(setup["pose"])
        root.append(p.root_pos)
        rot.append(p.rotations)
    root, rot = np.stack(root), np.stack(rot)
    mj_root, mj_rot = setup["traj"].root_pos[:, 0], setup["traj"].rotations[:, 0]
    assert np.abs(mj_root - root).max() < 0.025
    ang = np.asarray(qangle(qmul(qconj(jnp.asarray(rot)), jnp.asarray(mj_rot))))
    assert ang.max() < 0.05


def _mj_contact_force_reference(m, d):
    """Per-geom world forces (ngeom, 3) one contact at a time through ``mujoco.mj_contactForce``."""
    out, f6 = np.zeros((m.ngeom, 3)), np.zeros(6)
    for i in range(d.ncon):
        con = d.contact[i]
        if con.efc_address >= 0:
            mujoco.mj_contactForce(m, d, i, f6)
            fw = f6[:3] @ con.frame.reshape(3, 3)
            out[con.geom2] += fw
            out[con.geom1] -= fw
    return out


def test_c_contact_forces_match_mj_contactForce_in_both_cones(setup):
    """The vectorised C MuJoCo decode equals ``mj_contactForce`` contact by contact, pyramidal and elliptic
    cones, with the character sliding on the floor (friction rows non-zero)."""
    sim, pose = setup["sim"], setup["pose"]
    for cone in (mujoco.mjtCone.mjCONE_PYRAMIDAL, mujoco.mjtCone.mjCONE_ELLIPTIC):
        m = copy.deepcopy(sim.meta.mj_model)
        m.opt.cone = cone
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(sim_init(sim, pose._replace(root_pos=pose.root_pos - jnp.array([0.0, 0.006, 0.0])),
                                        jnp.zeros(sim.meta.pose_map.nv)).data.qpos)
        d.qvel[0] = 0.3
        for _ in range(3):
            mujoco.mj_step(m, d)
        assert d.ncon > 0
        ref = _mj_contact_force_reference(m, d)
        assert np.abs(ref[:, :2]).max() > 1.0                       # friction acts
        np.testing.assert_allclose(c_geom_contact_forces(m, d), ref, rtol=1e-9, atol=1e-9)


def test_batched_c_contact_forces_equal_each_engine(setup):
    """``c_geom_contact_forces_batch`` over engines in different states (one in the air, no contact) equals
    each engine's own forces bitwise, and the reference to 1e-9."""
    sim, pose = setup["sim"], setup["pose"]
    m = sim.meta.mj_model
    datas = []
    for drop, vx in ((0.006, 0.3), (-0.5, 0.0), (0.004, -0.2)):
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(sim_init(sim, pose._replace(root_pos=pose.root_pos - jnp.array([0.0, drop, 0.0])),
                                        jnp.zeros(sim.meta.pose_map.nv)).data.qpos)
        d.qvel[0] = vx
        mujoco.mj_step(m, d)
        datas.append(d)
    assert [d.ncon > 0 for d in datas] == [True, False, True]
    batch = c_geom_contact_forces_batch(m, datas)
    for d, f in zip(datas, batch):
        np.testing.assert_array_equal(f, c_geom_contact_forces(m, d))
        np.testing.assert_allclose(f, _mj_contact_force_reference(m, d), rtol=1e-9, atol=1e-9)


def test_contact_forces_match_mj_contactForce(setup):
    """Same state in MJX and C MuJoCo (feet pressed 5 mm into the ground, sliding at 0.3 m/s so friction
    acts): per-geom world contact forces agree."""
    sim, pose = setup["sim"], setup["pose"]
    qvel = jnp.zeros(sim.meta.pose_map.nv).at[0].set(0.3)
    st = sim_init(sim, pose._replace(root_pos=pose.root_pos - jnp.array([0.0, 0.006, 0.0])), qvel)
    d = jax.jit(mjx.forward)(sim.model, st.data)
    ours = np.asarray(jax.jit(geom_contact_forces)(sim.model, d))
    m = sim.meta.mj_model
    cd = mujoco.MjData(m)
    cd.qpos[:], cd.qvel[:] = np.asarray(st.data.qpos), np.asarray(st.data.qvel)
    mujoco.mj_forward(m, cd)
    ref = _mj_contact_force_reference(m, cd)
    weight = float(m.body_subtreemass[1]) * G
    np.testing.assert_allclose(c_geom_contact_forces(m, cd), ref, rtol=1e-9, atol=1e-9 * weight)
    assert ref[1:, 2].sum() > 0.5 * weight                # the ground pushes up on the character
    assert ref[1:, 0].sum() < -0.1 * weight               # friction opposes the sliding (+x MuJoCo)
    np.testing.assert_allclose(ours, ref, atol=0.01 * weight)
    np.testing.assert_allclose(ours[1:].sum(0), -ours[0], atol=1e-3 * weight)   # action = reaction


def test_faults_reset_only_the_bad_character(setup):
    step, sim = setup["step"], setup["sim"]
    st = setup["states"][50]
    args = (setup["targets"], setup["pushes"], setup["pull"])
    clean, cpose, _, cflag, cw = step(sim, st, *args)
    bad_qvel = st.data.qvel.at[1, 3].set(jnp.nan)
    broken = st._replace(data=st.data.replace(qvel=bad_qvel))
    out, pose, imp, flag, w = step(sim, broken, *args)
    assert flag.tolist() == [False, True, False] and not cflag.any()
    for b in (0, 2):
        np.testing.assert_array_equal(np.asarray(out.data.qpos[b]), np.asarray(clean.data.qpos[b]))
    assert np.isfinite(np.asarray(out.data.qpos[1])).all()
    np.testing.assert_array_equal(np.asarray(out.data.qpos[1]), np.asarray(st.data.qpos[1]))
    assert float(jnp.abs(imp[1]).max()) == 0.0
    for b in (0, 2):                                     # the others' external wrench is untouched too
        np.testing.assert_array_equal(np.asarray(w.torque[b]), np.asarray(cw.torque[b]))
    # and the character keeps simulating afterwards
    out2, _, _, flag2, _ = step(sim, out, *args)
    assert not bool(flag2[1]) and np.isfinite(np.asarray(out2.data.qvel[1])).all()


def test_gradient_is_zero_through_the_simulator(setup):
    sim, pose = setup["sim"], setup["pose"]
    st = sim_init(sim, pose)
    J = setup["ch"].num_joints
    params = nn.mlp_init(jax.random.PRNGKey(0), [4, 8, J * 3])
    x = jnp.ones((4,))

    def net_loss(p):
        out = nn.mlp(p, x)
        return jnp.sum(out ** 2), out

    def loss(p):
        l_net, out = net_loss(p)
        rot = pose.rotations + 0.05 * jnp.concatenate([jnp.zeros((J, 1)), out.reshape(J, 3)], -1)
        _, sp, imp, _ = sim_step(sim, st, Pose(pose.root_pos, rot / jnp.linalg.norm(rot, axis=-1, keepdims=True)))
        return l_net + jnp.sum(sp.rotations) + jnp.sum(sp.root_pos) + jnp.sum(imp)

    g = jax.jit(jax.grad(loss))(params)
    g_net = jax.grad(lambda p: net_loss(p)[0])(params)
    for a, b in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(g_net)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-7)
    assert max(float(jnp.abs(a).max()) for a in jax.tree_util.tree_leaves(g)) > 0
