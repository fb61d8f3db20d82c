"""dualbracket: depth maps from a camera's focus x aperture bracketing.

For each focus step from the nearest focus to the hyperfocal distance the camera shoots a whole
aperture bracketing; from those frames dualbracket computes a per-pixel focus index (metres
when the focus distances are known), a credibility map with the unreliable pixels filled in, a
Total-Variation-regularised final depth map and an all-in-focus image. This package is the
Rust implementation's Python face: the same pipeline, parameters and output files as the
``dualbracket`` command line.

Main calls:

- :func:`depth` -- a stack folder (or a :class:`Stack`) to a :class:`DepthResult` of numpy
  arrays; ``result.save(out_dir)`` writes the command line's files.
- :func:`depth_from_arrays` -- frames held as numpy arrays, no files.
- :func:`depth_to_folder` -- the whole ``dualbracket depth`` command, files only.
- :func:`depth_many` -- many stacks on this machine; ``examples/dask_depth.py`` for a cluster.
- :func:`open_stack`, :func:`simulate`, :func:`evaluate`, :func:`default_params`.

The computation releases the GIL: other Python threads run meanwhile. Errors name the file
and the cause: ``FileNotFoundError``, :class:`StackError`, :class:`DecodeError`,
``ValueError``/``TypeError`` naming the parameter.

Example::

    import dualbracket
    sim = dualbracket.simulate("desk", width=120, height=80, focus_steps=8, apertures=3)
    result = dualbracket.depth_from_arrays(**sim.depth_kwargs())
    result.focus_index.shape        # (80, 120)
"""

from __future__ import annotations

import concurrent.futures as _futures
import inspect as _inspect
import json as _json
import os as _os
import pathlib as _pathlib
from dataclasses import dataclass as _dataclass
from typing import Any, Callable, Dict, List, Optional, Sequence, Union

import numpy as _np

from . import _dualbracket as _native
from ._dualbracket import (
    DecodeError,
    DepthResult,
    DualbracketError,
    Stack,
    StackError,
    __version__,
)

__all__ = [
    "DecodeError",
    "DepthResult",
    "DualbracketError",
    "METHODS",
    "OUTPUT_FILES",
    "Simulation",
    "Stack",
    "StackError",
    "check_params",
    "default_params",
    "depth",
    "depth_from_arrays",
    "depth_many",
    "depth_to_folder",
    "evaluate",
    "open_stack",
    "simulate",
    "simulate_defaults",
]

#: The depth methods: "dual" (the default, beyond the thesis) and "thesis" (docs/design.md#thesis).
METHODS: List[str] = list(_native.METHODS)
#: Every file name ``depth`` may write (a contract: scripts depend on them).
OUTPUT_FILES: List[str] = list(_native.OUTPUT_FILES)

PathLike = Union[str, "_os.PathLike[str]"]
#: ``progress``: None (quiet), True (tqdm bars, when tqdm is installed), or a callable
#: ``progress(stage: str, done: int, total: int)``.
ProgressArg = Union[None, bool, Callable[[str, int, int], Any]]


def default_params(method: str = "dual") -> Dict[str, Any]:
    """Every keyword parameter of :func:`depth` with the method's default ("dual" or "thesis").

    The values are read from the Rust core (``DepthParams::default()`` and
    ``DepthParams::thesis()``), never repeated here.
    """
    return dict(_native.default_params(method))


def check_params(method: str = "dual", **params: Any) -> None:
    """Raise what :func:`depth` would raise for these parameters, without running anything:
    ``TypeError`` for an unknown keyword or a wrong type, ``ValueError`` for a bad value."""
    _native.check_params(method, **params)


