//! `depth`, `depth_from_arrays` and the result they return: the pipeline over a stack folder
//! (through the same `dualbracket` library calls as the command line) or over numpy arrays,
//! with the GIL released while it runs, and `DepthResult.save`, which writes the command
//! line's files through its own writers.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use numpy::{PyArrayDescrMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyFileExistsError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyList};

use dualbracket::depth::{run_depth, save_depth, summarise, DepthOptions};
use dualbracket::outputs;
use dualbracket_core::{
    estimate_depth, DepthParams, DepthResult as CoreResult, FrameSource, Method, BEYOND, NEARER,
};
use dualbracket_io::Stack;

use super::convert;
use super::errors::{chain_error, io_error, panic_error, param_error, pipeline_error};
use super::progress::{interruptible, PyProgress};
use super::stack::PyStack;
use crate::arrays::{ArrayFrame, ArraySource, Metadata, Optics, Pixels};
use crate::params;

/// Where a result came from: what `save` needs beyond the maps.
enum Origin {
    /// A stack folder: the contact sheet and report read its frames and metadata.
    Stack(Arc<Stack>),
    /// Arrays in memory: no frames to show in a contact sheet; the optics for the 3D exports
    /// and the report.
    Arrays {
        focal_length_mm: Option<f64>,
        sensor_width_mm: Option<f64>,
        focus_distances_m: Option<Vec<f64>>,
        f_numbers: Option<Vec<f64>>,
    },
}

/// The maps of one run as numpy arrays, made on first access.
struct Arrays {
    focus_index: PyOnceLock<Py<PyAny>>,
    depth_m: PyOnceLock<Py<PyAny>>,
    confidence: PyOnceLock<Py<PyAny>>,
    unreliable: PyOnceLock<Py<PyAny>>,
    initial_index: PyOnceLock<Py<PyAny>>,
    inpainted_index: PyOnceLock<Py<PyAny>>,
    all_in_focus: PyOnceLock<Py<PyAny>>,
    source_frame: PyOnceLock<Py<PyAny>>,
    out_of_range: PyOnceLock<Py<PyAny>>,
}

/// The result of `depth()` or `depth_from_arrays()`: the maps as read-only numpy arrays (H×W
/// unless noted), the run's summary, and `save()`.
///
/// Attributes:
///     focus_index (float32): the final depth as a continuous focus-step index (0 = nearest).
///     depth_m (float32 or None): metres, NaN out of range; None without focus distances.
///     confidence (float32): the credibility, in focus steps (lower = more reliable).
///     unreliable (bool): pixels whose depth was filled in (credibility above the threshold).
///     initial_index, inpainted_index (float32): the maps before filling and before the TV.
///     all_in_focus (uint8, H×W×3): the all-in-focus image.
///     source_frame (uint32): the frame each all-in-focus pixel came from, k * n_apertures + a.
///     out_of_range (uint8): 0 in range, 128 nearer than the nearest focus, 255 beyond the far
///         limit (the values of out_of_range.png).
///     summary (dict): sizes, the solvers' reports, timings, and the command line's summary
///         lines ("lines").
///     method (str), params (dict): what was run.
#[pyclass(module = "dualbracket", name = "DepthResult", frozen)]
pub struct PyDepthResult {
    result: CoreResult,
    params: DepthParams,
    origin: Origin,
    /// The command line's summary lines.
    lines: Vec<String>,
    arrays: Arrays,
    /// Seconds in the pipeline, and in all (open + pipeline).
    depth_s: f64,
    wall_s: f64,
}

impl Arrays {
    fn new() -> Self {
        Arrays {
            focus_index: PyOnceLock::new(),
            depth_m: PyOnceLock::new(),
            confidence: PyOnceLock::new(),
            unreliable: PyOnceLock::new(),
            initial_index: PyOnceLock::new(),
            inpainted_index: PyOnceLock::new(),
            all_in_focus: PyOnceLock::new(),
            source_frame: PyOnceLock::new(),
            out_of_range: PyOnceLock::new(),
        }
    }
}

