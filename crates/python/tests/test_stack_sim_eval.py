"""open_stack, simulate and evaluate against what the simulator wrote and the command line."""

import json

import numpy as np
import pytest

import dualbracket
from imagefiles import read_png, read_tiff_f32


def test_open_stack_reads_the_manifest(stack_dir, sim):
    s = dualbracket.open_stack(stack_dir)
    assert (s.width, s.height, s.n_focus, s.n_apertures) == (120, 80, 8, 3)
    assert len(s) == 24 and s.origin == "manifest"
    assert s.focus_distances_m == sorted(set(sim.focus_distance_m))
    assert s.f_numbers == sim.f_number[:3]
    assert s.focal_length_mm == sim.focal_length_mm
    assert s.assumptions == []
    assert s.ground_truth["focus_index"] == "gt_focus_index.tiff"
    # The frames in memory are the pixels of the files.
    assert np.array_equal(s.read_frame(2, 1), sim.frames[2 * 3 + 1])
    assert np.array_equal(read_png(stack_dir / "f02_a01.png"), sim.frames[2 * 3 + 1])


def test_open_stack_says_what_it_assumed(stack_dir, tmp_path):
    """Without a manifest the loader falls back to file order and says so."""
    plain = tmp_path / "plain"
    plain.mkdir()
    for k in range(4):
        (plain / f"img_{k}.png").write_bytes((stack_dir / f"f{k:02d}_a00.png").read_bytes())
    s = dualbracket.open_stack(plain)
    assert s.origin == "fallback" and (s.n_focus, s.n_apertures) == (4, 1)
    assert s.assumptions and all(isinstance(a, str) and a for a in s.assumptions)


def test_simulation_ground_truth(sim, stack_dir):
    gt = sim.ground_truth
    assert gt["depth_m"].shape == (80, 120) and gt["depth_m"].dtype == np.float32
    assert gt["low_texture"].dtype == np.bool_
    assert np.array_equal(read_tiff_f32(stack_dir / "gt_depth_m.tiff"), gt["depth_m"])
    assert np.array_equal(read_tiff_f32(stack_dir / "gt_focus_index.tiff"), gt["focus_index"])
    assert np.array_equal(read_png(stack_dir / "gt_sharp.png"), gt["sharp"])
    assert len(sim.frames) == 24 and sim.frames[0].dtype == np.uint8
    assert dualbracket.simulate_defaults()["focus_steps"] == 34


def test_evaluate_matches_the_command_line(stack_dir, tmp_path, cli):
    out = tmp_path / "out"
    cli("depth", stack_dir, "--out", out, "--quiet")
    printed = json.loads(cli("eval", stack_dir, out).stdout)
    from_folder = dualbracket.evaluate(stack_dir, out)
    assert from_folder == printed
    from_result = dualbracket.evaluate(stack_dir, dualbracket.depth(stack_dir))
    for key in ["mae_steps", "within_1_step", "absrel", "rmse_m", "all_in_focus_psnr_db", "confidence"]:
        assert from_result[key] == printed[key], key
    # Known answers for this small desk: within a focus step, most pixels within one.
    assert printed["mae_steps"] < 1.0 and printed["within_1_step"] > 0.6
    assert [s["stage"] for s in printed["stages"]] == ["initial", "inpainted", "final"]


def test_evaluate_without_ground_truth(stack_dir, tmp_path):
    r = dualbracket.depth(stack_dir)
    plain = tmp_path / "plain"
    plain.mkdir()
    for k in range(3):
        (plain / f"img_{k}.png").write_bytes((stack_dir / f"f{k:02d}_a00.png").read_bytes())
    with pytest.raises(FileNotFoundError, match="bracket.json"):
        dualbracket.evaluate(plain, r)
