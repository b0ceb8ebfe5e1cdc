"""Pathological motion input fails within seconds with a named error, and the rest of the folder prepares."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from pomp_jax.errors import MotionFormatError
from pomp_jax.motion.bvh import parse_bvh, write_bvh
from pomp_jax.motion.dataset import PreparedDataset, prepare
from pomp_jax.motion.deepmimic import parse_deepmimic
from pomp_jax.motion.limits import InputLimits
from pomp_jax.motion.synthetic import synthetic_walk
from pomp_jax.motion.prepare_cli import add_prepare_arguments, cmd_prepare

SECONDS = 5.0   # the bound on each failure; the unbounded parser ran for minutes on the 20,000-joint file


def nested_bvh(joints: int, frames: int = 2, frames_header: str | None = None, frame_time: str = "0.0333333") -> str:
    """A chain of ``joints`` nested joints (each the child of the previous one)."""
    lines = ["HIERARCHY", "ROOT j0", "{", "\tOFFSET 0 0 0",
             "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    for i in range(1, joints):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * joints
    lines += ["MOTION", f"Frames: {frames_header or frames}", f"Frame Time: {frame_time}"]
    lines += [" ".join(["0"] * (3 + 3 * joints))] * frames
    return "\n".join(lines) + "\n"


CASES = {
    # name: (text, the error's line, words in the message)
    "nested_20000": (lambda: nested_bvh(20_000), 1030, "nested 257 levels deep; expected at most 256"),
    "wide_2000": (lambda: _wide_bvh(2000), None, "more than 1024 joints"),
    "long_line": (lambda: nested_bvh(3).replace("MOTION\n", "MOTION\n" + "0" * 10_000_000 + "\n"), 22,
                  "line of 10000000 characters; expected at most 1000000"),
    "huge_frames": (lambda: nested_bvh(3, frames_header="999999999999999"), 22,
                    "999999999999999 frames declared by 'Frames:'; expected at most 1000000"),
}


def _wide_bvh(joints: int) -> str:
    """Every joint a child of the root (depth 1)."""
    lines = ["HIERARCHY", "ROOT r", "{", "OFFSET 0 0 0", "CHANNELS 3 Xposition Yposition Zposition"]
    for i in range(1, joints):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation", "}"]
    lines += ["}", "MOTION", "Frames: 1", "Frame Time: 0.1", " ".join(["0"] * (3 + joints - 1))]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("case", sorted(CASES))
def test_pathological_bvh_fails_fast_naming_file_line_and_limit(case):
    make, line, words = CASES[case]
    text = make()
    t0 = time.perf_counter()
    with pytest.raises(MotionFormatError) as e:
        parse_bvh(text, source=f"{case}.bvh")
    assert time.perf_counter() - t0 < SECONDS
    assert words in str(e.value) and str(e.value).startswith(f"{case}.bvh:")
    if line is not None:
        assert e.value.line == line
    if case == "wide_2000":
        assert e.value.line == 5 + 5 * 1024 - 4      # the JOINT line of the 1025th joint


def test_limits_are_options():
    deep = nested_bvh(300)
    with pytest.raises(MotionFormatError, match="--max-depth"):
        parse_bvh(deep)
    clip = parse_bvh(deep, limits=InputLimits(max_depth=300))
    assert clip.skeleton.num_joints == 300
    with pytest.raises(MotionFormatError, match="more than 10 channels in all"):
        parse_bvh(nested_bvh(5), limits=InputLimits(max_channels=10))
    with pytest.raises(ValueError, match="max_joints 0"):
        InputLimits(max_joints=0)


def test_resampling_to_an_enormous_frame_count_is_refused(tmp_path):
    """Frame Time 100000 s: 3 frames would resample to 12 million at 60 fps. A clip that fails after parsing
    (no left/right joints) does not make its skeleton the dataset's: the good clip after it prepares."""
    src = tmp_path / "src"
    src.mkdir()
    (src / "a_chain_001.bvh").write_text(nested_bvh(3, frames=3))
    (src / "slow_walk_001.bvh").write_text(nested_bvh(3, frames=3, frame_time="100000"))
    write_bvh(src / "walk_normal_001.bvh", synthetic_walk(seconds=2.0, fps=30.0, name="walk_normal_001"))
    t0 = time.perf_counter()
    summary = prepare(src, tmp_path / "out", progress=False)
    assert time.perf_counter() - t0 < 30.0
    assert summary.written == 1 and len(summary.failed) == 2
    chain, slow = summary.failed
    assert "no left/right joint pairs" in chain["error"]
    assert "slow_walk_001.bvh" in slow["error"]
    assert "12000001 frames after resampling 3 frames at 1e-05 fps to 60 fps" in slow["error"]
    assert PreparedDataset(tmp_path / "out").clip_names() == ["walk_normal_001"]


def test_prepare_records_pathological_files_and_prepares_the_good_ones(tmp_path, capsys):
    """One folder: two good clips and the pathological files; `pomp prepare` fails each bad one in seconds."""
    src = tmp_path / "src"
    src.mkdir()
    for i in range(2):
        write_bvh(src / f"walk_normal_{i:03d}.bvh",
                  synthetic_walk(seconds=2.0, fps=30.0, speed_mps=1.0 + 0.2 * i, name=f"walk_normal_{i:03d}"))
    for case, (make, _, _) in CASES.items():
        (src / f"{case}.bvh").write_text(make())
    import argparse

    p = argparse.ArgumentParser()
    add_prepare_arguments(p)
    args = p.parse_args([str(src), str(tmp_path / "out"), "--no-progress"])
    t0 = time.perf_counter()
    assert cmd_prepare(args) == 0
    assert time.perf_counter() - t0 < 30.0 + SECONDS * len(CASES)
    out = capsys.readouterr().out
    assert "prepared 2 clips" in out and f"{len(CASES)} failed" in out
    ds = PreparedDataset(tmp_path / "out")
    assert ds.clip_names() == ["walk_normal_000", "walk_normal_001"]
    failures = json.loads((tmp_path / "out" / "manifest.json").read_text())["failures"]
    assert sorted(failures) == sorted(CASES)
    for case, (_, _, words) in CASES.items():
        assert words in failures[case]["error"] and f"{case}.bvh" in failures[case]["error"]
    # the limits are options of the command: raising --max-depth lets the chain past the depth check, where
    # the joint limit stops it
    args = p.parse_args([str(src / "nested_20000.bvh"), str(tmp_path / "out2"), "--no-progress",
                         "--max-depth", "30000"])
    with pytest.raises(Exception, match="no clip could be prepared"):
        cmd_prepare(args)
    rec = json.loads((tmp_path / "out2" / "manifest.json").read_text())["failures"]["nested_20000"]
    assert "more than 1024 joints" in rec["error"]


def test_deepmimic_deep_nesting_and_frame_limits(data_root):
    char = data_root / "deepmimic" / "characters" / "humanoid3d.txt"
    if not char.exists():
        pytest.skip(f"no DeepMimic character at {char}")
    t0 = time.perf_counter()
    with pytest.raises(MotionFormatError, match="nested too deeply"):
        parse_deepmimic('{"Frames": ' + "[" * 200_000 + "]" * 200_000 + "}", char, source="deep.txt")
    assert time.perf_counter() - t0 < SECONDS
    walk = Path(data_root / "deepmimic" / "motions" / "humanoid3d_walk.txt").read_text()
    with pytest.raises(MotionFormatError, match=r"\[Frames\]: \d+ rows; expected at most 5"):
        parse_deepmimic(walk, char, source="walk.txt", limits=InputLimits(max_frames=5))
