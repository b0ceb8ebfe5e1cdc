"""The external wrench on the root (``sim.wrench``): what it counts on the C MuJoCo runner, and its summary.

The JAX / NumPy twin of the measure is pinned in ``tests/test_twins.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from sim_helpers import tiny_skeleton  # noqa: E402

from pomp_jax.sim.character import build_character, character_mass  # noqa: E402
from pomp_jax.sim.pd import GRAVITY, PDConfig, root_bounded_pd  # noqa: E402
from pomp_jax.sim.perturb import Pushes  # noqa: E402
from pomp_jax.sim.pose import Pose  # noqa: E402
from pomp_jax.sim.runner import CRunner  # noqa: E402
from pomp_jax.sim.scene import build_model, scene_xml  # noqa: E402
from pomp_jax.sim.step import SimConfig, sim_meta  # noqa: E402
from pomp_jax.sim.wrench import RootWrench, external_wrench_summary, wrench_summary  # noqa: E402

FRAMES, K = 20, 4


@pytest.fixture(scope="module")
def ch():
    return build_character(tiny_skeleton())


def _runner(ch, bound: float) -> CRunner:
    """One standing character, C MuJoCo, the default PD with a residual of ``bound`` body weights."""
    model = build_model(ch)
    pd = root_bounded_pd(PDConfig(), character_mass(model), ch.height, bound)
    meta, kp, kd = sim_meta(ch, model, SimConfig(fps=30.0, substeps=K, pd=pd))
    return CRunner(meta, kp, kd, 1)


def _stand(ch, runner: CRunner, pushes=None):
    """FRAMES frames holding the reference pose; the per-step wrench (FRAMES K,) per field, frame-major."""
    pose = Pose(np.asarray(ch.ref_root_pos)[None], np.tile([1.0, 0.0, 0.0, 0.0], (1, ch.num_joints, 1)))
    st = runner.reset(pose)
    ws = []
    for _ in range(FRAMES):
        st, out = runner.step(st, pose, pushes)
        assert not out.failed.any()
        ws.append(out.wrench)
    return type(ws[0])(*(np.concatenate([np.asarray(w[f]) for w in ws]).reshape(-1) for f in range(3)))


def test_the_built_free_joint_has_no_passive_force_but_one_would_count(ch):
    """The built model's free joint has no damping, stiffness or friction loss (the gains give the root dofs
    kd = 0, written into ``dof_damping``), no actuator, equality or tendon: its measure reads qfrc_applied and
    qfrc_passive only. A damped free joint is an external wrench, and it is counted: b |v| / (m g)."""
    model = build_model(ch)
    meta, kp, kd = sim_meta(ch, model, SimConfig())
    m = meta.mj_model
    assert np.all(m.dof_damping[0:6] == 0.0) and np.all(m.dof_frictionloss[0:6] == 0.0)
    assert m.jnt_stiffness[0] == 0.0 and m.nu == 0 and m.neq == 0 and m.ntendon == 0 and m.body_gravcomp.max() == 0
    assert np.all(kd[0:6] == 0.0) and np.all(m.dof_damping[6:] > 0)               # the joints' kd is there
    rw = meta.root_wrench
    assert rw == RootWrench(character_mass(m) * GRAVITY, False, False)
    m.dof_damping[0:6] = 100.0
    d = mujoco.MjData(m)
    d.qpos[2] += 1.0                                                              # in the air: no contact
    d.qvel[0:3] = [0.3, 0.0, 0.4]
    mujoco.mj_step(m, d)
    f, t = rw.ratios_np(m, d)
    assert np.all(d.qfrc_applied == 0.0)
    np.testing.assert_allclose(f, 100.0 * 0.5 / rw.weight, rtol=1e-9)
    assert t == 0.0


def test_standing_with_the_residual_reports_a_non_zero_wrench(ch):
    """Root bound 1: the residual holds the standing character, every step reports it, at most the bound."""
    runner = _runner(ch, 1.0)
    w = _stand(ch, runner)
    assert w.force.shape == (FRAMES * K,) and not w.pushed.any()
    assert w.force.mean() > 0.0 and w.torque.max() > 0.0
    assert w.force.max() <= 1.0 + 1e-9 and w.torque.max() <= ch.height + 1e-9     # bound m g, m g h
    s = wrench_summary(w)
    assert s["steps"] == FRAMES * K and s["push"]["steps"] == 0 and s["outside_push"]["share_above"] > 0.0


def test_bound_zero_without_a_push_reports_exactly_zero(ch):
    runner = _runner(ch, 0.0)
    w = _stand(ch, runner)
    assert np.all(w.force == 0.0) and np.all(w.torque == 0.0) and not w.pushed.any()
    o = wrench_summary(w)["outside_push"]
    assert o["force_mean"] == 0.0 and o["torque_p95"] == 0.0 and o["share_above"] == 0.0


def test_a_push_is_counted_in_the_push_bucket_not_as_assist(ch):
    """A 300 N push on the hips over frames 5-7: its steps (3 frames x K) are flagged and summarised apart; the
    push itself (xfrc_applied of the user) is no assist, so at bound 0 every ratio stays exactly 0. With the
    residual on, the outside-push statistics are those of the other steps only."""
    hips = int(mujoco.mj_name2id(build_model(ch), mujoco.mjtObj.mjOBJ_BODY, "Hips"))
    pushes = Pushes(np.array([[hips]]), np.array([[5]]), np.array([[8]]), np.array([[[300.0, 0.0, 0.0]]]),
                    np.zeros((1, 1, 3)))
    w = _stand(ch, _runner(ch, 0.0), pushes)
    frames = np.repeat(np.arange(FRAMES), K)
    np.testing.assert_array_equal(w.pushed, (frames >= 5) & (frames < 8))
    assert np.all(w.force == 0.0) and np.all(w.torque == 0.0)
    s = wrench_summary(w)
    assert s["push"]["steps"] == 3 * K and s["outside_push"]["steps"] == (FRAMES - 3) * K
    w1 = _stand(ch, _runner(ch, 1.0), pushes)
    s1 = wrench_summary(w1)
    assert s1["push"]["steps"] == 3 * K
    np.testing.assert_allclose(s1["outside_push"]["force_mean"], w1.force[~w1.pushed].mean(), rtol=1e-12)
    np.testing.assert_allclose(s1["push"]["force_mean"], w1.force[w1.pushed].mean(), rtol=1e-12)
    assert s1["push"]["force_mean"] != s1["outside_push"]["force_mean"]


def test_a_weld_to_the_world_is_an_external_wrench(ch):
    """An equality constraint holding the root is assist: with no contact (the character in the air) the
    measure equals |qfrc_applied + qfrc_constraint| on the root's dofs, and the weld holds the body up."""
    xml = scene_xml(ch).replace("</worldbody>", '</worldbody>\n  <equality><weld body1="Hips"/></equality>')
    m = mujoco.MjModel.from_xml_string(xml)
    rw = RootWrench.of(m)
    assert rw.constraints and not rw.actuators
    d = mujoco.MjData(m)
    d.qpos[2] += 1.0
    mujoco.mj_forward(m, d)
    for _ in range(10):
        mujoco.mj_step(m, d)
    assert d.ncon == 0
    f, t = rw.ratios_np(m, d)
    g = d.qfrc_applied[0:6] + d.qfrc_constraint[0:6]
    np.testing.assert_allclose([f, t], [np.linalg.norm(g[0:3]) / rw.weight, np.linalg.norm(g[3:6]) / rw.weight],
                               rtol=1e-9, atol=1e-12)
    assert f > 0.9                                                  # it carries (about) the body's weight