fn cached<'py>(
    py: Python<'py>,
    cell: &PyOnceLock<Py<PyAny>>,
    make: impl FnOnce() -> PyResult<Bound<'py, PyAny>>,
) -> PyResult<Py<PyAny>> {
    cell.get_or_try_init(py, || make().map(Bound::unbind))
        .map(|a| a.clone_ref(py))
}

#[pymethods]
impl PyDepthResult {
    #[getter]
    fn focus_index(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        cached(py, &self.arrays.focus_index, || {
            convert::plane(py, &self.result.focus_index)
        })
    }
    #[getter]
    fn depth_m(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        match &self.result.depth_m {
            None => Ok(py.None()),
            Some(d) => cached(py, &self.arrays.depth_m, || convert::plane(py, d)),
        }
    }
    #[getter]
    fn confidence(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        cached(py, &self.arrays.confidence, || {
            convert::plane(py, &self.result.credibility)
        })
    }
    #[getter]
    fn unreliable(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let r = &self.result;
        cached(py, &self.arrays.unreliable, || {
            convert::array(py, &r.unreliable, &[r.height, r.width])
        })
    }
    #[getter]
    fn initial_index(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        cached(py, &self.arrays.initial_index, || {
            convert::plane(py, &self.result.initial)
        })
    }
    #[getter]
    fn inpainted_index(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        cached(py, &self.arrays.inpainted_index, || {
            convert::plane(py, &self.result.inpainted)
        })
    }
    #[getter]
    fn all_in_focus(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        cached(py, &self.arrays.all_in_focus, || {
            convert::rgb(py, &self.result.all_in_focus)
        })
    }
    #[getter]
    fn source_frame(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let r = &self.result;
        cached(py, &self.arrays.source_frame, || {
            convert::array(py, &r.source_frame, &[r.height, r.width])
        })
    }
    #[getter]
    fn out_of_range(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let r = &self.result;
        cached(py, &self.arrays.out_of_range, || {
            // The codes out_of_range.png holds.
            let codes: Vec<u8> = r
                .range
                .iter()
                .map(|&c| match c {
                    NEARER => 128,
                    BEYOND => 255,
                    _ => 0,
                })
                .collect();
            convert::array(py, &codes, &[r.height, r.width])
        })
    }
    #[getter]
    fn method(&self) -> &'static str {
        params::method_name(self.params.method)
    }
    /// Every parameter of the run, as `depth()`'s keywords.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, v) in params::values(&self.params) {
            d.set_item(name, convert::to_py(py, &v)?)?;
        }
        Ok(d)
    }
    /// The run's summary: sizes, solver reports, timings, and the summary lines.
    #[getter]
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        summary_dict(py, self)
    }
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.result.height, self.result.width)
    }

    /// Writes the command line's files for this result into `out_dir` (created if missing),
    /// through its own writers: focus_index.tiff, depth_m.tiff, depth_mm.png,
    /// confidence.tiff, unreliable.png, initial_index.tiff, inpainted_index.tiff,
    /// all_in_focus.png, source_frame.png, out_of_range.png, the 3D exports where the depth
    /// is metric, and (sheet=True) the contact sheet and report.html. The maps are staged and
    /// moved into place together. A folder that already holds results is only written with
    /// force=True; input frames are never overwritten. A result of depth_from_arrays has no
    /// frames to show: it gets report.html but no contact sheet. Returns the paths written.
    #[pyo3(signature = (out_dir, force = false, sheet = true))]
    fn save(
        &self,
        py: Python<'_>,
        out_dir: PathBuf,
        force: bool,
        sheet: bool,
    ) -> PyResult<Py<PyList>> {
        refuse_existing(&out_dir, force)?;
        let out = out_dir.clone();
        let run = py
            .detach(|| {
                catch(|| match &self.origin {
                    Origin::Stack(stack) => save_depth(
                        stack,
                        &self.result,
                        &self.params,
                        &out,
                        force,
                        sheet,
                        &self.lines,
                    )
                    .map(|_| ()),
                    Origin::Arrays { .. } => self.save_arrays(&out, force, sheet),
                })
            })
            .map_err(panic_error)?;
        run.map_err(|e| chain_error(e.as_ref()))?;
        let written: Vec<String> = outputs::ALL
            .iter()
            .map(|n| out_dir.join(n))
            .filter(|p| p.is_file())
            .map(|p| p.display().to_string())
            .collect();
        Ok(PyList::new(py, written)?.unbind())
    }

    fn __repr__(&self) -> String {
        let r = &self.result;
        let share =
            r.unreliable.iter().filter(|&&u| u).count() as f64 / r.unreliable.len().max(1) as f64;
        format!(
            "<dualbracket.DepthResult {} {}x{} px, {} focus steps x {} apertures, {:.1}% unreliable{}>",
            params::method_name(self.params.method),
            r.width,
            r.height,
            r.n_focus,
            r.n_apertures,
            100.0 * share,
            if r.depth_m.is_some() { ", metric" } else { "" }
        )
    }
}

