"""Validation measures of a trained PAE on a prepared dataset (used by experiments/fig5_phase.py and
experiments/phase_align_gap.py; numbers in docs/phase.md).

- ``reconstruction_error``: eq. (6) MSE on a split, against the zero predictor (the normalised windows'
  mean square, about 1), and as an RMS velocity error in m/s.
- ``foot_cycle_frequencies``: gait-cycle frequency of each foot from the ``contacts`` array (contact onsets
  per second: a foot touches down once per gait cycle; the step frequency is twice that).
- ``clip_phase_parameters``: a, f, b, s of every frame's window of a clip.
- ``phase_sign_fraction``: fraction of frames whose phase change has the expected sign (the paper's
  a sin(2 pi (f t - s)) makes s fall as time advances).
- ``amplitude_gap``: mean |a(sim window) - a^k(mocap window)| of the stage-1 encoder (before alignment) and
  of the aligned-PAE (after), on the same frames.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
from scipy.ndimage import binary_closing, binary_opening

from pomp_jax.errors import PompInputError, check_shape
from pomp_jax.phase.losses import mocap_amplitudes
from pomp_jax.phase.pae import PAEConfig, Params, pae_apply
from pomp_jax.phase.window import encode_frames, normalise, velocity_windows

_LEFT = re.compile(r"(left|(^|[_.\s])l([_.\s]|$)|^l(?=[A-Z]))", re.IGNORECASE)
_RIGHT = re.compile(r"(right|(^|[_.\s])r([_.\s]|$)|^r(?=[A-Z]))", re.IGNORECASE)


_recon_full = jax.jit(lambda p, cfg, x: pae_apply(p, cfg, x)["reconstruction"], static_argnums=1)


def reconstruction_error(params: Params, cfg: PAEConfig, src, stats: dict, batch_size: int = 512) -> dict:
    """Over every window of ``src`` (a ``phase.data.WindowSource`` with key "x", normalised):
    mse (normalised units, eq. 6), zero_mse (mean square of the windows: the error of predicting zeros),
    rms_mps (root mean square velocity error after undoing the normalisation), windows."""
    tot, zero, phys, n = 0.0, 0.0, 0.0, 0
    std2 = np.asarray(stats["std"], np.float64) ** 2
    for _, b in src.batches(batch_size):
        x = b["x"]
        out = np.asarray(_recon_full(params, cfg, jnp.asarray(x)))
        err = out - x
        tot += float(np.sum(err * err))
        zero += float(np.sum(x.astype(np.float64) ** 2))
        phys += float(np.sum((err.astype(np.float64) ** 2) * std2))
        n += x.shape[0] * x.shape[1] * x.shape[2]
    return {"mse": tot / n, "zero_mse": zero / n, "rms_mps": float(np.sqrt(phys / n)), "windows": len(src)}



def foot_sides(names: list[str]) -> list[str]:
    """'L' / 'R' / '?' for each foot joint name (Foot_L, LeftFoot, l_ankle, RToe ...)."""
    out = []
    for n in names:
        left, right = bool(_LEFT.search(n)), bool(_RIGHT.search(n))
        out.append("L" if left and not right else "R" if right and not left else "?")
    return out


def _debounce(c: np.ndarray, frames: int) -> np.ndarray:
    """Remove contact / flight runs shorter than ``frames`` (morphological opening then closing)."""
    if frames < 2:
        return c
    s = np.ones(frames, bool)
    return binary_closing(binary_opening(c, s), s)


def onset_rate(contact: np.ndarray, fps: float) -> float | None:
    """Touch-downs per second of one boolean contact track (F,): (onsets - 1) / time from first to last
    onset, so partial cycles at the clip ends do not bias it; None with fewer than two onsets."""
    c = np.asarray(contact, bool)
    onsets = np.flatnonzero(c[1:] & ~c[:-1]) + 1
    if len(onsets) < 2:
        return None
    return float((len(onsets) - 1) * fps / (onsets[-1] - onsets[0]))


def foot_cycle_frequencies(contacts: np.ndarray, sides: list[str], fps: float,
                           debounce_seconds: float = 0.05) -> dict[str, float | None]:
    """Gait-cycle frequency (Hz) of each side from contacts (F, K) of K foot joints (a side is in contact
    when any of its joints is), after removing runs shorter than ``debounce_seconds``."""
    c = np.asarray(contacts) > 0.5
    check_shape("contacts", c, (None, len(sides)))
    k = max(1, int(round(debounce_seconds * fps)))
    out = {}
    for side in ("L", "R"):
        cols = [i for i, s in enumerate(sides) if s == side]
        out[side] = onset_rate(_debounce(c[:, cols].any(1), k), fps) if cols else None
    return out


def clip_phase_parameters(params: Params, cfg: PAEConfig, stats: dict, velocities: np.ndarray,
                          batch_size: int = 1024) -> dict[str, np.ndarray]:
    """{a, f, b, s}: (F, C) of the window centred on every frame of a clip (F, J, 3)."""
    w = normalise(velocity_windows(np.asarray(velocities, np.float32), cfg.fps, cfg.window_seconds), stats)
    return encode_frames(params, cfg, np.asarray(w, np.float32), batch_size)


def phase_sign_fraction(s: np.ndarray, sign: float = -1.0) -> float:
    """Fraction of frame-to-frame phase changes (wrapped to [-1/2, 1/2) cycles) with the given sign: (F,)."""
    d = np.mod(np.diff(np.asarray(s, np.float64)) + 0.5, 1.0) - 0.5
    return float(np.mean(np.sign(d) == np.sign(sign))) if len(d) else float("nan")


def amplitude_gap(stage1: Params, aligned: Params, cfg: PAEConfig, src, batch_size: int = 512) -> dict:
    """On a WindowSource with keys "sim" and "mocap" (normalised by the stage-1 stats): mean |a_sim - a^k|
    per channel with the stage-1 encoder on the sim window ('before') and the aligned-PAE ('after'),
    a^k = stage-1 amplitudes of the mocap window; also the mean a^k for scale."""
    if not {"sim", "mocap"} <= set(src.keys):
        raise PompInputError(f"source needs keys sim and mocap, has {src.keys}", field="src")
    before, after, ref, n = 0.0, 0.0, 0.0, 0
    for _, b in src.batches(batch_size):
        a_k = mocap_amplitudes(stage1, cfg, b["mocap"], batch_size)
        a_b = mocap_amplitudes(stage1, cfg, b["sim"], batch_size)
        a_a = mocap_amplitudes(aligned, cfg, b["sim"], batch_size)
        before = before + np.abs(a_b - a_k).sum(0)
        after = after + np.abs(a_a - a_k).sum(0)
        ref = ref + a_k.sum(0)
        n += len(a_k)
    return {"before": (before / n).tolist(), "after": (after / n).tolist(), "mocap_amplitude": (ref / n).tolist(),
            "before_mean": float(np.mean(before / n)), "after_mean": float(np.mean(after / n)), "frames": n}


__all__ = ["reconstruction_error", "foot_sides", "onset_rate", "foot_cycle_frequencies", "clip_phase_parameters",
           "phase_sign_fraction", "amplitude_gap"]
