//! `open_stack`: the stack loader (bracket.json, else EXIF and file order) and what it
//! assumed, as a `Stack` object that `depth()` also takes.

use std::path::PathBuf;
use std::sync::Arc;

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use dualbracket_core::LoadRequest;
use dualbracket_io::{Stack, StackOrigin};

use super::convert;
use super::errors::{io_error, panic_error};

/// A validated dual bracketing on disk (from open_stack): its grid, optics and what the
/// loader assumed. Pass it to depth() to use it without opening it again.
///
/// Attributes:
///     path (str): the stack folder.
///     width, height (int): frame size in pixels.
///     n_focus, n_apertures (int): focus steps (0 = nearest) and apertures (0 = widest).
///     focus_distances_m, f_numbers (list[float] or None): per step / aperture, when known.
///     focal_length_mm, sensor_width_mm (float or None).
///     assumptions (list[str]): what the loader assumed, one sentence each.
///     origin (str): "manifest" (bracket.json) or "fallback" (EXIF, file names and order).
///     frames (list[dict]): per frame: file, path, focus_index, aperture_index and the
///         manifest's optional fields.
///     ground_truth (dict or None): a simulated stack's ground-truth file names.
#[pyclass(module = "dualbracket", name = "Stack", frozen)]
pub struct PyStack {
    pub inner: Arc<Stack>,
}

#[pymethods]
impl PyStack {
    #[getter]
    fn path(&self) -> String {
        self.inner.dir.display().to_string()
    }
    #[getter]
    fn width(&self) -> usize {
        self.inner.width
    }
    #[getter]
    fn height(&self) -> usize {
        self.inner.height
    }
    #[getter]
    fn n_focus(&self) -> usize {
        self.inner.n_focus
    }
    #[getter]
    fn n_apertures(&self) -> usize {
        self.inner.n_apertures
    }
    #[getter]
    fn focus_distances_m(&self) -> Option<Vec<f64>> {
        self.inner.focus_distances_m.clone()
    }
    #[getter]
    fn f_numbers(&self) -> Option<Vec<f64>> {
        self.inner.f_numbers.clone()
    }
    #[getter]
    fn focal_length_mm(&self) -> Option<f64> {
        self.inner.focal_length_mm
    }
    #[getter]
    fn sensor_width_mm(&self) -> Option<f64> {
        self.inner.sensor_width_mm
    }
    #[getter]
    fn assumptions(&self) -> Vec<String> {
        self.inner.assumptions.clone()
    }
    #[getter]
    fn origin(&self) -> &'static str {
        match self.inner.origin {
            StackOrigin::Manifest => "manifest",
            StackOrigin::Fallback => "fallback",
        }
    }
    #[getter]
    fn frames<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        for f in &self.inner.frames {
            let d = PyDict::new(py);
            let e = &f.entry;
            d.set_item("file", &e.file)?;
            d.set_item("path", f.path.display().to_string())?;
            d.set_item("focus_index", e.focus_index)?;
            d.set_item("aperture_index", e.aperture_index)?;
            d.set_item("focus_distance_m", e.focus_distance_m)?;
            d.set_item("f_number", e.f_number)?;
            d.set_item("focal_length_mm", e.focal_length_mm)?;
            d.set_item("exposure_time_s", e.exposure_time_s)?;
            d.set_item("iso", e.iso)?;
            list.append(d)?;
        }
        Ok(list)
    }
    #[getter]
    fn ground_truth<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(g) = &self.inner.ground_truth else {
            return Ok(None);
        };
        let d = PyDict::new(py);
        d.set_item("depth_m", g.depth_m.clone())?;
        d.set_item("focus_index", g.focus_index.clone())?;
        d.set_item("sharp", g.sharp.clone())?;
        d.set_item("low_texture", g.low_texture.clone())?;
        d.set_item("disparity", g.disparity.clone())?;
        Ok(Some(d))
    }

    /// read_frame(focus_index, aperture_index)
    /// --
    ///
    /// Frame (focus_index, aperture_index) as the pipeline reads it: an H×W×3 uint8 RGB array
    /// (grey files repeated over the three channels).
    fn read_frame<'py>(
        &self,
        py: Python<'py>,
        focus_index: usize,
        aperture_index: usize,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (n, m) = (self.inner.n_focus, self.inner.n_apertures);
        if focus_index >= n || aperture_index >= m {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!(
                "frame ({focus_index}, {aperture_index}) is outside the stack's {n} focus steps × {m} apertures"
            )));
        }
        let stack = self.inner.clone();
        let frame = py
            .detach(|| {
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    stack.load_frame(focus_index, aperture_index, LoadRequest::new(true))
                }))
            })
            .map_err(panic_error)?
            .map_err(|e| io_error(&e, e.to_string()))?;
        let rgb = frame
            .rgb
            .unwrap_or_else(|| dualbracket_core::grey_to_rgb(&frame.luma.plane()));
        convert::rgb(py, &rgb)
    }

    fn __len__(&self) -> usize {
        self.inner.frames.len()
    }

    fn __repr__(&self) -> String {
        let s = &self.inner;
        format!(
            "<dualbracket.Stack {} : {} focus steps x {} apertures, {}x{} px, {}{}>",
            s.dir.display(),
            s.n_focus,
            s.n_apertures,
            s.width,
            s.height,
            self.origin(),
            if s.assumptions.is_empty() {
                String::new()
            } else {
                format!(", {} assumptions", s.assumptions.len())
            }
        )
    }
}

/// open_stack(path)
/// --
///
/// The native call behind dualbracket.open_stack (see its docstring).
#[pyfunction]
pub fn open_stack(py: Python<'_>, path: PathBuf) -> PyResult<PyStack> {
    let stack = py
        .detach(|| std::panic::catch_unwind(|| Stack::open(&path)))
        .map_err(panic_error)?
        .map_err(|e| io_error(&e, e.to_string()))?;
    Ok(PyStack {
        inner: Arc::new(stack),
    })
}