impl PyDepthResult {
    /// `save` for a result from arrays: the contracted maps through the staging folder (as
    /// the command line writes them), then the report page without a contact sheet.
    fn save_arrays(&self, out: &Path, force: bool, sheet: bool) -> anyhow::Result<()> {
        let Origin::Arrays {
            focal_length_mm,
            sensor_width_mm,
            focus_distances_m,
            f_numbers,
        } = &self.origin
        else {
            unreachable!("called for array results only")
        };
        let r = &self.result;
        let intrinsics = focal_length_mm.and_then(|f| {
            dualbracket_io::Intrinsics::from_focal_length(
                f * 1e-3,
                sensor_width_mm.map(|w| w * 1e-3),
                r.width,
                r.height,
            )
        });
        outputs::prepare_out_dir(out, force, &[])?;
        let staging = outputs::Staging::new(out)?;
        outputs::write_depth_outputs(staging.dir(), r, intrinsics, &[])?;
        if sheet {
            let m = r.n_apertures;
            let ctx = dualbracket_report::ReportContext {
                title: "dualbracket: frames from arrays".into(),
                summary: self.lines.clone(),
                method: params::method_name(self.params.method).into(),
                focus_distances_m: focus_distances_m.as_deref(),
                f_numbers: f_numbers.as_deref(),
                frame_names: (0..r.n_focus * m)
                    .map(|id| format!("focus {} aperture {}", id / m, id % m))
                    .collect(),
                intrinsics: intrinsics.map(|k| [k.fx, k.fy, k.cx, k.cy]),
                credibility_threshold: self.params.credibility_threshold,
                sheet_png: None,
            };
            dualbracket::visuals::write_report_without_sheet(staging.dir(), r, &ctx)?;
        }
        if force {
            staging.remove_earlier()?;
        }
        staging.commit()?;
        Ok(())
    }
}

/// Refuses an output folder holding results unless `force` (in Python's words; the library
/// refuses it too, in the command line's).
fn refuse_existing(out: &Path, force: bool) -> PyResult<()> {
    if force || !out.is_dir() {
        return Ok(());
    }
    let existing: Vec<&str> = outputs::ALL
        .iter()
        .copied()
        .filter(|n| out.join(n).exists())
        .collect();
    if existing.is_empty() {
        return Ok(());
    }
    Err(PyFileExistsError::new_err((
        17,
        format!(
            "already holds results ({}); pass force=True to replace them",
            existing.join(", ")
        ),
        out.display().to_string(),
    )))
}

/// Runs `f`, turning a panic into an error value (raised as RuntimeError).
fn catch<T>(f: impl FnOnce() -> T) -> Result<T, Box<dyn std::any::Any + Send>> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f))
}

