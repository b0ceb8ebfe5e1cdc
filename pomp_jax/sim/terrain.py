"""Heightfield terrains from a seed, and a jittable height sampler that matches MuJoCo's heightfield.

Layout. ``Terrain.heights[r, c]`` is the canonical height (y, metres) at MuJoCo x = -half_x + c*dx
(canonical z, forward) and MuJoCo y = -half_y + r*dy (canonical x, lateral): row-major in MuJoCo's hfield
order. Between grid points MuJoCo's collision surface is two triangles per cell; ``height_at`` interpolates
on the same triangles (split along the (r, c)-(r+1, c+1) diagonal), so it agrees with ``mj_ray`` to
float precision. A flat terrain becomes a plane geom in the scene (much faster in MJX).

Terrain features (paper Sec. 3.2, after PFNN): heights on three lines parallel to the trajectory at lateral
offsets -w, 0, +w (w = ``FEATURE_OFFSET`` = 0.25 m, as in PFNN) at each trajectory sample, minus the root
height.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from scipy.ndimage import gaussian_filter

from pomp_jax.errors import PompInputError

KINDS = ("flat", "slope", "stairs", "updown", "bumps", "boxes")
FEATURE_OFFSET = 0.25


@dataclass(frozen=True)
class TerrainConfig:
    """Terrain generator parameters. Lengths in metres; ``slope`` is rise over run along canonical +z.

    Stairs: edges at z = stair_start + k stair_depth (k = 0, 1, ...), each raising the ground by
    ``stair_height`` (negative: a staircase going down); ``stair_count`` > 0 stops after that many risers
    (1: a single step). ``updown``: ``stair_count`` risers up, ``landing_steps`` + 1 treads on top, then as
    many risers down. ``box_list``: explicit boxes (z centre, x centre, z size, x size, height) laid on the
    ground of kind ``boxes`` instead of ``n_boxes`` random ones."""

    kind: str = "flat"
    half_extent: float = 8.0          # terrain covers [-h, h]^2 in (x, z)
    cell: float = 0.1                 # grid spacing; MJX cost grows fast as cells shrink
    slope: float = 0.1
    stair_height: float = 0.12
    stair_depth: float = 0.35
    stair_start: float = 1.0          # distance along +z where stairs begin
    stair_count: int = 0              # risers (0: endless; updown: risers up, then as many down)
    landing_steps: int = 0            # updown: extra treads on top of the flight
    bump_height: float = 0.08
    bump_scale: float = 0.6           # correlation length of bumps
    n_boxes: int = 12
    box_size: tuple[float, float] = (0.4, 1.2)
    box_height: tuple[float, float] = (0.05, 0.25)
    clear_radius: float = 1.0         # no bumps/boxes within this distance of the origin
    box_list: tuple[tuple[float, float, float, float, float], ...] = ()


@jax.tree_util.register_pytree_node_class
@dataclass(frozen=True)
class Terrain:
    """heights (R, C) metres (pytree leaf); half_x (MuJoCo x = canonical z), half_y (MuJoCo y = canonical x)
    in metres and ``flat`` are static."""

    heights: jax.Array | np.ndarray
    half_x: float
    half_y: float
    flat: bool = False

    def tree_flatten(self):
        return (self.heights,), (self.half_x, self.half_y, self.flat)

    @classmethod
    def tree_unflatten(cls, aux, leaves):
        return cls(leaves[0], *aux)


def make_terrain(seed: int, config: TerrainConfig = TerrainConfig()) -> Terrain:
    """Build a terrain (numpy heights) from a seed and parameters."""
    if config.kind not in KINDS:
        raise PompInputError(f"terrain kind {config.kind!r}, expected one of {KINDS}", field="kind")
    h = float(config.half_extent)
    n = int(round(2 * h / config.cell)) + 1
    g = np.linspace(-h, h, n)
    Z, X = np.meshgrid(g, g, indexing="xy")  # Z: varies along columns (MuJoCo x), X along rows (MuJoCo y)
    rng = np.random.default_rng(seed)
    H = np.zeros((n, n))
    if config.kind == "flat":
        return Terrain(H, h, h, True)
    if config.kind == "slope":
        H = config.slope * Z
    elif config.kind in ("stairs", "updown"):
        k = np.clip(np.floor((Z - config.stair_start) / config.stair_depth) + 1, 0, None)
        n = int(config.stair_count)
        if config.kind == "updown":
            n = max(n, 1)
            k = np.minimum(k, n) - np.clip(k - n - int(config.landing_steps), 0, n)
        elif n > 0:
            k = np.minimum(k, n)
        H = k * config.stair_height
    elif config.kind == "bumps":
        noise = rng.standard_normal((n, n))
        sigma = config.bump_scale / config.cell
        H = gaussian_filter(noise, sigma, mode="wrap")
        H = config.bump_height * (H - H.min()) / max(np.ptp(H), 1e-9)
    elif config.kind == "boxes" and config.box_list:
        for cz, cx, sz, sx, bh in config.box_list:
            m = (np.abs(Z - cz) <= sz / 2) & (np.abs(X - cx) <= sx / 2)
            H = np.where(m, np.maximum(H, bh), H)
    elif config.kind == "boxes":
        for _ in range(config.n_boxes):
            for _try in range(20):
                cz, cx = rng.uniform(-h * 0.8, h * 0.8, 2)
                if np.hypot(cz, cx) > config.clear_radius + max(config.box_size):
                    break
            sz, sx = rng.uniform(*config.box_size, 2)
            bh = rng.uniform(*config.box_height)
            m = (np.abs(Z - cz) <= sz / 2) & (np.abs(X - cx) <= sx / 2)
            H = np.where(m, np.maximum(H, bh), H)
    if config.kind in ("bumps",) and config.clear_radius > 0:
        H = np.where(np.hypot(Z, X) < config.clear_radius, H * np.clip(np.hypot(Z, X) / config.clear_radius, 0, 1) ** 2, H)
    return Terrain(H.astype(np.float64), h, h, False)


def height_at(terrain: Terrain, xz: jax.Array) -> jax.Array:
    """Canonical ground height (metres) at canonical points ``xz`` (..., 2) = (x, z); jittable.

    Outside the grid the border value is used; a flat terrain returns zeros."""
    xz = jnp.asarray(xz)
    if terrain.flat:
        return jnp.zeros(xz.shape[:-1])
    H = jnp.asarray(terrain.heights)
    R, C = H.shape
    fc = (xz[..., 1] + terrain.half_x) / (2 * terrain.half_x) * (C - 1)
    fr = (xz[..., 0] + terrain.half_y) / (2 * terrain.half_y) * (R - 1)
    fc = jnp.clip(fc, 0.0, C - 1 - 1e-6)
    fr = jnp.clip(fr, 0.0, R - 1 - 1e-6)
    c0 = jnp.floor(fc).astype(jnp.int32)
    r0 = jnp.floor(fr).astype(jnp.int32)
    u, v = fc - c0, fr - r0
    h00, h01 = H[r0, c0], H[r0, c0 + 1]
    h10, h11 = H[r0 + 1, c0], H[r0 + 1, c0 + 1]
    # triangles split on the (0,0)-(1,1) diagonal
    upper = h00 + u * (h01 - h00) + v * (h11 - h01)   # u >= v: (0,0),(0,1),(1,1)
    lower = h00 + v * (h10 - h00) + u * (h11 - h10)   # v > u:  (0,0),(1,0),(1,1)
    return jnp.where(u >= v, upper, lower)


def terrain_features(terrain: Terrain, traj_xz: jax.Array, traj_dir: jax.Array, root_height: jax.Array,
                     offset: float = FEATURE_OFFSET) -> jax.Array:
    """Paper's terrain features: heights (T, 3) left/centre/right of the trajectory minus ``root_height``.

    traj_xz: (T, 2) canonical (x, z) sample positions; traj_dir: (T, 2) facing directions (x, z), any norm; root_height: scalar or (T,).
    "Left" is +90 degrees from the facing direction about +Y (for facing +z, left is +x)."""
    d = traj_dir / jnp.maximum(jnp.linalg.norm(traj_dir, axis=-1, keepdims=True), 1e-9)
    left = jnp.stack([d[..., 1], -d[..., 0]], axis=-1)  # rotate (x, z) by +90 deg about y: z-forward -> +x
    pts = jnp.stack([traj_xz + offset * left, traj_xz, traj_xz - offset * left], axis=-2)
    return height_at(terrain, pts) - jnp.asarray(root_height)[..., None]


_height_at = jax.jit(height_at)


def surface_heights(world: Terrain, xz: np.ndarray) -> np.ndarray:
    """``height_at`` of a world terrain at ``xz`` (..., 2), float64; points padded to a multiple of 4096 so one
    compilation serves every clip of a terrain size."""
    xz = np.asarray(xz, np.float64)
    flat = xz.reshape(-1, 2)
    n = -(-max(len(flat), 1) // 4096) * 4096
    pts = np.zeros((n, 2), np.float32)
    pts[: len(flat)] = flat
    return np.asarray(_height_at(world, jnp.asarray(pts)), np.float64)[: len(flat)].reshape(xz.shape[:-1])


def ground_fn(terrain: Terrain | None):
    """The ``features.GroundFn`` of a world terrain (``surface_heights``), None for no terrain or flat ground
    (the root frame then sits at y = 0)."""
    if terrain is None or terrain.flat:
        return None
    return lambda xz: surface_heights(terrain, xz)
