"""depth(), depth_from_arrays() and DepthResult.save() against each other and against the
`dualbracket depth` command line: the same arrays, the same files."""

import inspect
import pathlib
import re
import threading
import time

import numpy as np
import pytest

import dualbracket
from imagefiles import read_png, read_tiff_f32

ARRAYS = [
    "focus_index",
    "depth_m",
    "confidence",
    "unreliable",
    "initial_index",
    "inpainted_index",
    "all_in_focus",
    "source_frame",
    "out_of_range",
]


def assert_same_arrays(a, b):
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        # NaN (out of range) in the same places counts as equal.
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name


@pytest.mark.parametrize("method", ["dual", "thesis"])
def test_arrays_and_folder_give_the_same_result(sim, stack_dir, method):
    from_arrays = dualbracket.depth_from_arrays(**sim.depth_kwargs(), method=method)
    from_folder = dualbracket.depth(stack_dir, method=method)
    assert from_arrays.shape == (80, 120)
    assert from_arrays.focus_index.dtype == np.float32
    assert from_arrays.all_in_focus.shape == (80, 120, 3)
    assert from_arrays.unreliable.dtype == np.bool_
    assert from_arrays.source_frame.dtype == np.uint32
    assert_same_arrays(from_arrays, from_folder)
    # A Stack object from open_stack gives the same as its path.
    assert_same_arrays(from_folder, dualbracket.depth(dualbracket.open_stack(stack_dir), method))
    # The frames as a grid frames[k][a] (no index lists) are the same frames.
    n, m = 8, 3
    grid = [[sim.frames[k * m + a] for a in range(m)] for k in range(n)]
    kw = sim.depth_kwargs()
    del kw["frames"], kw["focus_index"], kw["aperture_index"]
    assert_same_arrays(from_arrays, dualbracket.depth_from_arrays(grid, method=method, **kw))


@pytest.mark.parametrize("method", ["dual", "thesis"])
def test_arrays_equal_the_command_lines_files(sim, stack_dir, tmp_path, cli, method):
    out = tmp_path / "cli"
    cli("depth", stack_dir, "--out", out, "--method", method, "--quiet")
    r = dualbracket.depth(stack_dir, method=method)
    for name in ["focus_index", "depth_m", "confidence", "initial_index", "inpainted_index"]:
        assert np.array_equal(read_tiff_f32(out / f"{name}.tiff"), getattr(r, name), equal_nan=True), name
    assert np.array_equal(read_png(out / "unreliable.png") == 255, r.unreliable)
    assert np.array_equal(read_png(out / "all_in_focus.png"), r.all_in_focus)
    assert np.array_equal(read_png(out / "source_frame.png"), r.source_frame)
    assert np.array_equal(read_png(out / "out_of_range.png"), r.out_of_range)
    # Known answers on this small desk: the dual method within a focus step of the ground
    # truth on average, the thesis method (no alignment against breathing) within 1.5.
    truth = sim.ground_truth["focus_index"]
    bound = {"dual": 1.0, "thesis": 1.5}[method]
    assert np.mean(np.abs(r.focus_index - truth)) < bound


def blank_timings(text):
    return re.sub(r"[0-9]+\.[0-9]+ s\b", "T s", text)