fn summary_dict<'py>(py: Python<'py>, s: &PyDepthResult) -> PyResult<Bound<'py, PyDict>> {
    let r = &s.result;
    let d = PyDict::new(py);
    d.set_item("width", r.width)?;
    d.set_item("height", r.height)?;
    d.set_item("n_focus", r.n_focus)?;
    d.set_item("n_apertures", r.n_apertures)?;
    d.set_item("method", params::method_name(s.params.method))?;
    let unreliable = r.unreliable.iter().filter(|&&u| u).count();
    d.set_item(
        "unreliable_share",
        unreliable as f64 / r.unreliable.len().max(1) as f64,
    )?;
    d.set_item("metric", r.depth_m.is_some())?;
    let inpaint = PyDict::new(py);
    inpaint.set_item("unknowns", r.inpaint_report.unknowns)?;
    inpaint.set_item("iterations", r.inpaint_report.iterations)?;
    inpaint.set_item("relative_residual", r.inpaint_report.relative_residual)?;
    d.set_item("inpainting", inpaint)?;
    let tv = PyDict::new(py);
    tv.set_item("weighted", r.rof_report.weighted)?;
    tv.set_item("lambda", r.rof_params.lambda)?;
    tv.set_item("iterations", r.rof_report.iterations)?;
    tv.set_item("gap", r.rof_report.gap)?;
    tv.set_item("converged", r.rof_report.converged)?;
    d.set_item("tv", tv)?;
    match &r.alignment {
        Some(steps) => {
            let list = PyList::empty(py);
            for a in steps {
                let e = PyDict::new(py);
                e.set_item("scale", a.scale)?;
                e.set_item("tx", a.tx)?;
                e.set_item("ty", a.ty)?;
                list.append(e)?;
            }
            let al = PyDict::new(py);
            al.set_item("steps", list)?;
            al.set_item("max_corner_px", r.alignment_px)?;
            d.set_item("alignment", al)?;
        }
        None => d.set_item("alignment", py.None())?,
    }
    match &r.edges {
        Some(e) => {
            let ed = PyDict::new(py);
            ed.set_item("band", e.band)?;
            ed.set_item("measured", e.measured)?;
            ed.set_item("dropped", e.dropped)?;
            ed.set_item("frames", e.frames)?;
            d.set_item("textureless_edges", ed)?;
        }
        None => d.set_item("textureless_edges", py.None())?,
    }
    d.set_item("exposure_factors", r.exposure_factors.clone())?;
    d.set_item("aperture_weights", r.aperture_weights.clone())?;
    let timings = PyDict::new(py);
    for (stage, secs) in &r.timings {
        timings.set_item(stage, secs)?;
    }
    d.set_item("timings_s", timings)?;
    d.set_item("depth_s", s.depth_s)?;
    d.set_item("wall_s", s.wall_s)?;
    if let Origin::Stack(stack) = &s.origin {
        d.set_item("stack", stack.dir.display().to_string())?;
        d.set_item("assumptions", stack.assumptions.clone())?;
        let damaged: Vec<(String, String)> = stack.damaged_frames();
        d.set_item("damaged_frames", damaged)?;
    }
    d.set_item("lines", s.lines.clone())?;
    Ok(d)
}

/// The keyword parameters of a call on top of `method`'s defaults.
pub(crate) fn build_params(
    method: &str,
    kwargs: Option<&Bound<'_, PyDict>>,
) -> PyResult<DepthParams> {
    let method: Method = params::method_from_name(method).map_err(param_error)?;
    let kw = convert::keywords(kwargs).map_err(param_error)?;
    params::build(method, kw).map_err(param_error)
}

/// Runs the pipeline on `source` with the GIL released; raises the callback's exception if it
/// raised one.
fn run_pipeline(
    py: Python<'_>,
    source: &dyn FrameSource,
    params: &DepthParams,
    progress: Option<Py<PyAny>>,
) -> PyResult<(CoreResult, f64)> {
    params::check_for_stack(params, source.n_apertures()).map_err(param_error)?;
    let progress = PyProgress::new(progress);
    let t = Instant::now();
    let source = interruptible(source, &progress);
    let outcome = py.detach(|| catch(|| estimate_depth(&source, params, &progress)));
    if let Some(e) = progress.take_error() {
        return Err(e);
    }
    let result = outcome
        .map_err(panic_error)?
        .map_err(|e| pipeline_error(&e))?;
    Ok((result, t.elapsed().as_secs_f64()))
}

