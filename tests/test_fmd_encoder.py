"""FMD encoder: shapes, masks, input features, a tiny encoder separating two synthetic classes, and
``pomp fmd-encoder``."""

from __future__ import annotations

import numpy as np
import pytest

import jax
import jax.numpy as jnp

from pomp_jax.errors import DatasetError, PompInputError, ShapeError
from pomp_jax.eval import fmd_encoder as E
from pomp_jax.eval.fmd_train import accuracy, train_encoder
from pomp_jax.eval.metrics import fmd, parameter_count

TINY = E.FMDEncoderConfig(in_dim=6, heads=(2,), channels=(16, 16), kernel=3, embed_dim=8)
MULTI = E.FMDEncoderConfig(in_dim=6, heads=(2, 3), channels=(8,), kernel=3, embed_dim=4)


def _two_class_windows(rng, n, t=30, d=6, fps=30.0):
    """Class 0: slow sinusoids; class 1: fast sinusoids (same amplitude, random phase) plus noise."""
    labels = np.arange(n) % 2
    freq = np.where(labels == 0, 1.0, 3.0)[:, None, None]            # Hz
    phase = rng.uniform(0, 2 * np.pi, size=(n, 1, d))
    tt = (np.arange(t) / fps)[None, :, None]
    x = np.sin(2 * np.pi * freq * tt + phase) + 0.3 * rng.normal(size=(n, t, d))
    return jnp.asarray(x, jnp.float32), jnp.asarray(labels[:, None], jnp.int32)


def test_window_frames_is_seconds_times_fps():
    assert E.window_frames(60.0) == 60
    assert E.window_frames(30.0) == 30
    assert E.window_frames(120.0, 0.5) == 60
    with pytest.raises(PompInputError):
        E.window_frames(1.0, 1.0)


def test_config_validation():
    with pytest.raises(PompInputError):
        E.FMDEncoderConfig(in_dim=6, heads=(1,))
    with pytest.raises(PompInputError):
        E.FMDEncoderConfig(in_dim=6, heads=(3,), kernel=4)


def test_embedding_and_logit_shapes_masks_and_errors():
    params = E.init(jax.random.PRNGKey(0), MULTI)
    x = jax.random.normal(jax.random.PRNGKey(1), (6, 10, 6))
    mask = jnp.broadcast_to(jnp.arange(10)[None, :] < 6, (6, 10))
    emb, logits = E.apply(params, MULTI, x, mask)
    assert emb.shape == (6, MULTI.embed_dim)
    assert [lg.shape for lg in logits] == [(6, 2), (6, 3)]
    # Masked frames are zeroed before every conv, so whatever garbage follows frame 6 under the mask,
    # the embedding is the same; with an all-true mask it changes.
    y = x.at[:, 6:].set(1e3)
    e2, _ = E.apply(params, MULTI, y, mask)
    np.testing.assert_allclose(np.asarray(emb), np.asarray(e2), rtol=1e-5, atol=1e-5)
    e3, _ = E.apply(params, MULTI, y, jnp.ones((6, 10), bool))
    assert not np.allclose(np.asarray(e3), np.asarray(emb), atol=1e-3)
    with pytest.raises(ShapeError):
        E.embed(params, MULTI, jnp.zeros((4, 10, 5)))
    with pytest.raises(ShapeError):
        E.embed(params, MULTI, x, jnp.ones((6, 9), bool))
    # conv 3x6x8 + 8, ln 2x8, dense 8x4 + 4, heads 4x2+2 and 4x3+3, frozen norm 2x6
    n_expected = (3 * 6 * 8 + 8) + 2 * 8 + (8 * 4 + 4) + (4 * 2 + 2) + (4 * 3 + 3) + 2 * 6
    assert parameter_count(params) == n_expected


