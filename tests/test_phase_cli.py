"""`pomp train-pae` / `pomp train-pae --align` / `pomp phase` end to end on a tiny synthetic prepared dataset.

Five synthetic walking clips (30 fps, 2.5 s, 19 joints) prepared at 30 fps, so a 2 s window is 61 frames; the
small PAE config, 2 epochs, a stride: a few seconds per training run on the loaded CPU.
"""

from __future__ import annotations

import hashlib

import jax
import numpy as np
import pytest

from pomp_jax.cli import main
from pomp_jax.errors import PompInputError
from pomp_jax.motion.bvh import write_bvh
from pomp_jax.motion.dataset import PrepareConfig, PreparedDataset, prepare, split_of
from pomp_jax.motion.synthetic import synthetic_walk
from pomp_jax.phase import cli as phase_cli
from pomp_jax.phase import data as phase_data
from pomp_jax.phase.io import load_model
from pomp_jax.phase.window import velocity_windows

FPS = 30.0
TRAIN = ["--config", "small", "--epochs", "2", "--stride", "3", "--batch-size", "16", "--lr", "3e-3",
         "--no-progress"]


def _names() -> list[str]:
    """Clip names giving three train, one val and one test clip under the default split."""
    want = {"train": 3, "val": 1, "test": 1}
    out = []
    for i in range(200):
        n = f"walk_normal_{i:03d}"
        s = split_of(n, PrepareConfig().split)
        if want[s] > 0:
            want[s] -= 1
            out.append(n)
    assert not any(want.values())
    return out


def _prepare(tmp: "Path") -> "Path":
    src = tmp / "src"
    src.mkdir()
    for i, n in enumerate(_names()):
        write_bvh(src / f"{n}.bvh", synthetic_walk(seconds=2.5, fps=FPS, speed_mps=1.0 + 0.15 * i,
                                                   step_hz=0.8 + 0.1 * i, name=n))
    prepare(src, tmp / "ds", PrepareConfig(target_fps=FPS), progress=False)
    return tmp / "ds"