def test_summary_statistics():
    """Means, 95th percentiles and the share above 5 % per bucket; an empty bucket has None statistics; a
    non-finite step counts as above the threshold and is left out of the means."""
    f = np.array([0.0, 0.1, 0.02, np.nan, 0.04, 0.3])
    t = np.array([0.0, 0.0, 0.06, 0.0, 0.01, 0.0])
    p = np.array([False, False, False, False, False, True])
    s = external_wrench_summary(f, t, p)
    o = s["outside_push"]
    assert s["steps"] == 6 and s["threshold"] == 0.05 and o["steps"] == 5 and o["nonfinite_steps"] == 1
    np.testing.assert_allclose(o["force_mean"], np.mean([0.0, 0.1, 0.02, 0.04]))
    np.testing.assert_allclose(o["force_p95"], np.percentile([0.0, 0.1, 0.02, 0.04], 95))
    assert o["share_above"] == 3 / 5                                 # 0.1, the torque 0.06, the NaN
    assert s["push"] == {"steps": 1, "force_mean": 0.3, "force_p95": 0.3, "torque_mean": 0.0, "torque_p95": 0.0,
                         "share_above": 1.0, "nonfinite_steps": 0}
    e = external_wrench_summary(f[:2], t[:2], np.zeros(2, bool))["push"]
    assert e["steps"] == 0 and e["force_mean"] is None and e["share_above"] is None
    with pytest.raises(ValueError):
        external_wrench_summary(f, t[:3], p)


def test_results_tables_print_the_wrench_when_a_row_has_it():
    """experiments/make_results.py: a row JSON with ``external_wrench`` gets the columns (None: "none", a row
    without a simulator); rows without the key print as before."""
    exp = Path(__file__).resolve().parents[1] / "experiments"
    if str(exp) not in sys.path:
        sys.path.insert(0, str(exp))
    import make_results as mr

    ew = external_wrench_summary(np.array([0.5, 0.0, 0.01]), np.array([0.0, 0.0, 0.2]), np.array([False, False, True]))
    cells = mr.wrench_cells(ew)
    assert cells["ext. F/mg"] == "0.250" and cells["ext. > 5 % (steps)"] == "50.0 %"
    assert cells["ext. > 5 % in push"] == "100.0 %" and set(mr.wrench_cells(None).values()) == {"none"}
    table = "\n".join(mr.wrench_table({"pomp": {"external_wrench": ew}, "pfnn": {"external_wrench": None},
                                       "mocap": {"fmd": 1.0}}))
    assert "| pomp | 0.250 |" in table and "| pfnn | none |" in table and "mocap" not in table
    assert mr.wrench_table({"pomp": {"fmd": 1.0}}) == []
    run = {"split": "val", "command": "x", "summary": [
        {"content": "walk", "bound": 1.0, "clips": 1, "frames": 10, "clip_success": 1.0, "mpjpe_mm": 20.0,
         "frame_success": 1.0, "external_wrench": ew}]}
    text = "\n".join(mr.table3_section([run]))
    assert "ext. F/mg" in text and "0.250" in text and mr.WRENCH_NOTE in text
    run["summary"][0].pop("external_wrench")
    assert "ext. F/mg" not in "\n".join(mr.table3_section([run]))
