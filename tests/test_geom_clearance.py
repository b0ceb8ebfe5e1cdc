"""sim.clearance.geom_clearance (per-geom lowest points, NumPy / C MuJoCo) against the whole-body
``clearance`` it refines, and the collider ids by name."""

from __future__ import annotations

import numpy as np
import pytest

from sim_helpers import tiny_skeleton

from pomp_jax.sim.character import build_character
from pomp_jax.sim.clearance import clearance, collider_geom_ids, geom_clearance
from pomp_jax.sim.scene import build_model


@pytest.fixture(scope="module")
def model_and_geoms():
    ch = build_character(tiny_skeleton())
    model = build_model(ch)
    return model, collider_geom_ids(model, ch.colliders)


def _poses(model, n: int = 6) -> np.ndarray:
    """qpos (n, nq): the default pose raised 1 m, its hinge / ball angles and root orientation perturbed."""
    rng = np.random.default_rng(0)
    q = np.repeat(np.asarray(model.qpos0, np.float64)[None], n, axis=0)
    q[:, 2] += 1.0
    q[:, 7:] += rng.normal(scale=0.3, size=q[:, 7:].shape)
    root = np.concatenate([np.ones((n, 1)), rng.normal(scale=0.2, size=(n, 3))], axis=1)
    q[:, 3:7] = root / np.linalg.norm(root, axis=1, keepdims=True)
    return q


def test_geom_clearance_min_over_geoms_is_the_whole_body_clearance(model_and_geoms):
    """On flat ground the lowest of the per-geom heights is ``clearance``'s lowest point (same kinematics, box
    corners vs the box's projected half extents; 1e-9 m)."""
    model, geoms = model_and_geoms
    assert (geoms >= 0).all() and len(set(geoms.tolist())) == len(geoms)
    q = _poses(model)
    per = geom_clearance(model, q, geoms)
    assert per.shape == (len(q), len(geoms))
    np.testing.assert_allclose(per.min(axis=1), clearance(model, q, geoms), atol=1e-9)
    # a geom's own height: the root lowered 0.1 m lowers every geom by 0.1 m
    low = q.copy()
    low[:, 2] -= 0.1
    np.testing.assert_allclose(geom_clearance(model, low, geoms) - per, -0.1, atol=1e-9)


def test_collider_geom_ids_absent_names_are_minus_one(model_and_geoms):
    model, _ = model_and_geoms
    assert collider_geom_ids(model, ["no_such_collider"]).tolist() == [-1]