def _leaves(params) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(params)]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A prepared dataset with a stage-1 model trained by `pomp train-pae DATASET` in its models/ folder."""
    ds = _prepare(tmp_path_factory.mktemp("phase_cli"))
    assert main(["train-pae", str(ds), *TRAIN]) == 0
    return ds


def test_window_source_matches_velocity_windows(trained):
    ds = PreparedDataset(trained)
    params, cfg, stats, _ = load_model(trained / "models" / "pae.npz")
    src = phase_data.dataset_source(ds, cfg, stats, "train", stride=4)
    names = ds.clip_names("train")
    assert len(src) == sum(len(range(0, ds.manifest["clips"][n]["frames"], 4)) for n in names)
    idx = np.array([0, 1, len(src) // 2, len(src) - 1])
    got = src.take(idx)["x"]
    for row, i in zip(got, idx):
        v = ds.clip(names[src.clip_id[i]], ["velocities"])["velocities"]
        want = velocity_windows(v, FPS, cfg.window_seconds, frames=[src.frame[i]])[0]
        np.testing.assert_allclose(row, (want - stats["mean"]) / stats["std"], rtol=1e-5, atol=1e-5)
    assert got.shape == (4, 61, 57)


def test_train_pae_writes_model_in_dataset(trained):
    path = trained / "models" / "pae.npz"
    params, cfg, stats, meta = load_model(path)
    assert cfg.num_frames == 61 and cfg.kernel_size == 9                  # small config at 30 fps
    assert len(meta["history"]) == 2 and meta["run"]["stride"] == 3
    h = meta["history"]
    assert np.isfinite(h[-1]["val_loss"]) and h[-1]["train_loss"] < h[0]["train_loss"] * 1.5
    assert (trained / "models" / "pae.train.npz").exists()
    # the paper's optimiser settings are the defaults
    assert meta["run"]["weight_decay"] == 1e-4 and meta["run"]["lr"] == 3e-3


def test_resume_after_interruption_gives_identical_parameters(trained, tmp_path, monkeypatch):
    out = tmp_path / "resumed.npz"
    calls = {"n": 0}
    real_take = phase_data.WindowSource.take

    def interrupting_take(self, indices):
        calls["n"] += 1
        if calls["n"] == 4:                       # mid first epoch (4 training steps per epoch here)
            raise KeyboardInterrupt
        return real_take(self, indices)

    monkeypatch.setattr(phase_data.WindowSource, "take", interrupting_take)
    with pytest.raises(KeyboardInterrupt):
        main(["train-pae", str(trained), *TRAIN, "--out", str(out)])
    assert out.with_suffix(".train.npz").exists() and not out.exists()
    monkeypatch.setattr(phase_data.WindowSource, "take", real_take)
    assert main(["train-pae", str(trained), *TRAIN, "--out", str(out)]) == 0
    a, _, _, _ = load_model(trained / "models" / "pae.npz")
    b, _, _, _ = load_model(out)
    for x, y in zip(_leaves(a), _leaves(b)):
        np.testing.assert_array_equal(x, y)
    # a checkpoint of another run (different seed) is not resumed silently
    with pytest.raises(PompInputError, match="different run"):
        phase_cli.cmd_train_pae(phase_cli_args(["train-pae", str(trained), *TRAIN, "--out", str(out),
                                                "--seed", "1"]))


def phase_cli_args(argv: list[str]):
    from pomp_jax.cli import build_parser
    return build_parser(argv[0]).parse_args(argv)


def test_missing_sim_slot_and_missing_model_errors(trained, tmp_path, capsys):
    assert main(["train-pae", str(trained), "--align", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "sim_velocities" in err and "pomp simulate DATASET" in err
    empty = _prepare(tmp_path)
    assert main(["phase", str(empty), "--no-progress"]) == 2
    assert "pomp train-pae DATASET" in capsys.readouterr().err


def test_align_then_phase_writes_slots(trained, tmp_path):
    import shutil

    ds_path = tmp_path / "ds"
    shutil.copytree(trained, ds_path)
    ds = PreparedDataset(ds_path)
    rng = np.random.default_rng(0)
    for n in ds.clip_names():
        v = ds.clip(n, ["velocities"])["velocities"]
        failed = np.zeros(len(v), bool)
        failed[-3:] = True
        ds.write_arrays(n, {"sim_velocities": (v + 0.05 * rng.standard_normal(v.shape)).astype(np.float32),
                            "sim_failed": failed})
    stage1_before = _leaves(load_model(ds_path / "models" / "pae.npz")[0])
    assert main(["train-pae", str(ds_path), "--align", *TRAIN]) == 0
    aligned, cfg, _, meta = load_model(ds_path / "models" / "pae_aligned.npz")
    assert meta["aligned"] and len(meta["history"]) == 2 and np.isfinite(meta["history"][-1]["amplitude"])
    assert any(not np.array_equal(x, y) for x, y in zip(stage1_before, _leaves(aligned)))
    for x, y in zip(stage1_before, _leaves(load_model(ds_path / "models" / "pae.npz")[0])):
        np.testing.assert_array_equal(x, y)                               # stage 1 is left untouched

    assert main(["phase", str(ds_path), "--no-progress"]) == 0
    ds = PreparedDataset(ds_path)
    stage = ds.manifest["stages"]["phase"]
    model_file = ds_path / "models" / "pae_aligned.npz"
    assert stage["aligned"] and stage["model_sha256"] == hashlib.sha256(model_file.read_bytes()).hexdigest()
    assert stage["complete"] and sorted(stage["clips_done"]) == ds.clip_names()
    C, S = cfg.latent_channels, cfg.trajectory_samples
    for n in ds.clip_names():
        c = ds.clip(n, ["phase_input", "phase_output", "positions"])
        F = len(c["positions"])
        assert c["phase_input"].shape == (F, 2 * C * S) == (F, 130)
        assert c["phase_output"].shape == (F, 5 * C * (S // 2 + 1)) == (F, 175)
        assert np.isfinite(c["phase_input"]).all() and np.abs(c["phase_input"]).max() > 0
    # a rerun with the same model skips every clip (files untouched)
    files = sorted((ds_path / "clips").iterdir())
    before = [p.stat().st_mtime_ns for p in files]
    assert main(["phase", str(ds_path), "--no-progress"]) == 0
    assert before == [p.stat().st_mtime_ns for p in files]
    # another model (stage 1) rewrites them
    assert main(["phase", str(ds_path), "--model", str(ds_path / "models" / "pae.npz"), "--split", "test",
                 "--no-progress"]) == 0
    st = PreparedDataset(ds_path).manifest["stages"]["phase"]
    assert not st["aligned"] and st["clips_done"] == ds.clip_names("test") and not st["complete"]
    # the alignment-gap experiment runs on the synthetic sim slot: before = stage-1 encoder on sim windows,
    # after = aligned-PAE, trained to pull a(sim) onto a^k(mocap)
    gap = _load_script("phase_align_gap").main([str(ds_path), "--split", "train", "--stride", "2"])
    assert len(gap["before"]) == C and gap["frames"] > 0
    assert gap["after_mean"] < gap["before_mean"], gap


def _load_script(name: str):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_contact_frequency_and_phase_sign_measures():
    from pomp_jax.phase.evaluate import foot_cycle_frequencies, foot_sides, onset_rate, phase_sign_fraction

    fps, hz = 60.0, 1.25
    t = np.arange(int(4 * fps)) / fps
    left = np.sin(2 * np.pi * hz * t) > -0.2                         # one touch-down per cycle
    right = np.sin(2 * np.pi * hz * t + np.pi) > -0.2
    left[50] = ~left[50]                                             # a one-frame flicker is ignored
    contacts = np.stack([left, left, right, right], 1).astype(np.float32)
    sides = foot_sides(["Foot_L", "Toes_L", "RightFoot", "r_toe"])
    assert sides == ["L", "L", "R", "R"]
    f = foot_cycle_frequencies(contacts, sides, fps)
    assert f["L"] == pytest.approx(hz, rel=0.02) and f["R"] == pytest.approx(hz, rel=0.02)
    assert onset_rate(np.zeros(100, bool), fps) is None
    s = -hz * t                                                        # s(t) = s0 - f t, wrapped below
    assert phase_sign_fraction(np.mod(s, 1.0)) == 1.0
    assert phase_sign_fraction(np.mod(-s, 1.0)) == 0.0