def test_root_frame_features_invariant_to_world_yaw_and_translation():
    rng = np.random.default_rng(0)
    t, j, fps = 12, 4, 30.0
    pos = rng.normal(size=(t, j, 3)).astype(np.float32)
    yaw = rng.uniform(-np.pi, np.pi, size=t).astype(np.float32)
    f1 = E.root_frame_features(jnp.asarray(pos), jnp.asarray(yaw), fps)
    assert f1.shape == (t, j * 6)
    # Rotate the whole world by 0.7 rad about +Y and shift it: features are unchanged.
    a = 0.7
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]], np.float32)
    pos2 = pos @ rot.T + np.array([3.0, 0.0, -2.0], np.float32)
    f2 = E.root_frame_features(jnp.asarray(pos2), jnp.asarray(yaw + a), fps)
    np.testing.assert_allclose(np.asarray(f1), np.asarray(f2), atol=1e-4)
    # Velocities are in m/s: a root moving at 1.5 m/s along its heading (+Z) shows vz = 1.5.
    lin = np.zeros((t, 1, 3), np.float32)
    lin[:, 0, 2] = 1.5 * np.arange(t) / fps
    f3 = E.root_frame_features(jnp.asarray(lin), jnp.zeros(t), fps)
    np.testing.assert_allclose(np.asarray(f3[:, 5]), 1.5, rtol=1e-4)
    # yaw convention: +pi/2 faces +X (rotating +Z by +pi/2 about +Y gives +X), so motion along +X is forward
    along_x = lin[..., [2, 1, 0]]
    f4 = E.root_frame_features(jnp.asarray(along_x), np.full(t, np.pi / 2), fps)
    np.testing.assert_allclose(np.asarray(f4[:, 3:6]), np.asarray(f3[:, 3:6]), atol=1e-5)


