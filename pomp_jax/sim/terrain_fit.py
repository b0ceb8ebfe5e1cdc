"""Terrain fitting (PFNN-style): choose a terrain patch and a placement that fit a clip's foot contacts.

A library of patches comes from the ``terrain.py`` generators (flat, slopes, stairs, bumps, boxes; seeded).
A placement is a yaw about +Y, a horizontal translation and a vertical offset: the placed terrain's height
at canonical (x, z) is ``h(R(-yaw) ((x, z) - t)) + dy``. For every patch, a grid of yaws and translations is
scored at once (jit + vmap over ``height_at``):

- contact residual: foot joint heights at contact frames minus the placed terrain under them; each foot
  joint keeps its own constant height above the sole (closed-form mean per joint), so only the SHAPE of the
  contact heights has to match (a flat clip fits flat ground at its own level);
- sinking penalty: a foot joint below the terrain (+ its sole height - ``tolerance``) at any frame.

Score = RMS contact residual + sinking penalty (+ ``flat_prior`` for non-flat patches, so flat ground wins
ties). ``terrain_heights_features`` then samples the fitted terrain on the clip's trajectory windows (three
lines, PFNN's 0.25 m offsets) relative to the ground under the root, the convention of ``prepare`` (zeros on
flat ground) and of ``pomp_jax.loop``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from pomp_jax.errors import check_shape
from pomp_jax.motion.dataset import PreparedDataset
from pomp_jax.motion.features import foot_joints, root_frame_origin, root_frame_to_world, rotate_y
from pomp_jax.sim.terrain import Terrain, TerrainConfig, height_at, make_terrain, surface_heights
from pomp_jax.sim.terrain_place import PlacedTerrain, bake, local_xz as _local, placed_features, placed_height


@dataclass(frozen=True)
class Patch:
    id: int
    kind: str
    seed: int
    config: TerrainConfig
    terrain: Terrain


def terrain_library(seeds: int = 2, half_extent: float = 8.0, cell: float = 0.1) -> list[Patch]:
    """Patches: flat, slopes +-5/10 %, stairs (3 heights), a 1 m platform to step up onto and down from
    (``updown``, 3 heights), ``seeds`` x bumps and boxes."""
    base = TerrainConfig(half_extent=half_extent, cell=cell)
    cfgs = [("flat", 0, base)]
    for s in (0.05, 0.1, -0.05, -0.1):
        cfgs.append(("slope", 0, TerrainConfig(kind="slope", slope=s, half_extent=half_extent, cell=cell)))
    for h in (0.1, 0.15, 0.2):
        cfgs.append(("stairs", 0, TerrainConfig(kind="stairs", stair_height=h, stair_start=0.0,
                                                half_extent=half_extent, cell=cell)))
    for h in (0.1, 0.15, 0.2):
        cfgs.append(("updown", 0, TerrainConfig(kind="updown", stair_height=h, stair_start=0.0, stair_depth=1.0,
                                                stair_count=1, half_extent=half_extent, cell=cell)))
    for seed in range(seeds):
        cfgs.append(("bumps", seed, TerrainConfig(kind="bumps", half_extent=half_extent, cell=cell)))
        cfgs.append(("boxes", seed, TerrainConfig(kind="boxes", half_extent=half_extent, cell=cell)))
    return [Patch(i, k, s, c, make_terrain(s, c)) for i, (k, s, c) in enumerate(cfgs)]


@dataclass(frozen=True)
class TerrainFit:
    patch: int
    kind: str
    seed: int
    yaw: float                  # radians about +Y
    offset: tuple[float, float, float]   # (t_x, dy, t_z) metres
    rms: float                  # contact residual, metres
    score: float

    def record(self) -> dict:
        return {"patch": self.patch, "kind": self.kind, "seed": self.seed, "yaw": round(self.yaw, 5),
                "offset": [round(float(v), 5) for v in self.offset], "rms_mm": round(1000 * self.rms, 3)}

    def placement(self, library: list[Patch]) -> PlacedTerrain:
        """The fitted patch as the per-clip terrain record (``terrain_place.PlacedTerrain``)."""
        p = library[self.patch]
        # the fit's dy is the feet's mean height above the patch; the patch itself lies at its own height
        return PlacedTerrain(p.kind, p.seed, p.config, float(self.yaw), (float(self.offset[0]), 0.0,
                                                                         float(self.offset[2])))


@lru_cache(maxsize=8)
def _scorer(flat: bool, half_x: float, half_y: float, tolerance: float, n_joints: int):
    def one(H, yaw, t, pts, joint, contact, w_sink):
        ter = Terrain(H, half_x, half_y, flat)
        h = height_at(ter, _local(pts[:, [0, 2]], yaw, t))
        r = pts[:, 1] - h                                           # height above the terrain
        cnt = jax.ops.segment_sum(contact, joint, n_joints)
        off = jax.ops.segment_sum(r * contact, joint, n_joints) / jnp.maximum(cnt, 1.0)
        res = (r - off[joint]) * contact
        rms = jnp.sqrt(jnp.sum(res ** 2) / jnp.maximum(jnp.sum(contact), 1.0))
        sink = jnp.mean(jax.nn.relu(off[joint] - tolerance - r)) * w_sink
        return rms, rms + sink, jnp.sum(off * (cnt > 0)) / jnp.maximum(jnp.sum(cnt > 0), 1)

    cand = jax.vmap(one, in_axes=(None, 0, 0, None, None, None, None))
    return jax.jit(cand)


def fit_terrain(foot_positions: np.ndarray, contacts: np.ndarray, library: list[Patch] | None = None,
                yaws: int = 8, grid: float = 0.5, tolerance: float = 0.02, sink_weight: float = 1.0,
                flat_prior: float = 0.002) -> TerrainFit:
    """Best patch and placement for foot joints ``foot_positions`` (F, K, 3) canonical world and
    ``contacts`` (F, K) (bool/0-1). Translations: a ``grid``-metre lattice that keeps the clip on the patch (0.5 m:
    a 1 m lattice can miss a 1 m platform by half its length), refined twice around the best point."""
    foot_positions = np.asarray(foot_positions, np.float64)
    F, K = foot_positions.shape[:2]
    check_shape("foot_positions", foot_positions, (F, K, 3))
    contacts = np.asarray(contacts, np.float64) > 0.5
    check_shape("contacts", contacts, (F, K))
    library = terrain_library() if library is None else library
    n_pts = F * K
    size = max(1024, 1 << (n_pts - 1).bit_length())       # padded: one compilation serves many clip lengths
    pts_np = np.zeros((size, 3))
    pts_np[:n_pts] = foot_positions.reshape(-1, 3)
    pts_np[n_pts:, 1] = 1e3                                # far above any terrain: no residual, no sinking
    con_np = np.zeros(size)
    con_np[:n_pts] = contacts.reshape(-1)
    pts = jnp.asarray(pts_np, jnp.float32)
    joint = jnp.asarray(np.concatenate([np.tile(np.arange(K), F), np.zeros(size - n_pts, np.int64)]), jnp.int32)
    con = jnp.asarray(con_np, jnp.float32)
    sink_w = sink_weight * size / n_pts                    # mean over the real points
    centre = foot_positions[..., [0, 2]].reshape(-1, 2).mean(0)
    span = float(np.abs(foot_positions[..., [0, 2]].reshape(-1, 2) - centre).max())
    best = None
    for p in library:
        fn = _scorer(bool(p.terrain.flat), float(p.terrain.half_x), float(p.terrain.half_y), float(tolerance), K)

        def run(yaw_c, t_c):
            n_real = len(yaw_c)
            size = max(512, 1 << (n_real - 1).bit_length())     # few distinct shapes -> few compilations
            yaw_c = np.concatenate([yaw_c, np.full(size - n_real, yaw_c[0])])
            t_c = np.concatenate([t_c, np.broadcast_to(t_c[:1], (size - n_real, 2))])
            rms, score, dy = fn(jnp.asarray(p.terrain.heights, jnp.float32), jnp.asarray(yaw_c, jnp.float32),
                                jnp.asarray(t_c, jnp.float32), pts, joint, con, jnp.float32(sink_w))
            score = np.asarray(score)[:n_real] + (0.0 if p.kind == "flat" else flat_prior)
            i = int(np.argmin(score))
            return TerrainFit(p.id, p.kind, p.seed, float(yaw_c[i]),
                              (float(t_c[i, 0]), float(np.asarray(dy)[i]), float(t_c[i, 1])),
                              float(np.asarray(rms)[i]), float(score[i]))

        if p.terrain.flat:
            fit = run(np.zeros(1), centre[None])
        else:
            room = max(min(p.terrain.half_x, p.terrain.half_y) - span - 0.5, 0.0)
            n = int(np.floor(room / grid))
            g = np.arange(-n, n + 1) * grid
            gx, gz = np.meshgrid(g, g, indexing="ij")
            ang = np.arange(yaws) * 2 * np.pi / yaws
            fit = run(*_candidates(centre, ang, np.stack([gx.ravel(), gz.ravel()], -1)))
            # refine around the best point twice: finer yaws and offsets (patch coordinates), grid/4 then grid/16
            # (an edge of a platform or a box must come within a few cm of where the feet change level)
            for level in (4.0, 16.0):
                off0 = _patch_point(centre, fit.yaw, np.array([fit.offset[0], fit.offset[2]]))
                f = (np.arange(-4, 5) / level) * grid
                fx, fz = np.meshgrid(f, f, indexing="ij")
                fine = off0[None] + np.stack([fx.ravel(), fz.ravel()], -1)
                dyaw = fit.yaw + (np.arange(-2, 3) / level) * (2 * np.pi / yaws)
                fit = run(*_candidates(centre, dyaw, fine))
        if best is None or fit.score < best.score:
            best = fit
    return best


def _candidates(centre: np.ndarray, yaws: np.ndarray, offs: np.ndarray):
    """(yaw (N,), t (N, 2)) for every yaw x patch point ``offs`` (M, 2) placed under the clip centre."""
    ys, ts = [], []
    for a in yaws:
        c, s = np.cos(a), np.sin(a)
        # patch coords R(-yaw)(centre - t) = offs  =>  t = centre - R(yaw) offs
        r = np.stack([c * offs[:, 0] + s * offs[:, 1], -s * offs[:, 0] + c * offs[:, 1]], -1)
        ys.append(np.full(len(offs), a))
        ts.append(centre[None] - r)
    return np.concatenate(ys), np.concatenate(ts)


def _patch_point(centre: np.ndarray, yaw: float, t: np.ndarray) -> np.ndarray:
    return np.asarray(_local(jnp.asarray(centre), yaw, jnp.asarray(t)), np.float64)


def placed_terrain(fit: TerrainFit, library: list[Patch], ground: float = 0.0) -> Terrain:
    """The fitted patch baked into a world heightfield (``terrain_place.bake``: the patch's size and cell,
    centred at the origin), its height shifted by ``ground`` (metres)."""
    p = library[fit.patch]
    return bake(p.terrain, fit.yaw, np.array([fit.offset[0], fit.offset[2]]), ground)


def terrain_heights_features(fit: TerrainFit, library: list[Patch], root_position: np.ndarray,
                             root_yaw: np.ndarray, traj_positions: np.ndarray,
                             traj_directions: np.ndarray) -> np.ndarray:
    """(F, 3, S) heights of the placed terrain on the left/centre/right lines of each frame's trajectory
    window minus the terrain height under the root (``terrain_place.placed_features``)."""
    p = library[fit.patch]
    return placed_features(p.terrain, fit.yaw, np.array([fit.offset[0], fit.offset[2]]), root_position,
                           root_yaw, traj_positions, traj_directions)


def fit_dataset_terrain(path, library: list[Patch] | None = None, clips: list[str] | None = None,
                        limit: int | None = None, progress: bool = True) -> dict[str, dict]:
    """Fit every clip of a prepared dataset: write ``terrain_heights``, the clip's terrain record
    (``clips[NAME].terrain``: ``PlacedTerrain.record()`` + ``origin: fitted``, what ``pomp simulate`` replays
    on) and stage ``terrain`` (per clip: patch id, kind, seed, yaw, offset, contact residual in mm). Clips laid
    on a terrain by ``terrain_data`` and perturbed episodes are passed over. Returns the per-clip records."""
    ds = PreparedDataset(path)
    library = terrain_library() if library is None else library
    feet = foot_joints(ds.skeleton())
    names = clips if clips is not None else ds.clip_names()
    names = [n for n in names if ds.manifest["clips"][n].get("origin") not in ("terrain", "perturb")]
    if limit is not None:
        names = names[: int(limit)]
    stage = dict(ds.manifest.get("stages", {}).get("terrain", {}))
    done = dict(stage.get("clips", {}))
    it = names
    if progress:
        it = tqdm(names, desc="terrain", unit="clip")
    keys = ["positions", "root_position", "root_yaw", "traj_positions", "traj_directions", "contacts"]
    for n in it:
        a = ds.clip(n, keys, optional=("ground_height",))
        yaw = a["root_yaw"].astype(np.float64)
        world = root_frame_to_world(a["positions"], a["root_position"], yaw, a.get("ground_height"))
        fit = fit_terrain(world[:, feet], a["contacts"], library)
        th = terrain_heights_features(fit, library, a["root_position"], yaw, a["traj_positions"],
                                      a["traj_directions"])
        placed = fit.placement(library)
        ground = surface_heights(placed.world(), np.asarray(a["root_position"], np.float64)[:, [0, 2]])
        positions = rotate_y(world - root_frame_origin(a["root_position"], ground)[:, None], -yaw[:, None])
        ds.write_arrays(n, {"terrain_heights": th, "positions": positions.astype(np.float32),   # root frame on it
                            "ground_height": ground.astype(np.float32)})
        done[n] = fit.record()
        ds.manifest["clips"][n]["terrain"] = {**placed.record(), "origin": "fitted"}
    rms = [r["rms_mm"] for r in done.values()]
    kinds: dict[str, int] = {}
    for r in done.values():
        kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
    ds.record_stage("terrain", {"library": [[p.id, p.kind, p.seed] for p in library], "kinds": kinds,
                                "rms_mm_mean": float(np.mean(rms)) if rms else None, "clips": done})
    return done
