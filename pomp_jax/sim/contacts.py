"""Per-geom contact forces from MJX data. The ONLY module that touches MJX's private contact API.

MJX keeps a fixed-size contact array ``d._impl.contact`` (static ``efc_address`` and ``dim``) and the
constraint forces ``d._impl.efc_force``. We decode the pyramidal-cone rows into a contact-frame force
(normal, tangent1, tangent2), rotate it to the world with the contact frame, and accumulate +f on geom2
and -f on geom1 (MuJoCo's frame normal points from geom1 to geom2; the force is what geom1 exerts on
geom2). Tested against C MuJoCo's ``mj_contactForce`` in tests/test_sim_contacts.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx


def _frame_forces(xp, efc, addr: np.ndarray, dim: np.ndarray, friction, pyramidal: bool):
    """Contact-frame forces (n, 3) (normal, tangent 1, tangent 2) N of n contacts from the constraint forces
    ``efc`` (nefc,) at rows ``addr`` (n,) of ``dim`` (n,) rows each (pyramidal: 2 (dim - 1) edges, normal = their
    sum, tangent j = (edge 2j - edge 2j+1) mu_j, as MuJoCo's ``mju_decodePyramid``; elliptic: the first rows as
    they are), ``friction`` (n, 5); a contact without rows (addr < 0) gets 0. ``xp``: numpy or jax.numpy (the
    C MuJoCo and MJX forms of one computation)."""
    n = addr.shape[0]
    dims = (int(dim[0]),) if n and (dim == dim[0]).all() else np.unique(dim)
    out = None
    for k in dims:
        sel = np.where((dim == k) & (addr >= 0))[0]
        if sel.size == 0:
            continue
        if k == 1:
            f = efc[addr[sel]][:, None] * xp.asarray([1.0, 0.0, 0.0], efc.dtype)
        elif pyramidal:
            rows = efc[addr[sel, None] + np.arange(2 * (k - 1))[None]]          # (n, 2(k-1))
            tang = (rows[:, 0::2] - rows[:, 1::2]) * friction[sel, : k - 1]
            f = xp.concatenate([rows.sum(-1)[:, None], tang], -1)[:, :3]
        else:
            f = efc[addr[sel, None] + np.arange(min(k, 3))[None]]
        if f.shape[1] < 3:
            f = xp.pad(f, ((0, 0), (0, 3 - f.shape[1])))
        if sel.size == n:
            return f
        if out is None:
            out = xp.zeros((n, 3), efc.dtype)
        out = out.at[sel].set(f) if xp is jnp else _set_rows(out, sel, f)
    return xp.zeros((n, 3), efc.dtype) if out is None else out


def _set_rows(out: np.ndarray, sel: np.ndarray, f: np.ndarray) -> np.ndarray:
    out[sel] = f
    return out


def _contact_frame_forces(m: mjx.Model, d: mjx.Data):
    """(ncon, 3) contact-frame forces and the (ncon,) validity mask (numpy)."""
    c = d._impl.contact
    addr, dim = np.asarray(c.efc_address), np.asarray(c.dim)
    pyramidal = int(m.opt.cone) == int(mujoco.mjtCone.mjCONE_PYRAMIDAL)
    return _frame_forces(jnp, d._impl.efc_force, addr, dim, c.friction, pyramidal), addr >= 0


def geom_contact_forces(m: mjx.Model, d: mjx.Data) -> jax.Array:
    """World-frame (MuJoCo Z-up) contact force on every geom, (ngeom, 3) N, summed over its contacts."""
    ngeom = m.ngeom
    c = d._impl.contact
    if np.asarray(c.efc_address).shape[0] == 0:
        return jnp.zeros((ngeom, 3), d.qpos.dtype)
    fl, valid = _contact_frame_forces(m, d)
    frame = jnp.reshape(c.frame, (-1, 3, 3))
    fw = jnp.einsum("ci,cij->cj", fl, frame) * jnp.asarray(valid, fl.dtype)[:, None]
    g = jnp.reshape(c.geom, (-1, 2))
    out = jnp.zeros((ngeom, 3), fl.dtype)
    return out.at[g[:, 1]].add(fw).at[g[:, 0]].add(-fw)


def c_geom_contact_forces_batch(model: mujoco.MjModel, datas) -> np.ndarray:
    """World-frame contact force on every geom of each of b C MuJoCo engines of one model, (b, ngeom, 3) N:
    the contacts of all engines decoded in one ``_frame_forces`` (what ``mj_contactForce`` does one contact at
    a time; tests/test_sim_step.py checks them equal)."""
    out = np.zeros((len(datas), model.ngeom, 3))
    touching = [(j, d) for j, d in enumerate(datas) if d.ncon]
    if not touching:
        return out
    cons = [d.contact for _, d in touching]
    efcs = [d.efc_force for _, d in touching]
    offsets = np.cumsum([0] + [e.shape[0] for e in efcs[:-1]])
    counts = [c.efc_address.shape[0] for c in cons]
    addr = np.concatenate([c.efc_address for c in cons])
    valid = addr >= 0
    addr = np.where(valid, addr + np.repeat(offsets, counts), -1)
    pyramidal = int(model.opt.cone) == int(mujoco.mjtCone.mjCONE_PYRAMIDAL)
    fl = _frame_forces(np, np.concatenate(efcs), addr, np.concatenate([c.dim for c in cons]),
                       np.concatenate([c.friction for c in cons]), pyramidal)
    fw = np.einsum("ci,cij->cj", fl, np.concatenate([c.frame for c in cons]).reshape(-1, 3, 3))
    geom = np.concatenate([c.geom for c in cons]) + (np.repeat([j for j, _ in touching], counts)
                                                     * model.ngeom)[:, None]
    flat = out.reshape(-1, 3)
    np.add.at(flat, geom[:, 1], fw)
    np.add.at(flat, geom[:, 0], -fw)
    return out


def c_geom_contact_forces(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The same quantity from one C MuJoCo engine (ngeom, 3) N, world frame (``c_geom_contact_forces_batch``)."""
    return c_geom_contact_forces_batch(model, [data])[0]


def impulses_in_root_frame(impulses, root_yaw):
    """World impulses (..., C, 3) -> the root frame of heading ``root_yaw`` (..., radians about +Y; facing
    (sin, cos) in (x, z)): rotation about +Y by -root_yaw, as ``features.rotate_y``. numpy or JAX arrays."""
    xp = jnp if isinstance(impulses, jax.Array) or isinstance(root_yaw, jax.Array) else np
    yaw = xp.asarray(root_yaw)[..., None]
    c, s = xp.cos(yaw), xp.sin(yaw)
    x, y, z = impulses[..., 0], impulses[..., 1], impulses[..., 2]
    return xp.stack([c * x - s * z, y, s * x + c * z], axis=-1)
