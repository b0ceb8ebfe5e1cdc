"""The ``pomp`` command: a registry of sub-commands, each the ``add_*_arguments`` / ``cmd_*`` pair of a command
module, imported (by name) only when selected. ``main`` sets the XLA flag batched MJX needs on a CPU
(``XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false``, docs/usage.md) before any sub-command
imports JAX, and picks ``MUJOCO_GL`` for the renderer when it is unset (``choose_gl_backend``)."""

from __future__ import annotations

import argparse
import ctypes.util
import glob
import importlib
import os
import shlex
import sys

from pomp_jax.errors import PompInputError


def _lazy(module: str, add: str, cmd: str):
    """Sub-command defined in another module, imported only when used or listed."""

    def add_args(p: argparse.ArgumentParser) -> None:
        getattr(importlib.import_module(module), add)(p)

    def run(args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(module), cmd)(args)

    return add_args, run


COMMANDS = {
    "prepare": (*_lazy("pomp_jax.motion.prepare_cli", "add_prepare_arguments", "cmd_prepare"),
                "turn BVH motion capture into the paper's motion variables"),
    "simulate": (*_lazy("pomp_jax.sim.replay", "add_simulate_arguments", "cmd_simulate"),
                 "replay every prepared clip through the simulator and store simulated poses and impulses"),
    "terrain": (*_lazy("pomp_jax.sim.terrain_cli", "add_terrain_arguments", "cmd_terrain"),
                "lay procedural terrains under the flat clips (--config) or fit terrain patches to them (--fit)"),
    "train-pae": (*_lazy("pomp_jax.phase.cli", "add_train_pae_arguments", "cmd_train_pae"),
                  "train the periodic autoencoder (or, with --align, the aligned-PAE) on a prepared dataset"),
    "phase": (*_lazy("pomp_jax.phase.cli", "add_phase_arguments", "cmd_phase"),
              "write the phase features of every frame into a prepared dataset"),
    "train": (*_lazy("pomp_jax.kinematic.cli", "add_train_arguments", "cmd_train"),
              "train the kinematic module (POMP, POMP-MoE) or the PFNN baseline on a prepared dataset"),
    "pipeline": (*_lazy("pomp_jax.pipeline", "add_pipeline_arguments", "cmd_pipeline"),
                 "run every stage from raw BVH files to a trained model (prepare ... train), skipping done ones"),
    "pack": (*_lazy("pomp_jax.pack_cli", "add_pack_arguments", "cmd_pack"),
             "make a model folder for pomp demo --model from a pomp pipeline dataset (model.json written by code)"),
    "demo": (*_lazy("pomp_jax.demo_cli", "add_demo_arguments", "cmd_demo"),
             "a character walks and runs along a path over generated terrain, is bumped; writes BVH, video, metrics"),
    "fmd-encoder": (*_lazy("pomp_jax.eval.fmd_cli", "add_fmd_encoder_arguments", "cmd_fmd_encoder"),
                    "train the motion encoder whose features FMD compares"),
    "eval": (*_lazy("pomp_jax.eval.cli", "add_eval_arguments", "cmd_eval"),
             "generate motion for a split's clip controls and report FMD, foot skating, penetration, runtime"),
}


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    """The parser; only the ``selected`` sub-command's arguments are built (its module is imported then)."""
    p = argparse.ArgumentParser(prog="pomp", description="POMP in JAX: data, simulation, training, demo.")
    sub = p.add_subparsers(dest="command", required=True)
    for name, (add_args, fn, help_text) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        if name == selected:
            add_args(sp)
        sp.set_defaults(func=fn, run_command=main)     # pipeline chains sub-commands through main
    return p


XLA_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


def set_xla_flags() -> None:
    """Add the flag without which ``jit(vmap(scan(mjx.step)))`` froze on a CPU to ``XLA_FLAGS`` (unless set)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " " + XLA_FLAG).strip()


def choose_gl_backend() -> str | None:
    """``MUJOCO_GL`` for MuJoCo's offscreen renderer when unset: ``egl`` where a GPU render node exists, else
    ``osmesa`` where Mesa's OSMesa library is installed, else ``egl`` where only a (software) ``libEGL`` is,
    else unset (the renderer then fails to make a context and ``pomp demo`` draws the matplotlib skeleton
    view). Must run before ``mujoco`` is imported. Returns the value in effect."""
    if "MUJOCO_GL" not in os.environ:
        if glob.glob("/dev/dri/renderD*") or os.path.exists("/dev/nvidia0"):
            os.environ["MUJOCO_GL"] = "egl"
        elif ctypes.util.find_library("OSMesa"):
            os.environ["MUJOCO_GL"] = "osmesa"
            os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        elif ctypes.util.find_library("EGL"):
            os.environ["MUJOCO_GL"] = "egl"
    return os.environ.get("MUJOCO_GL")


def main(argv: list[str] | None = None) -> int:
    set_xla_flags()
    choose_gl_backend()
    argv = sys.argv[1:] if argv is None else list(argv)
    selected = next((a for a in argv if a in COMMANDS), None)
    args = build_parser(selected).parse_args(argv)
    args.command_line = "pomp " + shlex.join(argv)          # recorded by the stages that write provenance
    try:
        return int(args.func(args) or 0)
    except PompInputError as e:
        print(f"pomp {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
