"""Videos of simulated characters: MuJoCo's offscreen renderer, or a matplotlib skeleton view without GL.

``render_frames(scene, config)`` returns RGB frames (N, H, W, 3) uint8 and the backend that made them:

- ``"mujoco"``: ``mujoco.Renderer`` on the simulator's own C model (the character's colliders on the
  terrain heightfield or plane), one ``MjData`` per character; characters after the first are added to the
  scene with ``mjv_addGeoms`` and tinted. Needs an OpenGL platform: set ``MUJOCO_GL=egl`` (headless EGL;
  Mesa's software EGL works on a CPU-only machine) or ``osmesa`` BEFORE ``mujoco`` is first imported
  (the ``pomp`` entry point picks one when the variable is unset: ``cli.choose_gl_backend``). Where no GL context can be made the
  ``"auto"`` backend falls back to:
- ``"matplotlib"``: a 3D stick figure (bones from the skeleton's parents) over the terrain surface.

The camera follows the (smoothed) mean root position of the characters. ``write_video(path, frames, fps)``
writes ``.gif`` with pillow (a core dependency through matplotlib) and ``.mp4`` with imageio + imageio-ffmpeg
(the ``video`` extra: ``pip install "pomp-jax[video]"``). Coordinates in: canonical (metres, Y up, +Z
forward); MuJoCo's world is the canonical one rotated by ``sim.character.C2M``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import PompInputError, check_shape
from pomp_jax.motion.skeleton import ancestors
from pomp_jax.sim.character import C2M
from pomp_jax.sim.terrain import height_at

BACKENDS = ("auto", "mujoco", "matplotlib")
TINTS = ((0.85, 0.45, 0.25), (0.25, 0.55, 0.85), (0.35, 0.75, 0.35), (0.8, 0.7, 0.2), (0.65, 0.35, 0.75))


@dataclass(frozen=True)
class VideoConfig:
    """width, height pixels; fps of the video (animation frames are subsampled to it); backend (``BACKENDS``);
    camera distance (m), azimuth and elevation (degrees; azimuth 0 looks along canonical +Z from behind);
    MuJoCo only: shadows and multisampling ``samples`` (off by default: with software GL, Mesa llvmpipe,
    they cost 5-10x: 0.31 s vs 0.03 s a 640x360 frame over a 201 x 201 heightfield on this CPU)."""

    width: int = 640
    height: int = 360
    fps: float = 30.0
    backend: str = "auto"
    distance: float = 4.5
    azimuth: float = 60.0
    elevation: float = -15.0
    shadows: bool = False
    samples: int = 0

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise PompInputError(f"backend={self.backend!r}; expected one of {BACKENDS}", field="backend")
        if self.width < 16 or self.height < 16 or not self.fps > 0:
            raise PompInputError(f"video {self.width}x{self.height} at {self.fps} fps; expected >= 16 pixels "
                                 "and fps > 0", field="video")


@dataclass(frozen=True)
class RenderScene:
    """What to draw. positions (B, F, J, 3) world joints (canonical, m); parents (J,); fps of the animation;
    root: joint the camera follows; qpos (B, F, nq) and mj_model for the MuJoCo backend (or None);
    terrain: ``sim.terrain.Terrain`` or None (flat ground)."""

    positions: np.ndarray
    parents: tuple[int, ...]
    fps: float
    root: int = 0
    qpos: np.ndarray | None = None
    mj_model: object | None = None
    terrain: object | None = None


def frame_indices(num_frames: int, anim_fps: float, video_fps: float) -> np.ndarray:
    """Animation frames shown in a video at ``video_fps`` (every anim/video-th frame, at least every one)."""
    step = max(1, int(round(anim_fps / video_fps)))
    return np.arange(0, num_frames, step)


def _camera_track(positions: np.ndarray, root: int, frames: np.ndarray, fps: float) -> np.ndarray:
    """(N, 3) canonical look-at points: mean root over characters, smoothed over ~0.5 s, at chest height."""
    c = positions[:, :, root].mean(0)                                   # (F, 3)
    k = max(1, int(round(0.5 * fps)))
    pad = np.concatenate([np.repeat(c[:1], k, 0), c, np.repeat(c[-1:], k, 0)])
    ker = np.ones(2 * k + 1) / (2 * k + 1)
    sm = np.stack([np.convolve(pad[:, i], ker, mode="valid") for i in range(3)], -1)
    return sm[frames]


# -------------------------------------------------------------------------------------------- MuJoCo
def render_mujoco(scene: RenderScene, config: VideoConfig = VideoConfig()) -> np.ndarray:
    """RGB frames (N, H, W, 3) uint8 with ``mujoco.Renderer``; raises when no GL context can be created."""
    import mujoco


    if scene.qpos is None or scene.mj_model is None:
        raise PompInputError("the MuJoCo backend needs qpos and mj_model", field="qpos")
    m = scene.mj_model
    qpos = np.asarray(scene.qpos, np.float64)
    check_shape("qpos", qpos, (scene.positions.shape[0], scene.positions.shape[1], m.nq))
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), config.width)
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), config.height)
    tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    rgba = m.geom_rgba.copy()
    saved = (int(m.vis.quality.offsamples), m.vis.headlight.ambient.copy(), m.vis.headlight.diffuse.copy())
    m.vis.quality.offsamples = config.samples                 # software GL: multisampling and shadows are slow
    m.vis.headlight.ambient[:] = 0.35
    m.vis.headlight.diffuse[:] = 0.6
    m.geom_rgba[:] = (*TINTS[0], 1.0)
    if tid >= 0:
        m.geom_rgba[tid] = (0.55, 0.6, 0.52, 1.0)
    b = qpos.shape[0]
    frames = frame_indices(qpos.shape[1], scene.fps, config.fps)
    look = _camera_track(np.asarray(scene.positions), scene.root, frames, scene.fps) @ np.asarray(C2M).T
    datas = [mujoco.MjData(m) for _ in range(b)]
    opt = mujoco.MjvOption()
    pert = mujoco.MjvPerturb()
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = config.distance, config.azimuth + 180.0, config.elevation
    out = np.empty((len(frames), config.height, config.width, 3), np.uint8)
    try:
        with mujoco.Renderer(m, config.height, config.width) as r:
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = config.shadows
            r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            for n, f in enumerate(frames):
                for i, d in enumerate(datas):
                    d.qpos[:] = qpos[i, f]
                    mujoco.mj_kinematics(m, d)
                cam.lookat[:] = look[n] + np.array([0.0, 0.0, 0.1])
                r.update_scene(datas[0], camera=cam)
                for i in range(1, b):
                    start = r.scene.ngeom
                    mujoco.mjv_addGeoms(m, datas[i], opt, pert, mujoco.mjtCatBit.mjCAT_DYNAMIC, r.scene)
                    for g in range(start, r.scene.ngeom):
                        r.scene.geoms[g].rgba[:3] = TINTS[i % len(TINTS)]
                out[n] = r.render()
    finally:
        m.geom_rgba[:] = rgba
        m.vis.quality.offsamples = saved[0]
        m.vis.headlight.ambient[:], m.vis.headlight.diffuse[:] = saved[1], saved[2]
    return out


# ---------------------------------------------------------------------------------------- matplotlib
def skeleton_bones(parents: tuple[int, ...], root: int) -> list[tuple[int, int]]:
    """(joint, parent) pairs to draw: every bone except those ending at a joint above ``root`` (static parents
    such as Bandai's ``joint_Root``, which stay where the capture put them, not on the body)."""
    above = set(ancestors(parents, root))
    return [(j, p) for j, p in enumerate(parents) if p >= 0 and p not in above and j not in above]


def render_matplotlib(scene: RenderScene, config: VideoConfig = VideoConfig()) -> np.ndarray:
    """RGB frames (N, H, W, 3) uint8 of a 3D stick figure per character over the terrain (no GL needed)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    pos = np.asarray(scene.positions, np.float64)
    check_shape("positions", pos, (None, None, len(scene.parents), 3))
    frames = frame_indices(pos.shape[1], scene.fps, config.fps)
    look = _camera_track(pos, scene.root, frames, scene.fps)
    dpi = 100
    fig = plt.figure(figsize=(config.width / dpi, config.height / dpi), dpi=dpi)
    ax = fig.add_axes([0, 0, 1, 1], projection="3d")
    ax.set_box_aspect((1, 1, 0.5))
    ax.view_init(elev=-config.elevation, azim=config.azimuth - 90.0)
    half = 0.5 * config.distance
    # terrain over the whole region the characters cover (plotted once); canonical (x, z) -> plot (x, y)
    lo = pos[..., [0, 2]].reshape(-1, 2).min(0) - half - 1.0
    hi = pos[..., [0, 2]].reshape(-1, 2).max(0) + half + 1.0
    gx, gz = np.meshgrid(np.linspace(lo[0], hi[0], 48), np.linspace(lo[1], hi[1], 48), indexing="ij")
    if scene.terrain is None:
        gy = np.zeros_like(gx)
    else:

        gy = np.asarray(height_at(scene.terrain, jnp.asarray(np.stack([gx, gz], -1))), np.float64)
    ax.plot_surface(gx, gz, gy, color=(0.6, 0.65, 0.58), alpha=0.55, linewidth=0.2, edgecolor=(0.4, 0.45, 0.4),
                    shade=True)
    bones = skeleton_bones(scene.parents, scene.root)
    lines = [[ax.plot([], [], [], color=TINTS[i % len(TINTS)], lw=2.5, solid_capstyle="round")[0]
              for _ in bones] for i in range(pos.shape[0])]
    ax.set_axis_off()
    out = np.empty((len(frames), config.height, config.width, 3), np.uint8)
    try:
        for n, f in enumerate(frames):
            for i in range(pos.shape[0]):
                for line, (j, p) in zip(lines[i], bones):
                    a, c = pos[i, f, j], pos[i, f, p]
                    line.set_data_3d([a[0], c[0]], [a[2], c[2]], [a[1], c[1]])
            cx, cy, cz = look[n]
            ax.set_xlim(cx - half, cx + half)
            ax.set_ylim(cz - half, cz + half)
            ax.set_zlim(cy - 1.2, cy - 1.2 + half)
            fig.canvas.draw()
            buf = np.asarray(fig.canvas.buffer_rgba())
            out[n] = buf[: config.height, : config.width, :3]
    finally:
        plt.close(fig)
    return out


def render_frames(scene: RenderScene, config: VideoConfig = VideoConfig()) -> tuple[np.ndarray, str]:
    """(frames (N, H, W, 3) uint8, backend used). ``"auto"``: MuJoCo if a GL context works, else matplotlib."""
    if config.backend in ("auto", "mujoco") and scene.qpos is not None and scene.mj_model is not None:
        try:
            return render_mujoco(scene, config), "mujoco"
        except Exception as e:                       # no GL platform: mujoco raises FatalError / RuntimeError
            if config.backend == "mujoco":
                raise PompInputError(f"MuJoCo offscreen rendering failed ({type(e).__name__}: {e}); set "
                                     "MUJOCO_GL=egl or osmesa, or use the matplotlib backend",
                                     field="backend") from None
    elif config.backend == "mujoco":
        raise PompInputError("the MuJoCo backend needs simulated qpos (a rollout with dynamics)", field="backend")
    return render_matplotlib(scene, config), "matplotlib"


# ------------------------------------------------------------------------------------------- writers
def mp4_available() -> bool:
    """True when imageio and imageio-ffmpeg are installed (the ``video`` extra)."""
    try:
        import imageio.v2  # noqa: F401
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def write_video(path, frames: np.ndarray, fps: float) -> Path:
    """Write RGB frames (N, H, W, 3) uint8 to ``path``: .gif (pillow) or .mp4 (imageio-ffmpeg, H.264)."""
    path = Path(path)
    frames = np.asarray(frames)
    check_shape("frames", frames, (None, None, None, 3))
    if len(frames) == 0:
        raise PompInputError("no frames to write", path=path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        from PIL import Image

        imgs = [Image.fromarray(f).quantize(colors=128, method=Image.Quantize.MEDIANCUT) for f in frames]
        imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(round(1000.0 / fps)), loop=0,
                     optimize=False)
    elif suffix == ".mp4":
        if not mp4_available():
            raise PompInputError('MP4 needs imageio and imageio-ffmpeg: pip install "pomp-jax[video]" '
                                 "(or write a .gif)", path=path)
        import imageio.v2 as imageio

        h, w = frames.shape[1:3]
        frames = frames[:, : h - h % 2, : w - w % 2]              # yuv420p needs even sizes
        with imageio.get_writer(path, fps=fps, codec="libx264", quality=7, pixelformat="yuv420p",
                                macro_block_size=1) as wr:
            for f in frames:
                wr.append_data(np.ascontiguousarray(f))
    else:
        raise PompInputError(f"video file type {suffix!r}; expected .gif or .mp4", path=path)
    return path


def write_png(path, frame: np.ndarray) -> Path:
    """One RGB frame (H, W, 3) uint8 as PNG."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(frame, np.uint8)).save(path)
    return path


__all__ = ["VideoConfig", "RenderScene", "render_frames", "render_mujoco", "render_matplotlib", "write_video",
           "write_png", "mp4_available", "frame_indices", "BACKENDS"]
