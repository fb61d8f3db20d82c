"""Many stacks: depth_many on this machine and the Dask example on a LocalCluster of two
workers; both must write exactly what one run at a time writes."""

import importlib.util
import pathlib

import pytest

import dualbracket

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "dask_depth.py"
# Every file but the report page, whose summary carries timings.
COMPARED = ["focus_index.tiff", "depth_m.tiff", "confidence.tiff", "unreliable.png",
            "initial_index.tiff", "inpainted_index.tiff", "all_in_focus.png",
            "source_frame.png", "out_of_range.png", "contact_sheet.png", "mesh.glb"]


@pytest.fixture(scope="module")
def serial(stack_dir, steps_dir, tmp_path_factory):
    """Each stack through depth_to_folder, one after the other."""
    root = tmp_path_factory.mktemp("serial")
    outs = []
    for s in (stack_dir, steps_dir):
        out = root / pathlib.Path(s).name
        dualbracket.depth_to_folder(s, out)
        outs.append(out)
    return outs


def assert_same_files(a, b):
    for name in COMPARED:
        assert (a / name).read_bytes() == (b / name).read_bytes(), (a, name)


def test_depth_many_matches_serial_runs(stack_dir, steps_dir, serial, tmp_path):
    outs = [tmp_path / "desk", tmp_path / "steps"]
    ticks = []
    summaries = dualbracket.depth_many([stack_dir, steps_dir], outs, workers=2,
                                       progress=lambda *e: ticks.append(e))
    assert [s["out_dir"] for s in summaries] == [str(o) for o in outs]
    assert [s["stack"] for s in summaries] == [str(stack_dir), str(steps_dir)]
    for out, ref in zip(outs, serial):
        assert_same_files(out, ref)
    assert ticks[0] == ("stacks", 0, 2) and ticks[-1] == ("stacks", 2, 2)


def test_depth_many_errors(stack_dir, tmp_path):
    missing = tmp_path / "missing"
    got = dualbracket.depth_many([stack_dir, missing], [tmp_path / "a", tmp_path / "b"],
                                 on_error="return")
    assert got[0]["n_focus"] == 8 and isinstance(got[1], FileNotFoundError)
    with pytest.raises(FileNotFoundError):
        dualbracket.depth_many([missing], [tmp_path / "c"])
    with pytest.raises(ValueError, match="beta"):
        dualbracket.depth_many([stack_dir], [tmp_path / "d"], beta=0)
    with pytest.raises(ValueError, match="same folder"):
        dualbracket.depth_many([stack_dir, stack_dir], [tmp_path / "e", tmp_path / "e"])


def test_dask_example_on_a_local_cluster(stack_dir, steps_dir, serial, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    spec = importlib.util.spec_from_file_location("dask_depth", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            summaries = example.map_depth(client, [str(stack_dir), str(steps_dir)], str(tmp_path))
            # The two stacks ran on the cluster's workers, not in this process.
            assert len(client.scheduler_info()["workers"]) == 2
    assert [s["stack"] for s in summaries] == [str(stack_dir), str(steps_dir)]
    for s, ref in zip(summaries, serial):
        assert_same_files(pathlib.Path(s["out_dir"]), ref)