fn new_result(
    result: CoreResult,
    params: DepthParams,
    origin: Origin,
    depth_s: f64,
    wall_s: f64,
) -> PyDepthResult {
    // The command line's summary; no files were written (0 s of outputs).
    let times = dualbracket::depth::Times {
        depth_s,
        ..Default::default()
    };
    let mut lines = summarise(&result, &times, wall_s);
    if let Origin::Stack(stack) = &origin {
        // The first lines as run_depth has them: the stack, then any frame that decoded
        // with errors (named; strict refusal is depth_to_folder's).
        lines.insert(0, format!("stack: {}", stack.dir.display()));
        if let Ok(Some(line)) = dualbracket::damaged::frames_with_errors(stack, false) {
            lines.insert(1, line);
        }
    }
    PyDepthResult {
        result,
        params,
        origin,
        lines,
        arrays: Arrays::new(),
        depth_s,
        wall_s,
    }
}

/// A path, or a Stack from `open_stack`, as an open stack.
fn stack_of(py: Python<'_>, path_or_stack: &Bound<'_, PyAny>) -> PyResult<Arc<Stack>> {
    if let Ok(s) = path_or_stack.cast::<PyStack>() {
        return Ok(s.get().inner.clone());
    }
    let path: PathBuf = path_or_stack.extract().map_err(|_| {
        convert::argument_error(
            "path_or_stack",
            "a path or a dualbracket.Stack",
            path_or_stack,
        )
    })?;
    let opened = py.detach(|| catch(|| Stack::open(&path)));
    let stack = opened
        .map_err(panic_error)?
        .map_err(|e| io_error(&e, e.to_string()))?;
    Ok(Arc::new(stack))
}

/// depth(path_or_stack, method="dual", progress=None, **params)
/// --
///
/// The native call behind dualbracket.depth (see its docstring).
#[pyfunction]
#[pyo3(signature = (path_or_stack, method = "dual", progress = None, **params))]
pub fn depth(
    py: Python<'_>,
    path_or_stack: &Bound<'_, PyAny>,
    method: &str,
    progress: Option<Py<PyAny>>,
    params: Option<&Bound<'_, PyDict>>,
) -> PyResult<PyDepthResult> {
    let t0 = Instant::now();
    let p = build_params(method, params)?;
    let stack = stack_of(py, path_or_stack)?;
    let (result, depth_s) = run_pipeline(py, stack.as_ref(), &p, progress)?;
    Ok(new_result(
        result,
        p,
        Origin::Stack(stack),
        depth_s,
        t0.elapsed().as_secs_f64(),
    ))
}