def test_normalization_stats_per_feature_with_a_std_floor():
    w = jnp.stack([jnp.arange(40, dtype=jnp.float32).reshape(4, 10), jnp.full((4, 10), 3.0)], axis=-1)
    mean, std = E.normalization_stats(w)
    assert mean.shape == (2,) and std.shape == (2,)
    np.testing.assert_allclose(np.asarray(mean), [19.5, 3.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(std), [np.std(np.arange(40)), 1e-3], rtol=1e-5)  # constant: the floor
    with pytest.raises(ShapeError):
        E.normalization_stats(w[0])


def test_tiny_encoder_separates_two_classes_and_fmd_sees_the_difference(tmp_path):
    rng = np.random.default_rng(0)
    x_train, y_train = _two_class_windows(rng, 256)
    x_test, y_test = _two_class_windows(rng, 200)
    mean, std = E.normalization_stats(x_train)
    params, hist = train_encoder(np.asarray(x_train), np.asarray(y_train), TINY, epochs=40, batch_size=64,
                                   learning_rate=3e-3, seed=0)
    assert len(hist) == 40 and hist[-1]["loss"] < 0.5 and hist[-1]["loss"] < hist[0]["loss"]
    emb, logits = E.apply(params, TINY, x_test)
    acc = float(jnp.mean(jnp.argmax(logits[0], -1) == y_test[:, 0]))
    assert acc > 0.9, acc
    # The frozen input statistics were neither trained nor decayed.
    np.testing.assert_array_equal(np.asarray(params["norm"]["mean"]), np.asarray(mean))
    np.testing.assert_array_equal(np.asarray(params["norm"]["std"]), np.asarray(std))
    # Embeddings: documented shape (N, embed_dim); batched embedding equals the one-call embedding.
    assert emb.shape == (200, TINY.embed_dim)
    emb_b = E.embed_in_batches(params, TINY, x_test, batch_size=128)
    np.testing.assert_allclose(np.asarray(emb_b), np.asarray(emb), rtol=1e-4, atol=1e-5)
    # FMD between the two classes' embeddings is far above FMD between two halves of one class.
    e0, e1 = emb[0::2], emb[1::2]            # labels alternate 0, 1 (see _two_class_windows)
    within = float(fmd(e0[:50], e0[50:]))
    between = float(fmd(e0[:50], e1[:50]))
    assert between > 5 * within, (between, within)
    # Parameters and config round-trip through the project checkpoint format.
    path = tmp_path / "fmd_encoder.npz"
    E.save_encoder(path, params, TINY, {"note": "tiny"})
    loaded, cfg, meta = E.load_encoder(path)
    assert cfg == TINY and meta["note"] == "tiny"
    assert accuracy(loaded, TINY, np.asarray(x_test), np.asarray(y_test))[0] == pytest.approx(acc)
    for a, b in zip(jax.tree_util.tree_leaves(loaded), jax.tree_util.tree_leaves(params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_unknown_labels_are_ignored():
    params = E.init(jax.random.PRNGKey(0), MULTI)
    x = jax.random.normal(jax.random.PRNGKey(1), (6, 10, 6))
    labels = jnp.array([[0, -1], [1, -1], [0, -1], [1, -1], [0, -1], [1, -1]])
    (loss, aux), grads = jax.jit(jax.value_and_grad(
        lambda p: E.loss_fn(p, MULTI, x, labels, train=False), has_aux=True))(params)
    _, logits = E.apply(params, MULTI, x, jnp.ones((6, 10), bool))
    ce0 = -jnp.mean(jax.nn.log_softmax(logits[0])[jnp.arange(6), labels[:, 0]])
    assert float(loss) == pytest.approx(float(ce0), rel=1e-5)
    assert float(aux["accuracy_1"]) == 0.0
    # Head 1 gets no gradient when all its labels are unknown; head 0 does.
    assert float(jnp.max(jnp.abs(grads["heads"][1]["w"]))) == 0.0
    assert float(jnp.max(jnp.abs(grads["heads"][0]["w"]))) > 0.0


class _FakeDataset:
    """Duck-typed stand-in for PreparedDataset: two clips at 20 fps, one too short for a window."""

    fps = 20.0

    def clip_names(self, split):
        return ["a", "b", "short"] if split == "train" else []

    def clip(self, name, keys):
        f = {"a": 50, "b": 30, "short": 10}[name]
        j = 2
        base = {"a": 0.0, "b": 100.0, "short": -1.0}[name]
        pos = base + np.arange(f * j * 3, dtype=np.float32).reshape(f, j, 3)
        return {"positions": pos, "velocities": -pos, "content": np.full(f, 1 if name == "a" else 0),
                "style": np.full(f, -1 if name == "b" else 2)}


def test_dataset_windows_cut_one_second_windows():
    x, y = E.dataset_windows(_FakeDataset(), "train", seconds=1.0, stride_seconds=0.5)
    # 1 s at 20 fps = 20 frames, stride 10: clip a (50 frames) -> starts 0, 10, 20, 30; b (30) -> 0, 10.
    assert x.shape == (6, 20, 12) and y.shape == (6, 2)
    assert y.tolist() == [[1, 2]] * 4 + [[0, -1]] * 2
    np.testing.assert_array_equal(x[1, 0, :6], np.arange(60, 66, dtype=np.float32))   # a, frame 10
    np.testing.assert_array_equal(x[1, 0, 6:], -np.arange(60, 66, dtype=np.float32))
    assert E.num_classes(y) == (2, 3)
    with pytest.raises(DatasetError):
        E.dataset_windows(_FakeDataset(), "val")


def _write_prepared_dataset(root, fps=20.0):
    """A minimal folder in the layout of pomp_jax.motion.dataset (manifest.json + clips/*.npz)."""
    import json

    rng = np.random.default_rng(0)
    clips = {}
    (root / "clips").mkdir(parents=True)
    for i in range(12):
        content = ["walk", "run"][i % 2]
        f = 60
        tt = np.arange(f)[:, None, None] / fps
        pos = np.sin(2 * np.pi * (1.0 if content == "walk" else 3.0) * tt + rng.uniform(0, 6, (1, 2, 3)))
        pos = (pos + 0.1 * rng.normal(size=(f, 2, 3))).astype(np.float32)
        # joint 0: a static scene node above the hips (Bandai's joint_Root): arbitrary root-frame position,
        # zero velocity; the encoder must leave it out
        pos = np.concatenate([rng.uniform(-3, 3, (f, 1, 3)).astype(np.float32), pos], axis=1)
        vel = (np.gradient(pos, axis=0) * fps).astype(np.float32)
        vel[:, 0] = 0.0
        name = f"{content}_normal_{i:03d}"
        np.savez(root / "clips" / f"{name}.npz", positions=pos, velocities=vel)
        clips[name] = {"file": f"clips/{name}.npz", "frames": f, "split": "val" if i >= 10 else "train",
                       "labels": {"content": content, "style": "normal"}}
    skeleton = {"names": ["joint_Root", "Hips", "Foot"], "parents": [-1, 0, 1],
                "offsets": [[0, 0, 0], [0, 0.9, -4.0], [0, -0.9, 0]]}
    manifest = {"format_version": 1, "prepare_config": {"target_fps": fps}, "clips": clips, "skeleton": skeleton,
                "vocab": {"content": ["run", "walk"], "style": ["normal"]}, "failures": {}, "stages": {}}
    (root / "manifest.json").write_text(json.dumps(manifest))


def test_pomp_fmd_encoder_trains_and_saves(tmp_path, capsys):
    from pomp_jax.cli import main

    ds = tmp_path / "ds"
    _write_prepared_dataset(ds)
    out = tmp_path / "enc.npz"
    assert main(["fmd-encoder", str(ds), str(out), "--epochs", "3", "--batch-size", "32", "--channels", "8",
                 "--kernel", "3", "--embed-dim", "4", "--stride-seconds", "0.25"]) == 0
    params, cfg, meta = E.load_encoder(out)
    assert cfg.in_dim == 12 and cfg.heads == (2, 2) and cfg.channels == (8,) and cfg.embed_dim == 4
    assert cfg.joints == (1, 2)                          # the static joint_Root above the Hips is left out
    assert len(meta["history"]) == 3 and meta["fps"] == 20.0
    printed = capsys.readouterr().out
    assert "val accuracy" in printed and "joint_Root" in printed


def test_body_joints_leave_out_scene_nodes_above_the_root_motion_joint():
    from pomp_jax.motion.canonical import body_joints
    from pomp_jax.motion.types import Skeleton

    bandai = Skeleton(("joint_Root", "Hips", "Spine", "Foot_L", "Foot_R"), (-1, 0, 1, 1, 1), np.zeros((5, 3)))
    assert body_joints(bandai) == [1, 2, 3, 4]
    cmu = Skeleton(("Hips", "Spine", "Foot"), (-1, 0, 0), np.zeros((3, 3)))
    assert body_joints(cmu) == [0, 1, 2]
    # a second scene node beside the body (not under the hips) is left out too
    two = Skeleton(("scene", "Hips", "prop", "Foot"), (-1, 0, 0, 1), np.zeros((4, 3)))
    assert body_joints(two) == [1, 3]
    with pytest.raises(IndexError):
        body_joints(cmu, root=5)


def test_encoder_joints_select_the_same_features_in_dataset_and_generated_windows():
    from pomp_jax.eval.scoring import motion_windows

    with pytest.raises(PompInputError, match="joints"):
        E.FMDEncoderConfig(in_dim=12, heads=(2,), joints=(1, 2, 3))
    rng = np.random.default_rng(1)
    fps, f, j = 20.0, 40, 4
    world = rng.normal(size=(1, f, j, 3))
    world[..., 1] += 1.0
    mask = np.ones((1, f), bool)
    all_w = motion_windows(world, mask, fps, 1, [(2, 3)], 20, 10, 0.2)
    some = motion_windows(world, mask, fps, 1, [(2, 3)], 20, 10, 0.2, joints=(1, 3))
    assert all_w.shape == (3, 20, 24) and some.shape == (3, 20, 12)
    pos, vel = all_w[..., :12].reshape(3, 20, 4, 3), all_w[..., 12:].reshape(3, 20, 4, 3)
    np.testing.assert_allclose(some[..., :6].reshape(3, 20, 2, 3), pos[:, :, [1, 3]])
    np.testing.assert_allclose(some[..., 6:].reshape(3, 20, 2, 3), vel[:, :, [1, 3]])
    x, _ = E.dataset_windows(_FakeDataset(), "train", seconds=1.0, stride_seconds=0.5, joints=(1,))
    full, _ = E.dataset_windows(_FakeDataset(), "train", seconds=1.0, stride_seconds=0.5)
    np.testing.assert_array_equal(x, full[..., [3, 4, 5, 9, 10, 11]])
    with pytest.raises(DatasetError, match="joints"):
        E.dataset_windows(_FakeDataset(), "train", joints=(2,))
