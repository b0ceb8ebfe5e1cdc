"""Rotation utilities over arbitrary leading batch dimensions.

Conventions (shared with ``pomp_jax.motion.types``):

- quaternions are ``(w, x, y, z)``, scalar first, and represent the rotation ``v -> q v q*``;
- rotation matrices act on column vectors: ``v' = R @ v``; ``quat_to_matrix(q) @ v == quat_rotate(q, v)``;
- Euler angles follow the BVH convention: ``angles[..., i]`` is the angle (radians) about axis ``order[i]``
  and the rotation is ``R = R_{order[0]}(a0) @ R_{order[1]}(a1) @ R_{order[2]}(a2)`` (intrinsic rotations,
  channels applied in the listed order). This equals scipy's ``Rotation.from_euler(order.upper(), angles)``
  with an UPPERCASE order. Here the letter case of ``order`` is ignored: ``"zxy"`` means the same as ``"ZXY"``
  (unlike scipy, where lowercase means extrinsic);
- the 6D representation (Zhou et al. 2019) is the first two COLUMNS of the matrix, ``[R[:, 0], R[:, 1]]``
  concatenated to ``(..., 6)``; ``sixd_to_matrix`` orthonormalises it back with Gram-Schmidt;
- Y is up and +Z is forward, so ``quat_yaw`` is the heading about +Y of the rotated +Z axis.

Array namespace: every function computes with ``jax.numpy`` when any input is a JAX array (including tracers
under ``jit``/``vmap``/``grad``) and with plain ``numpy`` otherwise, so host-side data preparation keeps
float64 precision (JAX defaults to float32) and does not pay dispatch costs. NumPy in -> NumPy out,
JAX in -> JAX out. All functions are jittable and vmappable.

Numerical safety: no NaN in values at the identity, at 180 degrees or for zero-length inputs, and finite
gradients at the identity for the functions used in training (normalise, mul, rotate, to/from matrix,
6D, axis-angle, slerp, yaw).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "quat_normalize", "quat_mul", "quat_conj", "quat_inv", "quat_rotate", "quat_to_matrix", "matrix_to_quat",
    "euler_to_quat", "quat_to_euler", "axis_angle_to_quat", "quat_to_axis_angle", "matrix_to_sixd",
    "sixd_to_matrix", "quat_to_sixd", "sixd_to_quat", "quat_slerp", "quat_continuity", "quat_yaw",
    "yaw_to_quat", "quat_identity", "euler_to_matrix", "matrix_to_euler", "TAIT_BRYAN_ORDERS", "TWO_PI",
    "array_namespace",
]

TAIT_BRYAN_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
TWO_PI = 2.0 * math.pi
_AXIS = {"X": 0, "Y": 1, "Z": 2}


def array_namespace(*arrays: Any):
    """jax.numpy if any argument is a JAX array (or tracer), else numpy."""
    for a in arrays:
        if isinstance(a, jax.Array):
            return jnp
    return np


def _asfloat(xp, a):
    a = xp.asarray(a)
    if not xp.issubdtype(a.dtype, xp.floating):
        a = a.astype(xp.float64 if xp is np else jnp.result_type(float))
    return a


def _eps(x) -> float:
    return float(np.finfo(np.dtype(x.dtype)).eps)


def _safe_norm(xp, v, axis=-1, keepdims=True):
    """Euclidean norm whose gradient is finite (zero) at v == 0."""
    n2 = xp.sum(v * v, axis=axis, keepdims=keepdims)
    tiny = xp.finfo(n2.dtype).tiny
    pos = n2 > tiny
    return xp.where(pos, xp.sqrt(xp.where(pos, n2, 1.0)), 0.0)


def _normalize_vec(xp, v, axis=-1):
    n = _safe_norm(xp, v, axis=axis)
    return v / xp.where(n > 0, n, 1.0)


# ----------------------------------------------------------------------------------------------------------
# Quaternion algebra


def quat_identity(shape: tuple[int, ...] = (), dtype=np.float64, *, xp=np):
    """Identity quaternions of shape ``shape + (4,)`` (numpy unless ``xp=jnp``)."""
    q = xp.zeros(tuple(shape) + (4,), dtype=dtype)
    if xp is np:
        q[..., 0] = 1.0
        return q
    return q.at[..., 0].set(1.0)


def quat_normalize(q):
    """Unit quaternion ``q / |q|``; a zero quaternion maps to the identity (no NaN, finite gradient)."""
    xp = array_namespace(q)
    q = _asfloat(xp, q)
    n = _safe_norm(xp, q)
    ok = n > 0
    ident = xp.asarray([1.0, 0.0, 0.0, 0.0], dtype=q.dtype)
    return xp.where(ok, q / xp.where(ok, n, 1.0), ident)


def quat_mul(a, b):
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``); broadcasts leading dims."""
    xp = array_namespace(a, b)
    a, b = _asfloat(xp, a), _asfloat(xp, b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conj(q):
    """Conjugate ``(w, -x, -y, -z)``."""
    xp = array_namespace(q)
    q = _asfloat(xp, q)
    return q * xp.asarray([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_inv(q):
    """Inverse ``conj(q) / |q|^2`` (equals the conjugate for unit quaternions); zero maps to zero."""
    xp = array_namespace(q)
    q = _asfloat(xp, q)
    n2 = xp.sum(q * q, axis=-1, keepdims=True)
    return quat_conj(q) / xp.where(n2 > 0, n2, 1.0)


def quat_rotate(q, v):
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4); broadcasts leading dims."""
    xp = array_namespace(q, v)
    q, v = _asfloat(xp, q), _asfloat(xp, v)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * xp.cross(u, v)
    return v + w * t + xp.cross(u, t)


def quat_to_matrix(q):
    """(..., 4) -> (..., 3, 3). Non-unit quaternions are normalised implicitly (zero -> identity)."""
    xp = array_namespace(q)
    q = _asfloat(xp, q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    n2 = w * w + x * x + y * y + z * z
    s = 2.0 / xp.where(n2 > 0, n2, 1.0)
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * w * x, s * w * y, s * w * z
    rows = [
        xp.stack([1.0 - (yy + zz), xy - wz, xz + wy], axis=-1),
        xp.stack([xy + wz, 1.0 - (xx + zz), yz - wx], axis=-1),
        xp.stack([xz - wy, yz + wx, 1.0 - (xx + yy)], axis=-1),
    ]
    return xp.stack(rows, axis=-2)


def matrix_to_quat(m):
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with ``w >= 0``.

    Shepperd's method, branch-free: the four candidate formulas are evaluated and the one with the largest
    pivot (|pivot| >= 1/2 always) is selected, so there is no division by a small number at any rotation,
    including 180 degrees, and gradients are finite everywhere including the identity.
    """
    xp = array_namespace(m)
    m = _asfloat(xp, m)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    t = xp.stack([
        1.0 + m00 + m11 + m22,
        1.0 + m00 - m11 - m22,
        1.0 - m00 + m11 - m22,
        1.0 - m00 - m11 + m22,
    ], axis=-1)                                     # 4 q_i^2 for each component i (w, x, y, z)
    # The selected pivot has t >= 1; clamping the others keeps their (discarded) branches finite.
    r = xp.sqrt(xp.maximum(t, 0.1))                 # 2 |q_i|
    d21, d02, d10 = m21 - m12, m02 - m20, m10 - m01
    s01, s02, s12 = m01 + m10, m02 + m20, m12 + m21
    cand = xp.stack([
        xp.stack([r[..., 0] * r[..., 0], d21, d02, d10], axis=-1),
        xp.stack([d21, r[..., 1] * r[..., 1], s01, s02], axis=-1),
        xp.stack([d02, s01, r[..., 2] * r[..., 2], s12], axis=-1),
        xp.stack([d10, s02, s12, r[..., 3] * r[..., 3]], axis=-1),
    ], axis=-2) / (2.0 * r[..., :, None])           # (..., 4 candidates, 4 components)
    best = xp.argmax(t, axis=-1)
    onehot = (best[..., None] == xp.arange(4)).astype(m.dtype)
    q = xp.sum(cand * onehot[..., :, None], axis=-2)
    q = xp.where(q[..., :1] < 0, -q, q)
    return quat_normalize(q)


# ----------------------------------------------------------------------------------------------------------
# Euler angles (BVH convention)


def _check_order(order: str) -> str:
    if not isinstance(order, str) or order.upper() not in TAIT_BRYAN_ORDERS:
        raise ValueError(f"Euler order {order!r}: expected one of {', '.join(TAIT_BRYAN_ORDERS)} "
                         "(case-insensitive)")
    return order.upper()


def _axis_quat(xp, axis: int, angle):
    h = 0.5 * angle
    c, s = xp.cos(h), xp.sin(h)
    z = xp.zeros_like(angle)
    comps = [c, z, z, z]
    comps[1 + axis] = s
    return xp.stack(comps, axis=-1)


def _axis_matrix(xp, axis: int, angle):
    c, s = xp.cos(angle), xp.sin(angle)
    o, z = xp.ones_like(angle), xp.zeros_like(angle)
    p, r = (axis + 1) % 3, (axis + 2) % 3
    ent = [[z, z, z], [z, z, z], [z, z, z]]
    ent[axis][axis] = o
    ent[p][p], ent[p][r] = c, -s
    ent[r][p], ent[r][r] = s, c
    return xp.stack([xp.stack(row, axis=-1) for row in ent], axis=-2)


def euler_to_quat(angles, order: str):
    """(..., 3) angles in radians, in the order of the letters of ``order`` -> (..., 4).

    ``q = q_{order[0]}(a0) * q_{order[1]}(a1) * q_{order[2]}(a2)`` (BVH / intrinsic convention).
    """
    order = _check_order(order)
    xp = array_namespace(angles)
    angles = _asfloat(xp, angles)
    q = _axis_quat(xp, _AXIS[order[0]], angles[..., 0])
    for i in (1, 2):
        q = quat_mul(q, _axis_quat(xp, _AXIS[order[i]], angles[..., i]))
    return q


def euler_to_matrix(angles, order: str):
    """(..., 3) angles (radians, BVH convention, see ``euler_to_quat``) -> (..., 3, 3)."""
    order = _check_order(order)
    xp = array_namespace(angles)
    angles = _asfloat(xp, angles)
    m = _axis_matrix(xp, _AXIS[order[0]], angles[..., 0])
    for i in (1, 2):
        m = m @ _axis_matrix(xp, _AXIS[order[i]], angles[..., i])
    return m


def _atan2_safe(xp, y, x):
    """atan2 that returns 0 with zero gradient at (0, 0)."""
    bad = (x * x + y * y) <= xp.finfo(x.dtype).tiny
    return xp.where(bad, 0.0, xp.arctan2(xp.where(bad, 0.0, y), xp.where(bad, 1.0, x)))


def matrix_to_euler(m, order: str):
    """(..., 3, 3) -> (..., 3) angles (radians) in the order of ``order`` such that
    ``euler_to_matrix(angles, order) == m``.

    The middle angle lies in [-pi/2, pi/2], the others in (-pi, pi]. Near gimbal lock the last angle is
    computed from the well-conditioned entries and the first angle is then fitted exactly to the remaining
    rotation, so the returned angles reproduce ``m`` to rounding precision even at the singularity (where the
    last angle is set to 0).
    """
    order = _check_order(order)
    xp = array_namespace(m)
    m = _asfloat(xp, m)
    i, j, k = (_AXIS[c] for c in order)
    s = 1.0 if (j - i) % 3 == 1 else -1.0           # +1 for cyclic orders (XYZ, YZX, ZXY)
    r_ik, r_ij, r_ii = m[..., i, k], m[..., i, j], m[..., i, i]
    cb = xp.sqrt(r_ii * r_ii + r_ij * r_ij)
    b = xp.arctan2(s * r_ik, cb)
    locked = cb < 1e3 * _eps(m)
    c = xp.where(locked, 0.0, _atan2_safe(xp, -s * r_ij, r_ii))
    # Remaining rotation R_i(a) = m @ R_k(c)^T @ R_j(b)^T; read a from it.
    rem = m @ xp.swapaxes(_axis_matrix(xp, k, c), -1, -2) @ xp.swapaxes(_axis_matrix(xp, j, b), -1, -2)
    p, r = (i + 1) % 3, (i + 2) % 3
    a = _atan2_safe(xp, rem[..., r, p] - rem[..., p, r], rem[..., p, p] + rem[..., r, r])
    return xp.stack([a, b, c], axis=-1)


def quat_to_euler(q, order: str):
    """(..., 4) -> (..., 3) angles (radians) in the order of ``order`` (BVH convention, see module doc)."""
    return matrix_to_euler(quat_to_matrix(q), order)


# ----------------------------------------------------------------------------------------------------------
# Axis-angle


def axis_angle_to_quat(aa):
    """Rotation vectors (..., 3) (axis * angle, radians) -> (..., 4). Exact Taylor branch near zero."""
    xp = array_namespace(aa)
    aa = _asfloat(xp, aa)
    th2 = xp.sum(aa * aa, axis=-1, keepdims=True)
    small = th2 < 1e-6
    th = xp.sqrt(xp.where(small, 1.0, th2))
    # sin(th/2)/th and cos(th/2), with 4th-order Taylor expansions near 0.
    k = xp.where(small, 0.5 - th2 / 48.0 + th2 * th2 / 3840.0, xp.sin(0.5 * th) / th)
    w = xp.where(small, 1.0 - th2 / 8.0 + th2 * th2 / 384.0, xp.cos(0.5 * th))
    return xp.concatenate([w, k * aa], axis=-1)


def quat_to_axis_angle(q):
    """(..., 4) -> rotation vectors (..., 3) with angle in [0, pi]. Exact Taylor branch near identity."""
    xp = array_namespace(q)
    q = quat_normalize(q)
    q = xp.where(q[..., :1] < 0, -q, q)
    w = q[..., :1]
    u = q[..., 1:]
    s2 = xp.sum(u * u, axis=-1, keepdims=True)
    small = s2 < 1e-8
    s = xp.sqrt(xp.where(small, 1.0, s2))
    w_safe = xp.where(small, w, 1.0)
    # angle/|u| = 2 atan2(s, w)/s;  near 0: 2/w - 2 s^2 / (3 w^3)
    k = xp.where(small, 2.0 / w_safe - 2.0 * s2 / (3.0 * w_safe ** 3), 2.0 * xp.arctan2(s, w) / s)
    return k * u


# ----------------------------------------------------------------------------------------------------------
# 6D representation (Zhou et al. 2019)


def matrix_to_sixd(m):
    """(..., 3, 3) -> (..., 6): first column then second column."""
    xp = array_namespace(m)
    m = _asfloat(xp, m)
    return xp.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def sixd_to_matrix(x):
    """(..., 6) -> (..., 3, 3) rotation matrix by Gram-Schmidt (columns b1, b2, b1 x b2).

    Degenerate inputs (zero or parallel columns) give finite, orthonormal-as-possible output (no NaN).
    """
    xp = array_namespace(x)
    x = _asfloat(xp, x)
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = _normalize_vec(xp, a1)
    b2 = _normalize_vec(xp, a2 - xp.sum(b1 * a2, axis=-1, keepdims=True) * b1)
    b3 = xp.cross(b1, b2)
    return xp.stack([b1, b2, b3], axis=-1)


def quat_to_sixd(q):
    return matrix_to_sixd(quat_to_matrix(q))


def sixd_to_quat(x):
    return matrix_to_quat(sixd_to_matrix(x))


# ----------------------------------------------------------------------------------------------------------
# Interpolation, continuity, heading


def quat_slerp(a, b, t):
    """Spherical linear interpolation from ``a`` (t=0) to ``b`` (t=1) along the shorter arc.

    ``t`` is a scalar or an array broadcastable to the batch shape (without the trailing 4).
    """
    xp = array_namespace(a, b, t)
    a, b = quat_normalize(_asfloat(xp, a)), quat_normalize(_asfloat(xp, b))
    t = _asfloat(xp, t)[..., None]
    d = xp.sum(a * b, axis=-1, keepdims=True)
    b = xp.where(d < 0, -b, b)
    d = xp.abs(d)
    sin_th = _safe_norm(xp, b - d * a)              # accurate for small angles, unlike sqrt(1 - d^2)
    th = xp.arctan2(sin_th, d)
    small = sin_th < 1e-6
    sin_safe = xp.where(small, 1.0, sin_th)
    wa = xp.where(small, 1.0 - t, xp.sin((1.0 - t) * th) / sin_safe)
    wb = xp.where(small, t, xp.sin(t * th) / sin_safe)
    return quat_normalize(wa * a + wb * b)


def quat_continuity(q, axis: int = 0):
    """Flip signs so consecutive quaternions along ``axis`` have a non-negative dot product.

    The first element along ``axis`` keeps its sign. Works on numpy or JAX arrays (same type out).
    """
    xp = array_namespace(q)
    q = _asfloat(xp, q)
    if q.ndim < 2:
        return q
    nb = q.ndim - 1
    if not -nb <= axis < nb:
        raise ValueError(f"quat_continuity: axis {axis} out of range for batch shape {q.shape[:-1]}")
    ax = axis if axis >= 0 else axis - 1
    qm = xp.moveaxis(q, ax, 0)
    if qm.shape[0] < 2:
        return q
    d = xp.sum(qm[1:] * qm[:-1], axis=-1)
    flips = xp.where(d < 0, -1.0, 1.0).astype(q.dtype)
    sign = xp.concatenate([xp.ones_like(flips[:1]), xp.cumprod(flips, axis=0)], axis=0)
    return xp.moveaxis(qm * sign[..., None], 0, ax)


def quat_yaw(q):
    """Heading (radians) about +Y of the rotated forward axis +Z: ``atan2(f_x, f_z)`` with ``f = q (0,0,1)``.

    0 when the forward axis points straight up or down (no NaN, zero gradient there).
    """
    xp = array_namespace(q)
    q = _asfloat(xp, q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    fx = 2.0 * (x * z + w * y)
    fz = w * w - x * x - y * y + z * z
    return _atan2_safe(xp, fx, fz)


def yaw_to_quat(theta):
    """Rotation by ``theta`` (radians) about +Y: (...,) -> (..., 4)."""
    xp = array_namespace(theta)
    theta = _asfloat(xp, theta)
    return _axis_quat(xp, 1, theta)
