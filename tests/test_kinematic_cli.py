"""`pomp train`: POMP / PFNN on a tiny synthetic prepared dataset, checkpoint contents, exact resume, the
missing-phase error, and a tiny POMP overfitting a few real Bandai-Namco frames."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from conftest import first_tar_members, persistent_xla_cache
from test_kinematic_data import make_dataset, pick_names  # noqa: E402  (rootdir-relative, as sim_helpers)

from pomp_jax import checkpoint
from pomp_jax.errors import PompInputError
from pomp_jax.kinematic import data as kd
from pomp_jax.kinematic.io import load_model
from pomp_jax.kinematic.train import TrainOptions, train_model

TINY = (("gate_hidden", (8,)), ("expert_hidden", 16), ("d_w", 16), ("den_hidden", 16), ("time_dim", 8),
        ("n_diffusion", 10), ("train_steps", 1), ("sample_steps", 1), ("n_experts", 4))




@pytest.fixture(scope="module", autouse=True)
def compile_cache(tmp_path_factory):
    """A fresh persistent XLA cache for this file: the repeated trainings (resume test) compile the same
    programs, and XLA compiles dominate these tiny runs."""
    with persistent_xla_cache(tmp_path_factory.mktemp("xla-cache")):
        yield


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    # 5 phase channels: the same layout as a --no-phase run on the same names (shared compiled programs)
    return make_dataset(tmp_path_factory.mktemp("kcli"), pick_names(2, 1), seconds=2.5, channels=5)


def _opts(**kw):
    base = dict(model="pomp", epochs=2, batch_size=32, model_changes=TINY, progress=False, gamma_frames=64,
                checkpoint_every_steps=0)
    base.update(kw)
    return TrainOptions(**base)


def test_train_pomp_writes_a_complete_checkpoint_and_resumes_exactly(ds, tmp_path):
    logs = []
    a = train_model(ds.path, tmp_path / "a.npz", _opts(), log=logs.append)
    text = "\n".join(logs)
    assert "trainable parameters" in text and "Gamma re-estimated" in text
    assert len(a["history"]) == 2 and all(r["val_loss"] is not None for r in a["history"])
    assert np.isfinite([r["val_loss"] for r in a["history"]]).all()
    meta = checkpoint.load_meta(tmp_path / "a.npz")
    for k in ("model_config", "layout", "normalisation", "pairs", "global_step", "history", "gamma"):
        assert k in meta, k
    assert meta["pairs"]["phase"] == "pae" and meta["pairs"]["pose_source"] == "mocap"
    assert meta["n_params"] == a["n_params"] > 0
    params, cfg, m = load_model(tmp_path / "a.npz")
    assert cfg == a["cfg"] and m["layout"] == kd.layout_for(ds)
    np.testing.assert_array_equal(m["normalisation"]["x_std"], np.asarray(meta["normalisation"]["x_std"],
                                                                          np.float32))
    g = np.asarray(params["state"]["gamma"])                # the re-estimate (clipped to [0, 1]) is loaded
    assert np.array_equal(g, np.asarray(a["params"]["state"]["gamma"])) and ((g >= 0) & (g <= 1)).all()
    with np.load(tmp_path / "a.npz") as z:
        assert "inference/gamma" in z.files
    assert len(meta["gamma"]["raw"]) == len(meta["gamma"]["points"]) > 0
    assert np.isfinite(meta["gamma"]["raw"]).all() and meta["gamma"]["estimated_on_train_frames"] == min(64, meta["pairs"]["pairs"])

    # 1 epoch, then resume to 2 epochs == 2 epochs straight
    train_model(ds.path, tmp_path / "b.npz", _opts(epochs=1), log=lambda s: None)
    b = train_model(ds.path, tmp_path / "b.npz", _opts(epochs=2), log=lambda s: None)
    assert [r["step"] for r in b["history"]] == [r["step"] for r in a["history"]]
    for la, lb in zip(jax.tree_util.tree_leaves(a["params"]), jax.tree_util.tree_leaves(b["params"])):
        np.testing.assert_array_equal(np.asarray(la), np.asarray(lb))
    # a checkpoint of another model is refused, not silently resumed
    with pytest.raises(Exception, match="model"):
        train_model(ds.path, tmp_path / "b.npz", _opts(model="pfnn"), log=lambda s: None)


def test_cli_trains_pfnn_and_names_missing_phase(ds, tmp_path, capsys):
    from pomp_jax.cli import main

    rc = main(["train", str(ds.path), "--model", "pfnn", "--epochs", "1", "--batch-size", "32", "--no-progress"])
    out = ds.path / "models" / "pfnn-small.npz"                   # the default output path
    assert rc == 0 and out.exists()
    printed = capsys.readouterr().out
    assert "pfnn (small)" in printed and "epoch 1" in printed and "trainable parameters" in printed
    params, cfg, meta = load_model(out)
    assert meta["model"] == "pfnn" and meta["pairs"]["pfnn_phase"] == "pae" and cfg.hidden == 32
    assert meta["global_step"] == len(meta["history"]) * meta["steps_per_epoch"] > 0

    nophase = make_dataset(tmp_path / "np", pick_names(2, 1), seconds=2.5, phase=False)
    rc = main(["train", str(nophase.path), "--model", "pfnn", "--epochs", "1", "--out", str(tmp_path / "x.npz")])
    err = capsys.readouterr().err
    assert rc == 2 and "pomp phase" in err and "--no-phase" in err
    rc = main(["train", str(nophase.path), "--model", "pfnn", "--epochs", "1", "--no-phase", "--no-progress",
               "--batch-size", "32", "--out", str(tmp_path / "x.npz")])
    pairs = checkpoint.load_meta(tmp_path / "x.npz")["pairs"]
    assert rc == 0 and pairs["phase"] == "zeros" and pairs["pfnn_phase"] == "contacts"


def test_cli_loss_ablation_flags_reach_the_model_config():
    """``--diffusion-weight`` / ``--ortho-form`` (issue 24's training-time ablations) become model-config changes;
    PFNN, which has neither term, refuses them."""
    from pomp_jax.cli import build_parser
    from pomp_jax.kinematic.cli import options_from_args
    from pomp_jax.kinematic.train import model_config

    args = build_parser("train").parse_args(["train", "D", "--diffusion-weight", "0", "--ortho-form", "raw"])
    opts = options_from_args(args)
    assert opts.model_changes == (("diffusion_weight", 0.0), ("ortho_form", "raw"))
    assert options_from_args(build_parser("train").parse_args(["train", "D"])).model_changes == ()
    from pomp_jax.motion.layout import MotionLayout

    layout = MotionLayout(num_joints=5, num_colliders=4, phase_channels=2, n_gait=2, n_style=1)
    cfg = model_config("pomp", "small", layout, **dict(opts.model_changes))
    assert cfg.diffusion_weight == 0.0 and cfg.ortho_form == "raw"
    with pytest.raises(PompInputError, match="pfnn"):
        options_from_args(build_parser("train").parse_args(["train", "D", "--model", "pfnn", "--ortho-form", "raw"]))


@pytest.mark.realdata
def test_tiny_pomp_overfits_a_few_real_frames(data_root, tmp_path):
    from pomp_jax.kinematic.model import kinematic_init, make_eval_fn, make_loss_fn
    from pomp_jax.kinematic.train import model_config
    from pomp_jax.motion.dataset import PreparedDataset, prepare
    from pomp_jax.optim import OptimConfig
    from pomp_jax.training import TrainConfig, fit

    src = tmp_path / "src"
    src.mkdir()
    for name, blob in first_tar_members(data_root / "bandai-namco" / "bandai-namco-1.tar.xz", 2):
        (src / name).write_bytes(blob)
    prepare(src, tmp_path / "ds", progress=False)
    ds = PreparedDataset(tmp_path / "ds")
    split = ds.manifest["clips"][ds.clip_names()[0]]["split"]
    p = kd.build_pairs(ds, split, kd.PairsConfig(use_phase=False))
    idx = np.linspace(0, len(p) - 1, 64).round().astype(int)
    norm = kd.normalisation(p.x, p.y)
    x = kd.normalise(p.x[idx], norm["x_mean"], norm["x_std"])
    y = kd.normalise(p.y[idx], norm["y_mean"], norm["y_std"])
    cfg = model_config("pomp", "small", p.layout, dropout=0.0, **dict(TINY, expert_hidden=32, d_w=32))
    params = kinematic_init(jax.random.PRNGKey(0), cfg)
    data = {"x": x, "y": y}
    ev = jax.jit(make_eval_fn(cfg))
    before = float(ev(params, data))
    res = fit(make_loss_fn(cfg), params, data,
              TrainConfig(epochs=300, batch_size=64, progress=False,
                          optim=OptimConfig(lr=1e-2, weight_decay=0.0, first_period_epochs=1000)))
    after = float(ev(res.params, data))
    print(f"real-frame overfit: MSE {before:.3f} -> {after:.4f} (normalised units, 64 frames)")
    assert after < 0.1 * before and after < 0.1
