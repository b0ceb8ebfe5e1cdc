"""ONNX export of the kinematic module (encoder + the DDIM sampling chain) with jax2onnx.

jax2onnx needs Flax, so it lives in the optional ``export`` extra (``pip install "pomp-jax[export]"``) and is
imported only inside ``export_kinematic_onnx``; nothing else of ``pomp_jax`` imports it.

What is exported. ``kinematic_apply`` draws its noise from a JAX PRNG key inside the sampling loop; ONNX has
no threefry, so the exported graph takes the noise as inputs instead: ``sampler_fn(params, cfg, steps)`` is
``(x (B, d_x), gate_in (B, d_gate), z_T (B, K, d_y), noise (steps, B, K, d_y)) -> y (B, d_y)``: the
Ortho-MoE encoder, then the ``steps`` reverse DDIM / Analytic-DPM steps (unrolled; the per-step means and
standard deviations are the constants ``diffusion.sample`` uses, from ``step_coefficients`` and the
checkpoint's Gamma table), then the alpha blend of the K codes. ``sampler_noise(cfg, key, B, steps)``
draws exactly the normals ``kinematic_apply(..., key=key)`` draws, so ONNX(x, gate_in, *sampler_noise(key))
equals ``kinematic_apply(params, cfg, x, gate_in, key=key)`` (checked to 1e-4 by ``check_onnx`` and
``tests/test_export_onnx.py``). Weights are baked into the graph as initialisers.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pomp_jax.errors import PompInputError
from pomp_jax.kinematic import diffusion
from pomp_jax.kinematic.config import KinematicConfig
from pomp_jax.kinematic.denoiser import denoiser_apply
from pomp_jax.kinematic.moe import encoder_apply

INPUT_NAMES = ("x", "gate_in", "z_T", "noise")


def sampler_noise(cfg: KinematicConfig, key: jax.Array, batch: int, steps: int | None = None
                  ) -> tuple[jax.Array, jax.Array]:
    """(z_T (B, K, d_y), noise (steps, B, K, d_y)): the normals ``kinematic_apply(..., key=key)`` draws."""
    steps = cfg.sample_steps if steps is None else steps
    _, k_zt, k_chain = jax.random.split(key, 3)
    shape = (batch, cfg.n_experts, cfg.d_y)
    z_t = jax.random.normal(k_zt, shape, jnp.float32)
    noise = jnp.stack([jax.random.normal(k, shape, jnp.float32) for k in jax.random.split(k_chain, steps)])
    return z_t, noise


def sampler_fn(params: dict, cfg: KinematicConfig, steps: int | None = None):
    """The kinematic module as a function of its inputs and its noise (module doc); params are closed over."""
    steps = cfg.sample_steps if steps is None else steps
    co = diffusion.step_coefficients(cfg, steps)
    gamma = np.asarray(params["state"]["gamma"], np.float32)
    var = np.asarray(diffusion.reverse_variance(co, gamma[co["t"]], cfg.variance), np.float32)
    sd = np.where(co["s"] == 0, 0.0, np.sqrt(var)).astype(np.float32)
    ab_t = np.asarray(co["abar_t"], np.float32)
    ab_s = np.asarray(co["abar_s"], np.float32)
    lam2 = np.asarray(co["lam2"], np.float32)
    t_steps = [int(t) for t in co["t"]]

    def fn(x, gate_in, z_t, noise):
        w, alpha, _ = encoder_apply(params["encoder"], cfg, x, gate_in)
        z = z_t
        b = x.shape[0]
        for i, t in enumerate(t_steps):
            x0 = denoiser_apply(params["denoiser"], cfg, z, jnp.full((b,), t, jnp.int32), w)
            eps = (z - jnp.sqrt(ab_t[i]) * x0) / jnp.sqrt(1.0 - ab_t[i])
            mean = jnp.sqrt(ab_s[i]) * x0 + jnp.sqrt(jnp.maximum(1.0 - ab_s[i] - lam2[i], 0.0)) * eps
            z = mean + sd[i] * noise[i]
        return jnp.einsum("bk,bkd->bd", alpha, z)

    return fn


def export_kinematic_onnx(params: dict, cfg: KinematicConfig, path, *, batch: int = 1,
                          steps: int | None = None) -> Path:
    """Write the ONNX graph of ``sampler_fn`` for a fixed batch size to ``path``; returns the path."""
    try:
        from jax2onnx import to_onnx
    except ImportError:
        raise PompInputError('ONNX export needs the export extra: pip install "pomp-jax[export]" '
                             "(jax2onnx, onnx, onnxruntime; jax2onnx brings Flax)", field="export") from None
    steps = cfg.sample_steps if steps is None else steps
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    shapes = [(batch, cfg.d_x), (batch, cfg.d_gate), (batch, cfg.n_experts, cfg.d_y),
              (steps, batch, cfg.n_experts, cfg.d_y)]
    specs = [jax.ShapeDtypeStruct(s, jnp.float32) for s in shapes]
    to_onnx(sampler_fn(params, cfg, steps), specs, model_name="pomp_kinematic", input_names=list(INPUT_NAMES),
            output_names=["y"], return_mode="file", output_path=str(path))
    return path


def check_onnx(path, params: dict, cfg: KinematicConfig, *, batch: int = 1, steps: int | None = None,
               seed: int = 0, repeats: int = 50, threads: int = 1) -> dict:
    """Compare the ONNX graph (onnxruntime, CPU) with ``kinematic_apply`` on random inputs and time both.

    threads: onnxruntime intra-op threads (0: its default, one per core; on a busy 2-core machine one
    thread was 6x faster for batch 1). Returns {max_abs_diff, max_abs_y, onnx_ms (median per call), jax_ms
    (median per jitted call), ...}."""
    import onnxruntime as ort

    from pomp_jax.kinematic.model import kinematic_apply

    steps = cfg.sample_steps if steps is None else steps
    kx, kg, kn = jax.random.split(jax.random.PRNGKey(seed), 3)
    x = jax.random.normal(kx, (batch, cfg.d_x), jnp.float32)
    g = jax.random.normal(kg, (batch, cfg.d_gate), jnp.float32)
    z_t, noise = sampler_noise(cfg, kn, batch, steps)
    apply = jax.jit(lambda p, x, g, k: kinematic_apply(p, cfg, x, g, key=k, steps=steps))
    y_jax = np.asarray(apply(params, x, g, kn))
    so = ort.SessionOptions()
    so.log_severity_level = 3                        # no warnings about folded constants
    so.intra_op_num_threads = int(threads)
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    feed = {n: np.asarray(v, np.float32) for n, v in zip(INPUT_NAMES, (x, g, z_t, noise))}
    y_onnx = sess.run(None, feed)[0]
    if y_onnx.shape != y_jax.shape:
        raise PompInputError(f"ONNX output shape {y_onnx.shape}, JAX {y_jax.shape}", path=path)

    def timed(f) -> float:
        f()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            ts.append((time.perf_counter() - t0) * 1e3)
        return float(np.median(ts))

    return {"max_abs_diff": float(np.abs(y_onnx - y_jax).max()), "max_abs_y": float(np.abs(y_jax).max()),
            "batch": batch, "steps": steps, "onnx_ms": timed(lambda: sess.run(None, feed)),
            "jax_ms": timed(lambda: jax.block_until_ready(apply(params, x, g, kn))),
            "onnx_threads": int(threads), "onnxruntime": ort.__version__, "file_mb": _size_mb(path)}


def _size_mb(path) -> float:
    """Size of the graph and its external-data files (jax2onnx writes large weights to ``NAME.data``)."""
    p = Path(path)
    return sum(f.stat().st_size for f in p.parent.glob(p.name + "*") if f.is_file()) / 1e6


__all__ = ["sampler_noise", "sampler_fn", "export_kinematic_onnx", "check_onnx", "INPUT_NAMES"]
