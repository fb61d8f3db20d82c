"""Bad input: the exception says which file and what is wrong with it."""

import json
import shutil

import pytest

import dualbracket


def test_missing_folder_is_file_not_found(tmp_path):
    missing = tmp_path / "no_such_stack"
    with pytest.raises(FileNotFoundError) as e:
        dualbracket.depth(missing)
    assert str(missing) in str(e.value)
    with pytest.raises(FileNotFoundError):
        dualbracket.open_stack(missing)


def test_bad_manifest_is_a_stack_error_naming_it(stack_dir, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(stack_dir, bad)
    (bad / "bracket.json").write_text('{"frames": [')
    with pytest.raises(dualbracket.StackError, match="bracket.json") as e:
        dualbracket.depth(bad)
    assert isinstance(e.value, dualbracket.DualbracketError)


def test_missing_frame_names_the_file(stack_dir, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(stack_dir, bad)
    (bad / "f03_a01.png").unlink()
    with pytest.raises(dualbracket.StackError, match="f03_a01.png"):
        dualbracket.open_stack(bad)


def test_damaged_frame_is_a_decode_error_naming_it(stack_dir, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(stack_dir, bad)
    frame = bad / "f05_a02.png"
    frame.write_bytes(frame.read_bytes()[:200])
    with pytest.raises(dualbracket.StackError, match="f05_a02.png") as e:
        dualbracket.depth(bad)
    assert isinstance(e.value, dualbracket.DecodeError), type(e.value)


def test_too_few_focus_steps(sim):
    kw = sim.depth_kwargs()
    one_step = [i for i, k in enumerate(kw["focus_index"]) if k == 0]
    with pytest.raises(dualbracket.StackError, match="at least 2 focus steps"):
        dualbracket.depth_from_arrays(
            [kw["frames"][i] for i in one_step],
            focus_index=[0] * len(one_step),
            aperture_index=[kw["aperture_index"][i] for i in one_step],
        )


def test_array_grid_errors_name_the_frame(sim):
    kw = sim.depth_kwargs()
    idx = list(kw["aperture_index"])
    idx[4] = idx[3]
    with pytest.raises(ValueError, match=r"frames\[3\] and frames\[4\] are both focus step 1"):
        dualbracket.depth_from_arrays(**dict(kw, aperture_index=idx))
    frames = list(kw["frames"])
    frames[7] = frames[7][:40]
    with pytest.raises(ValueError, match=r"frames\[7\] is 120×40 but frames\[0\] is 120×80"):
        dualbracket.depth_from_arrays(**dict(kw, frames=frames))
    with pytest.raises(ValueError, match="focus_distance_m: 5 values for 8 focus steps"):
        dualbracket.depth_from_arrays(**dict(kw, focus_distance_m=[1.0] * 5))


def test_simulate_refuses_to_overwrite_a_stack(stack_dir):
    with pytest.raises(FileExistsError, match="force=True"):
        dualbracket.simulate("desk", stack_dir, width=120, height=80)
    with pytest.raises(ValueError, match="scene"):
        dualbracket.simulate("kitchen")
    with pytest.raises(TypeError, match="unknown simulate option \"colour\""):
        dualbracket.simulate("desk", colour=True)
