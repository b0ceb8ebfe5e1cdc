"""Phase encoding module (POMP section 3.4): periodic autoencoder, aligned-PAE training, windows.

See docs/phase.md for the architecture, the paper mapping and the choices made where the paper is silent.
Training windows in ``phase.data``, model files in ``phase.io``, the two training stages in ``phase.train``,
the phase slots of a dataset in ``phase.dataset_phase``, validation measures in ``phase.evaluate``; the
commands `pomp train-pae [--align]` and `pomp phase` in ``pomp_jax.phase.cli``.
"""

from pomp_jax.phase.fft import bin_frequencies, fft_parameters
from pomp_jax.phase.io import load_model, save_model
from pomp_jax.phase.losses import init_aligned, make_align_loss, make_pae_loss, mocap_amplitudes
from pomp_jax.phase.pae import (PAEConfig, pae_apply, pae_decode, pae_encode, pae_init, parameterised_latent,
                                phase_encoding)
from pomp_jax.phase.window import (InferenceWindowConfig, clip_phase_features, denormalise, encode_frames,
                                   inference_window, normalise, phase_variables, velocity_stats, velocity_windows)

__all__ = [
    "PAEConfig", "pae_init", "pae_apply", "pae_encode", "pae_decode", "parameterised_latent", "phase_encoding",
    "fft_parameters", "bin_frequencies",
    "make_pae_loss", "make_align_loss", "mocap_amplitudes", "init_aligned", "save_model", "load_model",
    "velocity_windows", "velocity_stats", "normalise", "denormalise", "InferenceWindowConfig",
    "inference_window", "phase_variables", "encode_frames", "clip_phase_features",
]