class _TqdmProgress:
    """Progress callback drawing one tqdm bar per pipeline stage."""

    def __init__(self) -> None:
        try:
            from tqdm.auto import tqdm  # type: ignore[import-untyped, unused-ignore]
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError(
                "progress=True draws tqdm bars: pip install tqdm (or pass a callable)"
            ) from e
        self._tqdm = tqdm
        self._bar: Any = None
        self._stage: Optional[str] = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self._bar is None or stage != self._stage or done < self._bar.n:
            self.close()
            self._bar = self._tqdm(total=total, desc=stage, leave=False)
            self._stage = stage
        self._bar.update(done - self._bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _callback(progress: ProgressArg) -> Optional[Callable[[str, int, int], Any]]:
    if progress is None or progress is False:
        return None
    if progress is True:
        return _TqdmProgress()
    if callable(progress):
        return progress
    raise TypeError(
        f"progress: expected None, True or a callable(stage, done, total), got {type(progress).__name__}"
    )


def depth(
    path_or_stack: Union[PathLike, Stack],
    method: str = "dual",
    *,
    progress: ProgressArg = None,
    **params: Any,
) -> DepthResult:
    """Compute the depth of a stack folder (bracket.json, else EXIF and file order).

    Args:
        path_or_stack: a stack folder, or a :class:`Stack` from :func:`open_stack`.
        method: "dual" (default: beyond the thesis) or "thesis" (the thesis method exactly).
        progress: None, True (tqdm bars) or a callable ``progress(stage, done, total)``.
        **params: any parameter listed below; the others keep the method's default
            (:func:`default_params`).

    Returns:
        A :class:`DepthResult`: numpy arrays (``focus_index``, ``depth_m``, ``confidence``,
        ``unreliable``, ``initial_index``, ``inpainted_index``, ``all_in_focus``,
        ``source_frame``, ``out_of_range``), ``summary`` (dict), and ``save(out_dir)``, which
        writes the same files as ``dualbracket depth``.

    Raises:
        FileNotFoundError: the folder or a frame is missing (its ``filename`` says which).
        StackError: the stack cannot be used (the message names the file and the problem).
        DecodeError: a frame does not decode.
        TypeError, ValueError: a parameter is unknown, of the wrong type or out of range
            (the message names it).
    """
    return _native.depth(path_or_stack, method, _callback(progress), **params)


def depth_from_arrays(
    frames: Sequence[Any],
    focus_index: Optional[Sequence[int]] = None,
    aperture_index: Optional[Sequence[int]] = None,
    focus_distance_m: Optional[Sequence[float]] = None,
    f_number: Optional[Sequence[float]] = None,
    focal_length_mm: Optional[float] = None,
    sensor_width_mm: Optional[float] = None,
    method: str = "dual",
    *,
    progress: ProgressArg = None,
    **params: Any,
) -> DepthResult:
    """Compute the depth of frames held in memory (no files).

    Args:
        frames: H x W (grey) or H x W x 3 (RGB) arrays, uint8, uint16 or float32 in [0, 1],
            all of one size; with ``focus_index`` and ``aperture_index`` omitted, a nested
            sequence ``frames[k][a]`` (or an array of shape N x M x H x W[ x 3]).
        focus_index, aperture_index: per frame, its focus step (0 = nearest) and aperture
            (0 = widest); every (step, aperture) exactly once, as in bracket.json.
        focus_distance_m: per frame, or one per focus step: the lens's focus distance in
            metres (gives ``depth_m``).
        f_number: per frame, or one per aperture.
        focal_length_mm, sensor_width_mm: the lens and sensor (the dual method's optics, the
            3D exports).
        method, progress, **params: as for :func:`depth`.

    The frames are read, not copied, while the computation runs (with the GIL released):
    do not modify them from another thread meanwhile. The pixels are converted exactly as
    the same pixels read from a PNG or TIFF file, so a lossless stack gives the same result
    here as through :func:`depth`.

    Returns:
        A :class:`DepthResult`; its ``save()`` writes the maps and report.html (no contact
        sheet: the frames are not kept).
    """
    if focus_index is None and aperture_index is None:
        # frames[k][a]: a nested list/tuple, or an N x M x H x W[ x 3] array.
        if isinstance(frames, _np.ndarray) and frames.ndim in (4, 5):
            rows: List[Sequence[Any]] = list(frames)
        elif not isinstance(frames, _np.ndarray) and all(
            isinstance(r, (list, tuple)) for r in frames
        ):
            rows = list(frames)
        else:
            raise ValueError(
                "frames: without focus_index and aperture_index, give frames[k][a] "
                "(nested lists, or an N x M x H x W[ x 3] array)"
            )
        flat: List[Any] = []
        focus_index, aperture_index = [], []
        for k, row in enumerate(rows):
            for a, f in enumerate(row):
                flat.append(f)
                focus_index.append(k)
                aperture_index.append(a)
        frames = flat
    elif focus_index is None or aperture_index is None:
        raise TypeError("depth_from_arrays: give both focus_index and aperture_index, or neither")
    arrays = [_frame_array(i, f) for i, f in enumerate(frames)]
    return _native.depth_from_arrays(
        arrays,
        [int(k) for k in focus_index],
        [int(a) for a in aperture_index],
        None if focus_distance_m is None else [float(d) for d in focus_distance_m],
        None if f_number is None else [float(f) for f in f_number],
        None if focal_length_mm is None else float(focal_length_mm),
        None if sensor_width_mm is None else float(sensor_width_mm),
        method,
        _callback(progress),
        **params,
    )


_DTYPES = (_np.dtype(_np.uint8), _np.dtype(_np.uint16), _np.dtype(_np.float32))


def _frame_array(i: int, f: Any) -> Any:
    a = _np.asarray(f)
    if a.dtype not in _DTYPES:
        raise TypeError(
            f"frames[{i}]: dtype {a.dtype} (give uint8, uint16 or float32 in [0, 1]; "
            f"e.g. frame.astype(numpy.float32))"
        )
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"frames[{i}]: shape {a.shape}; give H x W grey or H x W x 3 RGB")
    # Native byte order and C order, so the Rust side can read the buffer as it is.
    if not a.dtype.isnative:
        a = a.astype(a.dtype.newbyteorder("="))
    return _np.ascontiguousarray(a)