@pytest.mark.parametrize("method", ["dual", "thesis"])
def test_save_writes_the_command_lines_files(stack_dir, tmp_path, cli, method):
    cli("depth", stack_dir, "--out", tmp_path / "cli", "--method", method, "--quiet")
    result = dualbracket.depth(stack_dir, method=method)
    written = result.save(tmp_path / "py")
    cli_files = sorted(p.name for p in (tmp_path / "cli").iterdir())
    py_files = sorted(p.name for p in (tmp_path / "py").iterdir())
    assert py_files == cli_files
    assert sorted(pathlib.Path(p).name for p in written) == cli_files
    for name in cli_files:
        a, b = (tmp_path / "cli" / name).read_bytes(), (tmp_path / "py" / name).read_bytes()
        if name == "report.html":
            # The summary in the page carries timings.
            assert blank_timings(a.decode()) == blank_timings(b.decode()), name
        else:
            assert a == b, name
    # And depth_to_folder is the command itself.
    summary = dualbracket.depth_to_folder(stack_dir, tmp_path / "whole", method)
    assert summary["out_dir"] == str(tmp_path / "whole")
    for name in cli_files:
        if name != "report.html":
            assert (tmp_path / "whole" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes(), name


def test_save_refuses_existing_results_unless_forced(stack_dir, tmp_path):
    r = dualbracket.depth(stack_dir, inspect_samples=0)
    r.save(tmp_path, sheet=False)
    with pytest.raises(FileExistsError, match="force=True") as e:
        r.save(tmp_path)
    assert e.value.filename == str(tmp_path)
    r.save(tmp_path, force=True)
    assert not any(p.name.startswith(".dualbracket") for p in tmp_path.iterdir())


def test_array_results_save_the_maps_and_report(sim, tmp_path):
    r = dualbracket.depth_from_arrays(**sim.depth_kwargs())
    r.save(tmp_path)
    names = {p.name for p in tmp_path.iterdir()}
    assert {"focus_index.tiff", "depth_m.tiff", "depth_mm.png", "report.html", "mesh.glb"} <= names
    assert "contact_sheet.png" not in names
    assert np.array_equal(read_tiff_f32(tmp_path / "focus_index.tiff"), r.focus_index)


def test_other_pixel_types(sim):
    """uint16, float32 and grey frames go through the file readers' conversions."""
    base = dualbracket.depth_from_arrays(**sim.depth_kwargs())
    kw = sim.depth_kwargs()
    as16 = dict(kw, frames=[f.astype(np.uint16) * 257 for f in sim.frames])
    r16 = dualbracket.depth_from_arrays(**as16)
    # 16-bit codes v * 257 are the 8-bit values exactly: the same colour, luma within rounding.
    assert np.array_equal(r16.all_in_focus, base.all_in_focus)
    assert np.mean(np.abs(r16.focus_index - base.focus_index)) < 0.05
    asf = dict(kw, frames=[f.astype(np.float32) / 255 for f in sim.frames])
    rf = dualbracket.depth_from_arrays(**asf)
    assert np.mean(np.abs(rf.focus_index - base.focus_index)) < 0.05
    grey = dict(kw, frames=[f.mean(axis=2).astype(np.uint8) for f in sim.frames])
    rg = dualbracket.depth_from_arrays(**grey)
    assert rg.all_in_focus.shape == (80, 120, 3)
    assert np.mean(np.abs(rg.focus_index - sim.ground_truth["focus_index"])) < 1.5
    with pytest.raises(TypeError, match=r"frames\[0\]: dtype float64"):
        dualbracket.depth_from_arrays(**dict(kw, frames=[f.astype(np.float64) for f in sim.frames]))


def test_results_are_read_only_and_summarised(sim):
    r = dualbracket.depth_from_arrays(**sim.depth_kwargs())
    with pytest.raises(ValueError):
        r.focus_index[0, 0] = 1.0
    s = r.summary
    assert (s["width"], s["height"], s["n_focus"], s["n_apertures"]) == (120, 80, 8, 3)
    assert 0.0 <= s["unreliable_share"] <= 1.0
    assert s["unreliable_share"] == pytest.approx(float(np.mean(r.unreliable)))
    assert s["tv"]["weighted"] is True and s["inpainting"]["unknowns"] == int(r.unreliable.sum())
    assert any(line.startswith("8 focus steps x 3 apertures") for line in s["lines"])
    assert r.params == dualbracket.default_params("dual")
    assert "DepthResult dual 120x80" in repr(r)


def test_progress_callback_sees_the_stages(sim):
    events = []
    dualbracket.depth_from_arrays(**sim.depth_kwargs(), progress=lambda *e: events.append(e))
    stages = [s for s, done, total in events if done == 0]
    assert stages[0] == "focus measure"
    assert stages.index("inpainting") < stages.index("TV regularisation")
    # Every stage ends with done == total.
    ends = {s: (d, t) for s, d, t in events}
    assert all(d == t for d, t in ends.values()), ends
    assert ("focus measure", 24, 24) in events


def test_progress_exceptions_reach_the_caller(sim):
    def boom(stage, done, total):
        raise KeyError("from the callback")

    with pytest.raises(KeyError, match="from the callback"):
        dualbracket.depth_from_arrays(**sim.depth_kwargs(), progress=boom)


def test_the_gil_is_released_during_a_run():
    """Another Python thread keeps running while a stack is computed."""
    big = dualbracket.simulate("desk", width=360, height=240, focus_steps=12, apertures=3, lossless=True)
    done = threading.Event()
    box = {}

    def run():
        t = time.perf_counter()
        box["r"] = dualbracket.depth_from_arrays(**big.depth_kwargs())
        box["s"] = time.perf_counter() - t
        done.set()

    worker = threading.Thread(target=run)
    ticks = 0
    worker.start()
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    worker.join()
    # Held, the GIL would stop this loop for the whole run; released, it ticks every ~ms.
    # (A sleep of 1 ms takes 1 to 2 ms: a tenth of the possible ticks is ample.)
    assert box["s"] > 0.05
    assert ticks > max(10, 0.1 * box["s"] / 0.001), (ticks, box["s"])


def test_help_shows_every_parameter_with_the_cores_default():
    doc = dualbracket.depth.__doc__
    defaults = dualbracket.default_params()
    for name in defaults:
        assert f"    {name}:" in doc, name
    sig = inspect.signature(dualbracket.depth)
    assert sig.parameters["credibility_threshold"].default == defaults["credibility_threshold"]
    assert "[thesis: 1.0]" in doc
    assert "focus_index" in (dualbracket.DepthResult.__doc__ or "")
    assert "save" in dir(dualbracket.DepthResult) and dualbracket.DepthResult.save.__doc__


def test_progress_true_draws_tqdm_bars(sim, monkeypatch):
    """progress=True hands the stages to tqdm (a stand-in here: tqdm is not a test dependency)."""
    import sys
    import types

    bars = []

    class FakeTqdm:
        def __init__(self, total, desc, leave):
            self.total, self.desc, self.n, self.closed = total, desc, 0, False
            bars.append(self)

        def update(self, n):
            self.n += n

        def close(self):
            self.closed = True

    auto = types.ModuleType("tqdm.auto")
    auto.tqdm = FakeTqdm
    monkeypatch.setitem(sys.modules, "tqdm", types.ModuleType("tqdm"))
    monkeypatch.setitem(sys.modules, "tqdm.auto", auto)
    dualbracket.depth_from_arrays(**sim.depth_kwargs(), progress=True)
    assert [b.desc for b in bars][:1] == ["focus measure"]
    assert "TV regularisation" in [b.desc for b in bars]
    assert all(b.closed and b.n == b.total for b in bars)
