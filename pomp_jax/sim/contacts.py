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


def _contact_frame_forces(m: mjx.Model, d: mjx.Data):
    """(ncon, 3) contact-frame forces and the (ncon,) validity mask (numpy)."""
    c = d._impl.contact
    addr = np.asarray(c.efc_address)
    dim = np.asarray(c.dim)
    ncon = addr.shape[0]
    out = jnp.zeros((ncon, 3), d.qpos.dtype)
    efc = d._impl.efc_force
    pyramidal = int(m.opt.cone) == int(mujoco.mjtCone.mjCONE_PYRAMIDAL)
    for k in np.unique(dim):
        sel = np.where((dim == k) & (addr >= 0))[0]
        if sel.size == 0:
            continue
        if k == 1:
            f = efc[addr[sel]][:, None] * jnp.array([1.0, 0.0, 0.0])
        elif pyramidal:
            rows = efc[addr[sel, None] + np.arange(2 * (k - 1))[None]]          # (n, 2(k-1))
            normal = rows.sum(-1)
            mu = c.friction[sel, : k - 1]
            tang = (rows[:, 0::2] - rows[:, 1::2]) * mu
            f = jnp.concatenate([normal[:, None], tang], -1)[:, :3]
            if f.shape[1] < 3:
                f = jnp.pad(f, ((0, 0), (0, 3 - f.shape[1])))
        else:
            f = efc[addr[sel, None] + np.arange(min(k, 3))[None]]
            if f.shape[1] < 3:
                f = jnp.pad(f, ((0, 0), (0, 3 - f.shape[1])))
        out = out.at[sel].set(f)
    return out, addr >= 0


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


def c_geom_contact_forces(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The same quantity from C MuJoCo via ``mj_contactForce`` (ngeom, 3) N, world frame."""
    out = np.zeros((model.ngeom, 3))
    f6 = np.zeros(6)
    for i in range(data.ncon):
        con = data.contact[i]
        if con.efc_address < 0:
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        fw = f6[:3] @ con.frame.reshape(3, 3)
        out[con.geom2] += fw
        out[con.geom1] -= fw
    return out


def impulses_in_root_frame(impulses, root_yaw):
    """World impulses (..., C, 3) -> the root frame of heading ``root_yaw`` (..., radians about +Y; facing
    (sin, cos) in (x, z)): rotation about +Y by -root_yaw, as ``features.rotate_y``. numpy or JAX arrays."""
    xp = jnp if isinstance(impulses, jax.Array) or isinstance(root_yaw, jax.Array) else np
    yaw = xp.asarray(root_yaw)[..., None]
    c, s = xp.cos(yaw), xp.sin(yaw)
    x, y, z = impulses[..., 0], impulses[..., 1], impulses[..., 2]
    return xp.stack([c * x - s * z, y, s * x + c * z], axis=-1)