def depth_to_folder(
    path_or_stack: Union[PathLike, Stack],
    out_dir: PathLike,
    method: str = "dual",
    *,
    force: bool = False,
    strict: bool = False,
    sheet: bool = True,
    progress: ProgressArg = None,
    **params: Any,
) -> Dict[str, Any]:
    """Run the whole ``dualbracket depth STACK --out OUT_DIR`` command: the same library call,
    the same files (staged and moved into place together), the same summary.

    Args:
        force: replace results already in ``out_dir`` (input frames are never touched).
        strict: refuse a stack with a frame that decodes with errors.
        sheet: also write the contact sheet and report.html.
        method, progress, **params: as for :func:`depth`.

    Returns:
        The run's summary (dict), with ``out_dir``. The maps are in the files only.
    """
    return dict(
        _native.depth_to_folder(
            path_or_stack,
            out_dir,
            method,
            force,
            strict,
            sheet,
            _callback(progress),
            **params,
        )
    )


def depth_many(
    paths: Sequence[Union[PathLike, Stack]],
    out_dirs: Sequence[PathLike],
    workers: int = 2,
    method: str = "dual",
    *,
    force: bool = False,
    strict: bool = False,
    sheet: bool = True,
    on_error: str = "raise",
    progress: ProgressArg = None,
    **params: Any,
) -> List[Any]:
    """:func:`depth_to_folder` over many stacks on this machine, ``workers`` at a time.

    Each run already uses every core (the Rust pipeline is parallel); the runs share one
    thread pool and release the GIL, so two workers overlap one stack's reading with another's
    computing. For more stacks than one machine manages, see ``examples/dask_depth.py`` (Dask
    distributed), which maps the same call over a cluster.

    Args:
        paths, out_dirs: one output folder per stack, in order.
        workers: stacks computed at once (threads).
        on_error: "raise" (default: the first failure is raised once the running stacks
            finish; the rest are not started) or "return" (the failure takes the stack's
            place in the list).
        progress: None, True (one tqdm bar over the stacks) or a callable
            ``progress("stacks", done, total)``.
        method, force, strict, sheet, **params: as for :func:`depth_to_folder`.

    Returns:
        The summaries, in the order of ``paths`` (or exceptions, with on_error="return").
    """
    paths, out_dirs = list(paths), list(out_dirs)
    if len(paths) != len(out_dirs):
        raise ValueError(f"out_dirs: {len(out_dirs)} folders for {len(paths)} stacks (one each)")
    if len({_os.path.abspath(_os.fspath(o)) for o in out_dirs}) != len(out_dirs):
        raise ValueError("out_dirs: two stacks would write into the same folder")
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers: must be a positive integer, got {workers!r}")
    if on_error not in ("raise", "return"):
        raise ValueError(f"on_error: \"raise\" or \"return\", got {on_error!r}")
    check_params(method, **params)
    report = _callback(progress)
    results: List[Any] = [None] * len(paths)
    done = 0
    if report is not None:
        report("stacks", 0, len(paths))
    with _futures.ThreadPoolExecutor(max_workers=workers) as pool:
        jobs = {
            pool.submit(
                depth_to_folder, p, o, method, force=force, strict=strict, sheet=sheet, **params
            ): i
            for i, (p, o) in enumerate(zip(paths, out_dirs))
        }
        try:
            for job in _futures.as_completed(jobs):
                i = jobs[job]
                try:
                    results[i] = job.result()
                except Exception as e:
                    if on_error == "raise":
                        raise
                    results[i] = e
                done += 1
                if report is not None:
                    report("stacks", done, len(paths))
        except BaseException:
            for job in jobs:
                job.cancel()
            raise
    return results