/// depth_to_folder(path_or_stack, out_dir, method="dual", force=False, strict=False, sheet=True, progress=None, **params)
/// --
///
/// The whole `dualbracket depth` command (library call `run_depth`): opens the stack, runs
/// the pipeline and writes every output into out_dir as the command line does. Returns the
/// summary dict (the maps are in the files). Behind dualbracket.depth_many and the Dask
/// example.
#[pyfunction]
#[pyo3(signature = (path_or_stack, out_dir, method = "dual", force = false, strict = false, sheet = true, progress = None, **params))]
#[allow(clippy::too_many_arguments)]
pub fn depth_to_folder<'py>(
    py: Python<'py>,
    path_or_stack: &Bound<'py, PyAny>,
    out_dir: PathBuf,
    method: &str,
    force: bool,
    strict: bool,
    sheet: bool,
    progress: Option<Py<PyAny>>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let t0 = Instant::now();
    let p = build_params(method, params)?;
    refuse_existing(&out_dir, force)?;
    let stack = stack_of(py, path_or_stack)?;
    params::check_for_stack(&p, stack.n_apertures).map_err(param_error)?;
    let progress = PyProgress::new(progress);
    let options = DepthOptions {
        force,
        strict,
        sheet,
    };
    let outcome = py.detach(|| catch(|| run_depth(&stack, &out_dir, &p, options, &progress, t0)));
    if let Some(e) = progress.take_error() {
        return Err(e);
    }
    let run = outcome
        .map_err(panic_error)?
        .map_err(|e| chain_error(e.as_ref()))?;
    let wall_s = t0.elapsed().as_secs_f64();
    let mut r = new_result(run.result, p, Origin::Stack(stack), 0.0, wall_s);
    r.lines = run.summary;
    let d = summary_dict(py, &r)?;
    // run_depth times the pipeline inside its summary lines only.
    d.set_item("depth_s", py.None())?;
    d.set_item("out_dir", out_dir.display().to_string())?;
    Ok(d)
}

/// A frame of `depth_from_arrays` as borrowed pixels (the array must be C-contiguous; the
/// Python wrapper makes it so).
fn frame_of<'a>(
    i: usize,
    a: &'a Bound<'_, PyUntypedArray>,
    k: usize,
    ap: usize,
) -> PyResult<ArrayFrame<'a>> {
    let shape = a.shape().to_vec();
    let (h, w, c) = match shape.as_slice() {
        [h, w] => (*h, *w, 1),
        [h, w, c] => (*h, *w, *c),
        _ => {
            return Err(PyValueError::new_err(format!(
                "frames[{i}]: shape {shape:?}; give H×W grey or H×W×3 RGB"
            )))
        }
    };
    if !a.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "frames[{i}]: not C-contiguous (numpy.ascontiguousarray makes it so)"
        )));
    }
    let n = h * w * c;
    let dtype = a.dtype();
    let py = a.py();
    // SAFETY: the array is C-contiguous with `n` elements of the dtype checked just before
    // each cast; the caller keeps it alive (and the wrapper does not touch it) during the run.
    let ptr = unsafe { (*a.as_array_ptr()).fields.data };
    let pixels = if dtype.is_equiv_to(&numpy::dtype::<u8>(py)) {
        Pixels::U8(unsafe { std::slice::from_raw_parts(ptr as *const u8, n) })
    } else if dtype.is_equiv_to(&numpy::dtype::<u16>(py)) {
        Pixels::U16(unsafe { std::slice::from_raw_parts(ptr as *const u16, n) })
    } else if dtype.is_equiv_to(&numpy::dtype::<f32>(py)) {
        Pixels::F32(unsafe { std::slice::from_raw_parts(ptr as *const f32, n) })
    } else {
        return Err(PyTypeError::new_err(format!(
            "frames[{i}]: dtype {} (give uint8, uint16 or float32 in [0, 1])",
            dtype
        )));
    };
    Ok(ArrayFrame {
        pixels,
        width: w,
        height: h,
        channels: c,
        focus_index: k,
        aperture_index: ap,
    })
}

/// Per-frame or per-group values for `depth_from_arrays`.
fn metadata(values: Option<Vec<f64>>, n_frames: usize) -> Option<Metadata> {
    values.map(|v| {
        if v.len() == n_frames {
            Metadata::PerFrame(v)
        } else {
            Metadata::PerGroup(v)
        }
    })
}

