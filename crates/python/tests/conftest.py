"""Shared fixtures: small simulated stacks (120 x 80 px, 8 focus steps x 3 apertures, lossless,
so that a folder and its frames in memory hold the same pixels) and the command-line binary
the package is compared against."""

import os
import pathlib
import shutil
import subprocess

import pytest

import dualbracket

# Small enough to keep every test fast, large enough for the pipeline's every stage.
SMALL = dict(width=120, height=80, focus_steps=8, apertures=3, lossless=True)
REPO = pathlib.Path(__file__).resolve().parents[3]


@pytest.fixture(scope="session")
def sim():
    """The desk scene in memory."""
    return dualbracket.simulate("desk", **SMALL)


@pytest.fixture(scope="session")
def stack_dir(tmp_path_factory):
    """The same desk scene written as a stack folder (PNG frames, bracket.json, ground truth)."""
    out = tmp_path_factory.mktemp("stacks") / "desk"
    return dualbracket.simulate("desk", out, **SMALL)


@pytest.fixture(scope="session")
def steps_dir(tmp_path_factory):
    """A second scene, for the many-stack runs."""
    out = tmp_path_factory.mktemp("stacks") / "steps"
    return dualbracket.simulate("steps", out, **SMALL)


def cli_binary():
    """The `dualbracket` command line: $DUALBRACKET_BIN, else the workspace's release build,
    else one on PATH; None when there is none."""
    candidates = [os.environ.get("DUALBRACKET_BIN"), REPO / "target" / "release" / "dualbracket"]
    for c in candidates:
        if c and pathlib.Path(c).is_file():
            return str(c)
    return shutil.which("dualbracket")


@pytest.fixture(scope="session")
def cli():
    """Runs `dualbracket ARGS...`; skips where no binary is built (CI sets
    DUALBRACKET_REQUIRE_CLI=1, which makes its absence a failure)."""
    exe = cli_binary()
    if exe is None:
        if os.environ.get("DUALBRACKET_REQUIRE_CLI") == "1":
            pytest.fail("DUALBRACKET_REQUIRE_CLI=1 but no dualbracket binary was found")
        pytest.skip("no dualbracket binary (cargo build --release, or set DUALBRACKET_BIN)")

    def run(*args):
        return subprocess.run([exe, *map(str, args)], check=True, capture_output=True, text=True)

    return run
