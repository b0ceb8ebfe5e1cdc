"""The replay's opt-in foot refit (``SimulateConfig.fit_feet``, ``sim/foot_fit.py``) on synthetic walks: the
stance-foot colliders meet the floor, MuJoCo collides with the refitted boxes, and the config hash.
Synthetic data, no retargeting fit (retarget_steps=0): a few seconds."""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import asdict, replace

import mujoco
import numpy as np
import pytest

from pomp_jax.eval.smoke import smoke_dataset
from pomp_jax.motion.features import foot_joints
from pomp_jax.sim.character import foot_colliders
from pomp_jax.sim.clearance import collider_geom_ids, geom_clearance
from pomp_jax.sim.dataset_sim import choose_reference_clip
from pomp_jax.sim.replay import add_simulate_arguments
from pomp_jax.sim.replayer import ASSISTED_PD, VERSION, ClipReplayer, SimulateConfig, config_hash


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    ds = smoke_dataset(tmp_path_factory.mktemp("footfit"))
    ref = ds.clip(choose_reference_clip(ds), ["local_rotations"])["local_rotations"][0]
    return ds, ref


def _stance_heights(ds, ref, name: str, fit: bool):
    """(replay targets, {collider: (S,) lowest-corner height above the floor over its stance frames, m})."""
    rep = ClipReplayer(ds.skeleton(), ds.fps, ref, SimulateConfig(retarget_steps=0, fit_feet=fit))
    a = ds.clip(name, ["local_rotations", "local_translations", "contacts"])
    t = rep.targets(name, a["local_rotations"], a["local_translations"], a["contacts"])
    names = foot_colliders(t.ch)
    h = geom_clearance(t.model, t.target_qpos, collider_geom_ids(t.model, names))
    column = {ds.skeleton().names[j]: k for k, j in enumerate(foot_joints(ds.skeleton()))}
    out = {}
    for k, n in enumerate(names):
        body = t.ch.spec.colliders[t.ch.colliders.index(n)].body
        out[n] = h[a["contacts"][:, column[body]] > 0.5, k]
    return t, out


def test_refit_puts_stance_feet_on_the_floor(smoke):
    ds, ref = smoke
    name = next(n for n in ds.clip_names("train") if n.startswith("walk_"))
    _, before = _stance_heights(ds, ref, name, fit=False)
    t, after = _stance_heights(ds, ref, name, fit=True)
    assert set(t.foot_fit) == set(after) and len(after) == 2
    for n in after:
        # built feet: the synthetic walk's stance foot boxes hover (median 28-31 mm here); refitted: on the floor
        assert np.median(before[n]) > 0.010, (n, np.median(before[n]))
        assert abs(np.median(after[n])) < 0.002, (n, np.median(after[n]))
        assert np.mean(np.abs(after[n]) < 0.005) > 0.4          # and a good share of stance frames within 5 mm
        assert 0.0 < t.foot_fit[n]["tilt_deg"] <= 30.0 and abs(t.foot_fit[n]["shift_mm"]) <= 100.0


def test_refitted_boxes_are_what_mujoco_collides_with(smoke):
    """geom_sameframe: unless the refit clears it, MuJoCo ignores geom_pos / geom_quat edits (the box would stay
    where it was built while the clearance computed from geom_pos said otherwise)."""
    ds, ref = smoke
    name = next(n for n in ds.clip_names("train") if n.startswith("walk_"))
    t, _ = _stance_heights(ds, ref, name, fit=True)
    g = collider_geom_ids(t.model, foot_colliders(t.ch))
    assert np.all(t.model.geom_sameframe[g] == 0)
    d = mujoco.MjData(t.model)
    d.qpos[:] = t.target_qpos[0]
    d.qpos[2] -= 0.01                                          # push the pose 1 cm into the floor
    mujoco.mj_forward(t.model, d)
    low = geom_clearance(t.model, d.qpos[None], g)[0]          # (G,) from the refitted boxes
    assert np.any(low < 0)
    for k, gk in enumerate(g):
        dist = [d.contact[c].dist for c in range(d.ncon) if gk in (d.contact[c].geom1, d.contact[c].geom2)]
        if low[k] < 0:
            assert dist and min(dist) == pytest.approx(low[k], abs=1e-6)


def test_fit_feet_hash_and_command_line():
    cfg = ASSISTED_PD                                          # the PD replay as before the MPC default
    rec = {"version": VERSION, "fps": 60.0, **asdict(cfg)}
    del rec["fit_feet"], rec["controller"], rec["mpc"], rec["engine"]   # off / the PD / C: as before those options
    old = hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()[:16]
    assert config_hash(cfg, 60.0) == old                       # off: datasets replayed before keep their hash
    assert config_hash(replace(cfg, fit_feet=True), 60.0) != old   # on: a resumed run redoes every clip
    ap = argparse.ArgumentParser()
    add_simulate_arguments(ap)
    assert ap.parse_args(["ds"]).fit_feet and not ap.parse_args(["ds", "--no-fit-feet"]).fit_feet   # on by default