def open_stack(path: PathLike) -> Stack:
    """Open a stack folder as :func:`depth` does: bracket.json (docs/design.md#manifest) if
    present, else EXIF (FNumber, FocalLength, Canon focus distance) and file order.

    Returns a :class:`Stack` with its grid, optics and ``assumptions`` (what the loader had to
    assume, one sentence each). Raises FileNotFoundError, StackError or DecodeError naming
    the file.
    """
    return _native.open_stack(path)


def simulate_defaults() -> Dict[str, Any]:
    """The simulator's defaults under :func:`simulate`'s keywords (Canon 600D with an 18 mm
    lens: 720 x 480 px, 34 focus steps from 0.25 m, 10 f-numbers f/3.5 .. f/22)."""
    return dict(_native.simulate_defaults())


@_dataclass(frozen=True)
class Simulation:
    """A simulated dual bracketing in memory, with its exact ground truth.

    Attributes:
        frames: H x W x 3 uint8 arrays, focus-major (frame k * n_apertures + a); lossless
            (a JPEG preset's coding is applied only when written with ``out=``).
        focus_index, aperture_index, focus_distance_m, f_number: per frame, as bracket.json.
        focal_length_mm, sensor_width_mm: the lens and sensor.
        ground_truth: ``depth_m`` and ``focus_index`` (H x W float32), ``sharp`` (H x W x 3
            uint8, the all-in-focus render), ``low_texture`` (H x W bool), ``magnification``
            (per focus step).
    """

    frames: List[Any]
    focus_index: List[int]
    aperture_index: List[int]
    focus_distance_m: List[float]
    f_number: List[float]
    focal_length_mm: float
    sensor_width_mm: float
    ground_truth: Dict[str, Any]

    def depth_kwargs(self) -> Dict[str, Any]:
        """The frames and optics as :func:`depth_from_arrays`'s keywords."""
        return {
            "frames": self.frames,
            "focus_index": self.focus_index,
            "aperture_index": self.aperture_index,
            "focus_distance_m": self.focus_distance_m,
            "f_number": self.f_number,
            "focal_length_mm": self.focal_length_mm,
            "sensor_width_mm": self.sensor_width_mm,
        }