/// depth_from_arrays(frames, focus_index, aperture_index, focus_distance_m=None, f_number=None, focal_length_mm=None, sensor_width_mm=None, method="dual", progress=None, **params)
/// --
///
/// The native call behind dualbracket.depth_from_arrays (see its docstring).
#[pyfunction]
#[pyo3(signature = (frames, focus_index, aperture_index, focus_distance_m = None, f_number = None, focal_length_mm = None, sensor_width_mm = None, method = "dual", progress = None, **params))]
#[allow(clippy::too_many_arguments)]
pub fn depth_from_arrays(
    py: Python<'_>,
    frames: Vec<Bound<'_, PyUntypedArray>>,
    focus_index: Vec<usize>,
    aperture_index: Vec<usize>,
    focus_distance_m: Option<Vec<f64>>,
    f_number: Option<Vec<f64>>,
    focal_length_mm: Option<f64>,
    sensor_width_mm: Option<f64>,
    method: &str,
    progress: Option<Py<PyAny>>,
    params: Option<&Bound<'_, PyDict>>,
) -> PyResult<PyDepthResult> {
    let t0 = Instant::now();
    let p = build_params(method, params)?;
    let n = frames.len();
    for (name, len) in [
        ("focus_index", focus_index.len()),
        ("aperture_index", aperture_index.len()),
    ] {
        if len != n {
            return Err(PyValueError::new_err(format!(
                "{name}: {len} values for {n} frames (one per frame)"
            )));
        }
    }
    let mut list = Vec::with_capacity(n);
    for (i, a) in frames.iter().enumerate() {
        list.push(frame_of(i, a, focus_index[i], aperture_index[i])?);
    }
    let optics = Optics {
        focus_distance_m: metadata(focus_distance_m, n),
        f_number: metadata(f_number, n),
        focal_length_mm,
        sensor_width_mm,
    };
    let source = ArraySource::new(list, optics).map_err(PyValueError::new_err)?;
    let (result, depth_s) = run_pipeline(py, &source, &p, progress)?;
    let origin = Origin::Arrays {
        focal_length_mm: source.focal_length_mm(),
        sensor_width_mm: source.sensor_width_mm(),
        focus_distances_m: source.focus_distances_m(),
        f_numbers: source.f_numbers(),
    };
    Ok(new_result(
        result,
        p,
        origin,
        depth_s,
        t0.elapsed().as_secs_f64(),
    ))
}

/// evaluate(stack, out_or_result, border=0)
/// --
///
/// The native call behind dualbracket.evaluate: `dualbracket eval STACK OUT`'s metrics as a
/// JSON text. A DepthResult is written to a temporary folder first (the maps alone, through
/// the command line's writers), so its metrics are those of the files it would save.
#[pyfunction]
#[pyo3(signature = (stack, out_or_result, border = 0))]
pub fn evaluate(
    py: Python<'_>,
    stack: &Bound<'_, PyAny>,
    out_or_result: &Bound<'_, PyAny>,
    border: usize,
) -> PyResult<String> {
    let stack_dir: PathBuf = match stack.cast::<PyStack>() {
        Ok(s) => s.get().inner.dir.clone(),
        Err(_) => stack.extract().map_err(|_| {
            convert::argument_error("stack", "a path or a dualbracket.Stack", stack)
        })?,
    };
    let result = out_or_result.cast::<PyDepthResult>().ok();
    let out_dir: Option<PathBuf> = match result {
        Some(_) => None,
        None => Some(out_or_result.extract().map_err(|_| {
            convert::argument_error(
                "out_or_result",
                "an output folder or a DepthResult",
                out_or_result,
            )
        })?),
    };
    let result = result.map(|r| r.get());
    let outcome = py.detach(|| {
        catch(|| -> anyhow::Result<String> {
            let evaluation = match (result, &out_dir) {
                (Some(r), _) => {
                    let tmp = tempfile::tempdir()?;
                    outputs::write_depth_outputs(tmp.path(), &r.result, None, &[])?;
                    let mut e = dualbracket::eval::evaluate(&stack_dir, tmp.path(), border)?;
                    e.out = String::new();
                    e
                }
                (None, Some(out)) => dualbracket::eval::evaluate(&stack_dir, out, border)?,
                (None, None) => unreachable!("one of the two is set"),
            };
            Ok(serde_json::to_string(&evaluation)?)
        })
    });
    outcome
        .map_err(panic_error)?
        .map_err(|e| chain_error(e.as_ref()))
}
