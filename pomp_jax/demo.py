"""The demo (``run_demo``; the ``pomp demo`` command is ``demo_cli.py``): characters walk, then run, along a path
over generated terrain and are bumped part way.

One run: read a model folder (``pomp_jax.bundle``: kinematic checkpoint, aligned-PAE, skeleton with its
reference pose; default ``pomp_jax/assets/default_model/``), generate the terrain (``sim.terrain``), build
per-character controls (walk at ``walk_speed`` along the path, from ``run_from`` of the frames on run at
``run_speed``, with the dataset's "walk" / "run" content labels where it has them; ``action``: another content
label, e.g. a kick, for ``action_seconds`` from ``action_frame`` at ``action_speed``), place B characters side
by side, give each a lateral push of ``bump_impulse`` N s on the simulated root body over 0.1 s from
``bump_frame``, compile one jitted ``loop.batch_rollout`` for a chunk of frames (ahead of time, so the
compile is timed apart) and run it chunk after chunk, continuing from the returned state. Writes into
``out``:

- ``demo.bvh`` (one character) or ``demo_<k>.bvh``: the simulated motion on the dataset's skeleton
  (``outputs.write_motion_bvh``);
- ``demo.mp4`` or ``demo.gif``: the video (``render``; MuJoCo's offscreen renderer, else matplotlib);
- ``metrics.json``: foot skating, penetration of the foot joints and of the foot colliders, falls, the external wrench on the root (``external_wrench``; the
  push's frames apart), frames per second, timings (``outputs.rollout_metrics``).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax import loop as L
from pomp_jax.bundle import load_bundle
from pomp_jax.controls import Controls, stack_controls
from pomp_jax.errors import PompInputError
from pomp_jax.outputs import (
    add_collider_penetration,
    path_following,
    rollout_metrics,
    world_positions,
    write_metrics_json,
    write_motion_bvh,
)
from pomp_jax.provenance import code_state
from pomp_jax.realtime import HostLoop
from pomp_jax.realtime_mpc import CLOSED_LOOP_MPC, mpc_loop, mpc_loop_record
from pomp_jax.render import RenderScene, VideoConfig, mp4_available, render_frames, write_png, write_video
from pomp_jax.sim.perturb import impulse
from pomp_jax.sim.pose import make_pose_map, poses_to_qpos_np
from pomp_jax.sim.scene import build_model
from pomp_jax.sim.terrain import TerrainConfig, make_terrain
from pomp_jax.sim.wrench import Wrench

DEFAULT_MODEL = Path(__file__).resolve().parent / "assets" / "default_model"
DEFAULT_PATH = ((0.0, 0.0), (0.0, 5.0), (3.0, 8.0), (6.0, 5.0), (6.0, -1.0))
VIDEO_KINDS = ("auto", "gif", "mp4", "none")
PHYSICS = ("mujoco", "mjx")
CONTROLLERS = ("pd", "mpc")

@dataclass(frozen=True)
class DemoOptions:
    """Options of one demo run (see ``add_demo_arguments`` for their meaning; lengths metres, speeds m/s,
    impulse N s, frames at the model's fps)."""

    model: Path = DEFAULT_MODEL
    out: Path = Path("pomp-demo")
    frames: int = 480
    seed: int = 0
    path: tuple[tuple[float, float], ...] = DEFAULT_PATH
    terrain: str = "bumps"
    characters: int = 1
    spacing: float = 1.0
    walk_speed: float = 1.3
    run_speed: float = 3.0
    run_from: float = 0.5
    style: str | None = "normal"
    action: str | None = None            # a content label triggered for action_seconds from action_frame
    action_frame: int | None = None      # default 20 % of the frames
    action_seconds: float = 2.0
    action_speed: float = 0.0            # m/s along the path during the action (0: in place)
    bump_frame: int | None = None
    bump_impulse: float = 60.0
    bump_seconds: float = 0.1
    kinematic_only: bool = False
    physics: str = "mujoco"
    controller: str = "mpc"              # "mpc": realtime_mpc, no root assist; "pd": the PD with the bundle's assist
    mpc_resync: float = 0.0              # mpc: restart the network's chain from the simulated pose when the joints
                                         # stray more than this (m, mean) from the committed target (0: never)
    chunk: int = 60
    video: str = "auto"
    renderer: str = "auto"
    width: int = 640
    height: int = 360
    video_fps: float = 30.0
    stills: int = 0
    compile_cache: Path | None = None
    loop_fields: dict = field(default_factory=dict)
    command: str | None = None           # the command line that asked for this run (recorded in metrics.json)

    def __post_init__(self) -> None:
        if self.frames < 1 or self.characters < 1 or self.chunk < 1:
            raise PompInputError("frames, characters and chunk must be >= 1", field="frames")
        if len(self.path) < 2:
            raise PompInputError("the path needs at least 2 waypoints", field="path")
        if self.physics not in PHYSICS:
            raise PompInputError(f"physics={self.physics!r}; expected one of {PHYSICS}", field="physics")
        if self.controller not in CONTROLLERS:
            raise PompInputError(f"controller={self.controller!r}; expected one of {CONTROLLERS}", field="controller")
        if self.controller == "mpc" and not self.kinematic_only and (self.physics != "mujoco" or self.characters != 1):
            raise PompInputError("controller 'mpc' (the default) runs one character with C MuJoCo physics; for "
                                 "several characters or --physics mjx pass --controller pd (the PD with the "
                                 "model's residual root force)", field="controller")
        if not self.mpc_resync >= 0:
            raise PompInputError(f"mpc_resync={self.mpc_resync}; expected >= 0 m (0: never)", field="mpc_resync")
        if self.video not in VIDEO_KINDS:
            raise PompInputError(f"video={self.video!r}; expected one of {VIDEO_KINDS}", field="video")
        if not (self.walk_speed >= 0 and self.run_speed >= 0 and 0.0 <= self.run_from <= 1.0):
            raise PompInputError("speeds must be >= 0 and run_from in [0, 1]", field="run_from")
        if self.action is not None:
            if not (self.action_seconds > 0 and self.action_speed >= 0):
                raise PompInputError(f"action_seconds={self.action_seconds} must be > 0 and action_speed="
                                     f"{self.action_speed} >= 0", field="action_seconds")
            if self.action_frame is not None and not 0 <= self.action_frame < self.frames:
                raise PompInputError(f"action_frame={self.action_frame}; expected 0 <= frame < frames={self.frames}",
                                     field="action_frame")

    def action_window(self, fps: float) -> tuple[int, int] | None:
        """[start, stop) frames of the action (None without one)."""
        if self.action is None:
            return None
        start = int(self.action_frame if self.action_frame is not None else round(0.2 * self.frames))
        return start, min(self.frames, start + max(1, int(round(self.action_seconds * fps))))


@dataclass
class DemoResult:
    """Paths written, the metrics dict and the raw per-frame arrays (numpy, leading (B, F))."""

    out: Path
    bvh: list[Path]
    video: Path | None
    metrics_path: Path
    metrics: dict
    arrays: dict


# -------------------------------------------------------------------------------------------- controls
def path_controls(path, speeds: np.ndarray, fps: float, gait: np.ndarray, style: np.ndarray):
    """``controls.Controls`` following the polyline ``path`` (W, 2) with a per-frame speed (F,) m/s: the
    desired position after frame t is at arc length sum(speeds[:t]) / fps; velocity = tangent * speed
    there, zero after the end; facing = the tangent. gait (F, n_gait), style (F, n_style) one-hots."""

    w = np.asarray(path, np.float64)
    seg = np.diff(w, axis=0)
    length = np.linalg.norm(seg, axis=-1)
    keep = length > 1e-9
    if not keep.any():
        raise PompInputError("all waypoints coincide", field="path")
    seg, length = seg[keep], length[keep]
    direction = seg / length[:, None]
    ends = np.cumsum(length)
    s = np.concatenate([[0.0], np.cumsum(speeds[:-1])]) / fps
    k = np.minimum(np.searchsorted(ends, s, side="right"), len(ends) - 1)
    moving = s < ends[-1]
    facing = direction[k]
    velocity = np.where(moving[:, None], facing * speeds[:, None], 0.0)
    return Controls(velocity.astype(np.float32), facing.astype(np.float32), gait.astype(np.float32),
                    style.astype(np.float32))


def demo_controls(opts: DemoOptions, layout, fps: float, bundle, offsets: np.ndarray):
    """Batched Controls (B, F, ...) for B characters whose paths are ``opts.path`` shifted by offsets (B, 2)."""

    f = opts.frames
    run_start = int(round(opts.run_from * f))
    speeds = np.where(np.arange(f) < run_start, opts.walk_speed, opts.run_speed)
    gait = np.zeros((f, layout.n_gait), np.float32)
    for word, sl in (("walk", slice(0, run_start)), ("run", slice(run_start, f))):
        i = bundle.label_index("content", word)
        if i is not None and i < layout.n_gait:
            gait[sl, i] = 1.0
    window = opts.action_window(fps)
    if window is not None:                           # the action's content label replaces the gait, at its speed
        i = bundle.label_index("content", opts.action)
        if i is None or i >= layout.n_gait:
            raise PompInputError(f"action {opts.action!r} is not a content of the model's vocabulary "
                                 f"{bundle.vocab.get('content', [])[:layout.n_gait]}", field="action")
        gait[window[0]:window[1]] = 0.0
        gait[window[0]:window[1], i] = 1.0
        speeds = speeds.astype(np.float64)
        speeds[window[0]:window[1]] = opts.action_speed
    style = np.zeros((f, layout.n_style), np.float32)
    if opts.style is not None and layout.n_style:    # training never saw an all-zero style one-hot
        j = bundle.label_index("style", opts.style)
        if j is None or j >= layout.n_style:
            raise PompInputError(f"style {opts.style!r} is not in the model's style vocabulary "
                                 f"{bundle.vocab.get('style', [])}", field="style")
        style[:, j] = 1.0
    path = np.asarray(opts.path, np.float64)
    return stack_controls([path_controls(path + o, speeds, fps, gait, style) for o in offsets])


def make_demo_terrain(opts: DemoOptions, offsets: np.ndarray):
    """The generated terrain (``sim.terrain.make_terrain``) covering the path with 2 m to spare, flat
    within reach of the start positions; None for "flat"."""

    if opts.terrain == "flat":
        return None
    pts = np.concatenate([np.asarray(opts.path) + o for o in offsets])
    half = float(max(8.0, np.ceil(np.abs(pts).max() + 2.0)))
    clear = float(np.abs(offsets).max() + 1.0)
    return make_terrain(opts.seed, TerrainConfig(kind=opts.terrain, half_extent=half, clear_radius=clear))


# ------------------------------------------------------------------------------------------------- run
def run_demo(opts: DemoOptions, log=print) -> DemoResult:
    """Run the demo (module doc) and write its outputs; returns what was written and measured."""


    t_start = time.perf_counter()
    if opts.compile_cache is not None:      # JAX's persistent cache: a rerun with the same shapes skips compiling
        Path(opts.compile_cache).mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(opts.compile_cache))
    model_dir = Path(opts.model)
    if not model_dir.exists():
        if model_dir.resolve() == DEFAULT_MODEL:
            raise PompInputError("the default model is not installed: this package has no "
                                 "pomp_jax/assets/default_model/ yet. Pass --model PATH, a model folder made "
                                 "from a `pomp pipeline` output with pomp_jax.bundle.pack_model (see "
                                 "docs/usage.md, Demo)", path=model_dir)
        raise PompInputError("model folder not found", path=model_dir)
    bundle = load_bundle(model_dir)
    use_mpc = opts.controller == "mpc" and not opts.kinematic_only
    if use_mpc:                               # no root assist: the character stands on its joints and the ground
        bundle = replace(bundle, root_bound=0.0)
    b = opts.characters
    offsets = np.stack([(np.arange(b) - (b - 1) / 2.0) * opts.spacing, np.zeros(b)], -1)
    terrain = make_demo_terrain(opts, offsets)
    t0 = time.perf_counter()
    models = bundle.models(terrain, use_dynamics=not opts.kinematic_only, **opts.loop_fields)
    t_build = time.perf_counter() - t0
    cfg = models.config
    fps = cfg.fps
    lay = cfg.layout
    controls = demo_controls(opts, lay, fps, bundle, offsets)

    # starts, keys, pushes
    first = np.asarray(opts.path[1], np.float64) - np.asarray(opts.path[0], np.float64)
    yaw0 = float(np.arctan2(first[0], first[1]))
    starts = np.asarray(opts.path[0], np.float64)[None] + offsets
    keys = jax.random.split(jax.random.PRNGKey(opts.seed), b)
    bump_frame = int(opts.bump_frame if opts.bump_frame is not None else round(0.35 * opts.frames))
    pushes = None
    if models.sim is not None:
        body = models.sim.body_id(models.skeleton.names[cfg.root])
        fac = np.asarray(controls.facing[:, min(bump_frame, opts.frames - 1)], np.float64)     # (B, 2)
        side = np.stack([fac[:, 1], np.zeros(b), -fac[:, 0]], -1) * opts.bump_impulse           # left of facing
        n = max(1, int(round(opts.bump_seconds * fps)))
        pushes = jax.tree_util.tree_map(lambda *a: jnp.stack(a),
                                        *[impulse(body, bump_frame, side[i], 1.0 / fps, frames=n) for i in range(b)])
    host_physics = opts.physics == "mujoco" and not opts.kinematic_only
    mode = "kinematic only" if opts.kinematic_only else f"physics on ({'C MuJoCo' if host_physics else 'MJX'})"
    if use_mpc:
        mode += f", sampling MPC tracking the network committed {CLOSED_LOOP_MPC.horizon} frames ahead, no root assist"
    log(f"[demo] model {model_dir} ({lay.num_joints} joints, {fps:g} fps), {b} character(s), {opts.frames} "
        f"frames, terrain {opts.terrain}, {mode}; compiling")
    keep = ("root_pos", "rotations", "sim_positions", "target_positions", "failed", "impulses")
    parts = {k: [] for k in keep}
    wrench_parts = []

    def collect(out) -> None:
        got = {"root_pos": out.sim_pose.root_pos, "rotations": out.sim_pose.rotations,
               "sim_positions": out.sim_positions, "target_positions": out.target_positions,
               "failed": out.failed, "impulses": out.impulses}
        for k in keep:
            parts[k].append(np.asarray(got[k]))
        if out.wrench is not None:
            wrench_parts.append(out.wrench)

    frame_ms, resyncs = None, []
    if host_physics:     # C MuJoCo between the loop's two jitted stages (pomp_jax.realtime)

        if use_mpc:
            host = mpc_loop(models, controls, resync_distance=opts.mpc_resync)
        else:
            host = HostLoop(models, b)
        state = host.init(keys, jnp.asarray(starts, jnp.float32), jnp.full((b,), yaw0, jnp.float32),
                          pushes=pushes)
        ctrl_t = lambda t: jax.tree_util.tree_map(lambda a: jnp.asarray(a[:, t]), controls)  # noqa: E731
        t_compile = host.warmup(state, ctrl_t(0))
        log(f"[demo] compiled in {t_compile:.1f} s; running {opts.frames} frames (C MuJoCo physics)")
        times = np.zeros(opts.frames)
        t0 = time.perf_counter()
        for t in range(opts.frames):
            t1 = time.perf_counter()
            state, out = host.step(state, ctrl_t(t))
            out = jax.device_get(out)
            times[t] = time.perf_counter() - t1
            collect(jax.tree_util.tree_map(lambda a: np.asarray(a)[:, None], out))
        t_run = time.perf_counter() - t0
        resyncs = list(host.resyncs) if use_mpc else []
        frame_ms = {"median": float(np.median(times) * 1e3), "p95": float(np.percentile(times, 95) * 1e3),
                    "max": float(times.max() * 1e3)}
    else:
        state = L.batch_init(models, keys, jnp.asarray(starts, jnp.float32), jnp.full((b,), yaw0, jnp.float32),
                             pushes=pushes)
        c = min(opts.chunk, opts.frames)
        n_chunks = -(-opts.frames // c)
        pad = n_chunks * c - opts.frames
        ctrl = jax.tree_util.tree_map(lambda a: np.concatenate([a, np.repeat(a[:, -1:], pad, 1)], 1), controls)
        chunk_of = lambda i: jax.tree_util.tree_map(lambda a: jnp.asarray(a[:, i * c:(i + 1) * c]), ctrl)  # noqa: E731
        if b == 1:       # one character: the unbatched rollout (vmapped MJX is slower on CPU), batch axis re-added
            take = lambda t: jax.tree_util.tree_map(lambda a: a[0], t)  # noqa: E731
            add = lambda t: jax.tree_util.tree_map(lambda a: a[None], t)  # noqa: E731
            state, chunk_one = take(state), chunk_of
            chunk_of = lambda i: take(chunk_one(i))  # noqa: E731
            run = L.rollout_jit
        else:
            add, run = (lambda t: t), L.batch_rollout_jit
        t0 = time.perf_counter()
        compiled = run.lower(models, state, chunk_of(0)).compile()
        t_compile = time.perf_counter() - t0
        log(f"[demo] compiled in {t_compile:.1f} s; running {n_chunks} chunk(s) of {c} frames")
        t0 = time.perf_counter()
        for i in range(n_chunks):
            state, out = compiled(models, state, chunk_of(i))
            jax.block_until_ready(out)
            collect(add(out))
        t_run = time.perf_counter() - t0
    arrays = {k: np.concatenate(v, 1)[:, :opts.frames] for k, v in parts.items()}
    wrench = (Wrench(*(np.concatenate([np.asarray(w[f]) for w in wrench_parts], 1)[:, :opts.frames]
                       for f in range(3))) if wrench_parts else None)
    log(f"[demo] simulated {b} x {opts.frames} frames in {t_run:.1f} s "
        f"({b * opts.frames / max(t_run, 1e-9):.0f} character frames/s)")

    # outputs
    out_dir = Path(opts.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    sk = models.skeleton
    bvh = []
    for i in range(b):
        name = "demo.bvh" if b == 1 else f"demo_{i}.bvh"
        bvh.append(write_motion_bvh(out_dir / name, sk, cfg.root, arrays["root_pos"][i], arrays["rotations"][i],
                                    fps))
    rest = models.rest_pose
    standing = world_positions(sk, cfg.root, np.asarray(rest.root_pos)[None], np.asarray(rest.rotations)[None])[0]
    metrics = rollout_metrics(arrays["sim_positions"], arrays["failed"], sk, cfg.root, fps, standing=standing,
                              terrain=terrain, seconds=t_run, compile_seconds=t_compile, wrench=wrench)
    character, offset = ((models.sim.meta.character, models.sim.meta.pose_map.height_offset) if models.sim is not None
                         else (bundle.character(), bundle.ground_offset))
    add_collider_penetration(metrics, character, offset, arrays["root_pos"], arrays["rotations"], terrain)
    follow = []
    for i in range(b):       # desired position: the start plus the integrated control velocity
        vel = np.asarray(controls.velocity[i], np.float64)
        desired = starts[i][None] + np.concatenate([np.zeros((1, 2)), np.cumsum(vel[:-1], 0) / fps])
        follow.append(path_following(arrays["sim_positions"][i, :, cfg.root][:, [0, 2]],
                                     np.asarray(opts.path, np.float64) + offsets[i], desired))
    metrics["path_following"] = {"mean": {k: float(np.mean([f[k] for f in follow])) for k in follow[0]},
                                 "per_character": follow}
    ew = metrics["external_wrench"]
    if ew is not None and ew["outside_push"]["steps"]:
        o = ew["outside_push"]
        log(f"[demo] external wrench on the root outside the push: |F|/(m g) mean {o['force_mean']:.3f}, "
            f"|tau|/(m g 1 m) mean {o['torque_mean']:.3f}, above 5 % in {100 * o['share_above']:.1f} % of "
            f"{o['steps']} physics steps")
    log(f"[demo] penetration: foot joints {100 * metrics['mean']['penetration_ratio']:.1f} %, foot colliders "
        f"{100 * metrics['mean']['collider_penetration_ratio']:.1f} % of frames more than 1 cm below the surface")
    log(f"[demo] path: progress {metrics['path_following']['mean']['progress_m']:.1f} m of "
        f"{follow[0]['path_length_m']:.1f} m, cross-track error {metrics['path_following']['mean']['cross_track_mean_m']:.2f} m "
        f"(mean), {metrics['mean']['distance_travelled_m']:.1f} m from the start")
    video, backend, t_render = None, None, 0.0
    if opts.video != "none":
        t0 = time.perf_counter()
        video, backend = _write_demo_video(opts, bundle, models, terrain, arrays, out_dir)
        t_render = time.perf_counter() - t0
        log(f"[demo] rendered {video.name} with {backend} in {t_render:.1f} s")
    metrics.update({
        "model": str(model_dir), "model_source": bundle.source, "physics": not opts.kinematic_only,
        "physics_backend": None if opts.kinematic_only else opts.physics, "frame_ms": frame_ms,
        "controller": None if opts.kinematic_only else opts.controller,
        "root_bound": None if opts.kinematic_only else bundle.root_bound,
        "mpc": None if not use_mpc else {
            **mpc_loop_record(),
            "resync_m": opts.mpc_resync,
            "resync_frames": resyncs},
        "terrain": opts.terrain, "seed": opts.seed, "path": [list(p) for p in opts.path],
        "bump": {"frame": bump_frame, "impulse_ns": opts.bump_impulse, "seconds": opts.bump_seconds,
                 "applied": pushes is not None},
        "action": None if opts.action is None else dict(zip(("start_frame", "stop_frame"), opts.action_window(fps)),
                                                         name=opts.action, speed=opts.action_speed),
        "video": None if video is None else {"file": video.name, "backend": backend, "fps": opts.video_fps},
        "timing_s": {"build_models": t_build, "compile": t_compile, "rollout": t_run, "render": t_render,
                     "total": time.perf_counter() - t_start},
        "device": str(jax.devices()[0].device_kind),
        "command": opts.command, "code": code_state(),
    })
    mpath = write_metrics_json(out_dir / "metrics.json", metrics)
    log(f"[demo] done in {metrics['timing_s']['total']:.1f} s; outputs in {out_dir.resolve()}:")
    for p in [*bvh, video, mpath]:
        if p is not None:
            log(f"  {p}")
    return DemoResult(out_dir, bvh, video, mpath, metrics, arrays)


def _write_demo_video(opts: DemoOptions, bundle, models, terrain, arrays: dict, out_dir: Path):
    """Render and write the video; (path, backend)."""

    mj = qpos = None
    if opts.renderer != "matplotlib":
        if models.sim is not None:
            mj, pm = models.sim.meta.mj_model, models.sim.meta.pose_map
        else:                               # kinematic only: the C model of the same character, for drawing


            ch = bundle.character()
            mj = build_model(ch, terrain)
            # drawn on the simulator's floor as the dynamic loop places it (model.json sim.ground_offset)
            pm = replace(make_pose_map(ch, mj), height_offset=bundle.ground_offset)
        qpos = np.stack([poses_to_qpos_np(pm, arrays["root_pos"][i], arrays["rotations"][i])
                         for i in range(arrays["root_pos"].shape[0])])
    kind = opts.video if opts.video != "auto" else ("mp4" if mp4_available() else "gif")
    scene = RenderScene(arrays["sim_positions"], tuple(models.skeleton.parents), models.config.fps,
                        root=models.config.root, qpos=qpos, mj_model=mj, terrain=terrain)
    frames, backend = render_frames(scene, VideoConfig(width=opts.width, height=opts.height, fps=opts.video_fps,
                                                       backend=opts.renderer))
    if opts.stills > 0:                    # evenly spaced frames as PNG (docs figures)

        for k, i in enumerate(np.linspace(0, len(frames) - 1, opts.stills).round().astype(int)):
            write_png(out_dir / f"still_{k}.png", frames[i])
    return write_video(out_dir / f"demo.{kind}", frames, opts.video_fps), backend


# ------------------------------------------------------------------------------------------------- CLI


def default_compile_cache() -> Path:
    """$JAX_COMPILATION_CACHE_DIR, else $XDG_CACHE_HOME/pomp-jax/jax (default ~/.cache/pomp-jax/jax)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pomp-jax" / "jax"

__all__ = ["DemoOptions", "DemoResult", "run_demo", "path_controls", "demo_controls", "make_demo_terrain",
           "DEFAULT_MODEL"]