def simulate(
    scene: str = "desk",
    out: Optional[PathLike] = None,
    *,
    force: bool = False,
    progress: ProgressArg = None,
    **options: Any,
) -> Union[Simulation, _pathlib.Path]:
    """Render a synthetic dual bracketing with exact ground truth (``dualbracket simulate``).

    Args:
        scene: "desk", "plane", "steps" or "fine".
        out: a folder to write the stack into (frames, bracket.json, ground truth); a folder
            that already holds a stack is only replaced with ``force=True``. Without it the
            frames and ground truth are returned as arrays (a :class:`Simulation`).
        progress: None, True or a callable (only with ``out``).
        **options: the command line's simulator options: ``width``, ``height``,
            ``focus_steps``, ``apertures`` (a count of Canon f-numbers from f/3.5) or
            ``f_numbers`` (a list), ``breathing`` (0 = none, 1 = thin lens), ``lossless``
            (PNG frames), ``seed``, ``textures`` ("procedural", "photolike" or a folder of
            photographs), ``noise`` (a camera's demosaiced noise, sigma in /255) and ``jpeg``
            (its quality). Defaults: :func:`simulate_defaults`.

    Returns:
        A :class:`Simulation`, or the stack folder as a ``pathlib.Path`` when ``out`` is given.
    """
    if out is not None:
        written = _native.simulate(scene, out, force, _callback(progress), **options)
        return _pathlib.Path(written)
    d = _native.simulate(scene, None, force, None, **options)
    return Simulation(
        frames=list(d["frames"]),
        focus_index=list(d["focus_index"]),
        aperture_index=list(d["aperture_index"]),
        focus_distance_m=list(d["focus_distance_m"]),
        f_number=list(d["f_number"]),
        focal_length_mm=d["focal_length_mm"],
        sensor_width_mm=d["sensor_width_mm"],
        ground_truth=dict(d["ground_truth"]),
    )


def evaluate(
    stack: Union[PathLike, Stack],
    out_or_result: Union[PathLike, DepthResult],
    border: int = 0,
) -> Dict[str, Any]:
    """The metrics (docs/design.md#metrics) against a simulated (or light-field) stack's ground truth,
    as ``dualbracket eval STACK OUT`` prints them.

    Args:
        stack: the stack folder with ground truth (bracket.json names it).
        out_or_result: an output folder of ``depth``, or a :class:`DepthResult` (its maps are
            written to a temporary folder and measured as files, so the figures are those of
            the files it saves).
        border: ignore pixels closer than this to the image border.

    Returns:
        A dict: ``absrel``, ``rmse_m``, ``mae_steps``, ``within_1_step``,
        ``mae_steps_low_texture``, ``all_in_focus_psnr_db``, ``unreliable_share``, ``stages``
        (initial, inpainted, final) and ``confidence`` (sparsification, AUSE, the unreliable
        mask's recall and precision).
    """
    metrics = _json.loads(_native.evaluate(stack, out_or_result, border))
    if isinstance(out_or_result, DepthResult):
        metrics.pop("out", None)
    return metrics


def _params_doc() -> str:
    """The parameter list of depth()'s docstring, from the Rust table and the core's defaults."""
    dual, thesis = default_params("dual"), default_params("thesis")
    lines = ["", "Parameters (keywords; default for the dual method, [thesis] where it differs):"]
    for name, kind, help_text in _native.param_docs():
        default = repr(dual[name])
        if thesis[name] != dual[name]:
            default += f" [thesis: {thesis[name]!r}]"
        lines.append(f"    {name}: {kind} = {default}")
        lines.append(f"        {help_text}")
    return "\n".join(lines) + "\n"


def _with_params(fn: Callable[..., Any]) -> None:
    """Gives ``fn`` the parameter list in its docstring and its signature (so help() and
    inspect.signature show every keyword with the core's default)."""
    fn.__doc__ = _inspect.cleandoc(fn.__doc__ or "") + "\n" + _params_doc()
    sig = _inspect.signature(fn)
    kept = [p for p in sig.parameters.values() if p.kind is not _inspect.Parameter.VAR_KEYWORD]
    extra = [
        _inspect.Parameter(name, _inspect.Parameter.KEYWORD_ONLY, default=value)
        for name, value in default_params("dual").items()
    ]
    fn.__signature__ = sig.replace(parameters=kept + extra)  # type: ignore[attr-defined]


for _fn in (depth, depth_from_arrays, depth_to_folder):
    _with_params(_fn)
del _fn
