//! `simulate`: the physically based simulator (`dualbracket simulate`) with the command line's
//! options as keywords, its frames and ground truth returned as arrays, or written to a
//! stack folder. Defaults are the simulator's own (`SimConfig::default()`, shown by
//! `simulate_defaults()`).

use std::path::PathBuf;

use numpy::PyArray1;
use pyo3::exceptions::{PyFileExistsError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList};

use dualbracket_sim::{
    canon_f_numbers, render_stack_in_memory, EffectsConfig, PreparedScene, SceneKind, SimConfig,
    TextureFamily,
};

use super::convert;
use super::errors::{chain_error, panic_error};

/// The keywords `simulate` takes, each with the command line's meaning.
const OPTIONS: &[&str] = &[
    "width",
    "height",
    "focus_steps",
    "apertures",
    "f_numbers",
    "breathing",
    "lossless",
    "seed",
    "textures",
    "noise",
    "jpeg",
];

fn bad(name: &str, message: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{name}: {message}"))
}

fn count(name: &str, v: &Bound<'_, PyAny>) -> PyResult<usize> {
    if v.is_instance_of::<PyBool>() {
        return Err(convert::argument_error(name, "an integer", v));
    }
    let i: i64 = v
        .extract()
        .map_err(|_| convert::argument_error(name, "an integer", v))?;
    usize::try_from(i).map_err(|_| bad(name, format!("must not be negative, got {i}")))
}

fn number(name: &str, v: &Bound<'_, PyAny>) -> PyResult<f64> {
    if v.is_instance_of::<PyBool>() {
        return Err(convert::argument_error(name, "a number", v));
    }
    let x: f64 = v
        .extract()
        .map_err(|_| convert::argument_error(name, "a number", v))?;
    if !x.is_finite() {
        return Err(bad(name, format!("must be finite, got {x}")));
    }
    Ok(x)
}

/// The simulator's configuration for `scene` and the keywords, as `dualbracket simulate`
/// builds it (without a noise preset the simulator's plain default effects).
fn config(scene: &str, options: Option<&Bound<'_, PyDict>>) -> PyResult<SimConfig> {
    let mut c = SimConfig {
        scene: SceneKind::from_name(scene).map_err(|e| bad("scene", e))?,
        ..SimConfig::default()
    };
    let (mut apertures, mut f_numbers, mut noise, mut jpeg, mut lossless) =
        (None, None, None, None, false);
    if let Some(options) = options {
        for (k, v) in options.iter() {
            let name: String = k.extract()?;
            match name.as_str() {
                "width" => c.camera.width = count(&name, &v)?,
                "height" => c.camera.height = count(&name, &v)?,
                "focus_steps" => c.bracket.n_focus = count(&name, &v)?,
                "apertures" => apertures = Some(count(&name, &v)?),
                "f_numbers" => {
                    let list: Vec<f64> = v
                        .extract()
                        .map_err(|_| convert::argument_error(&name, "a list of numbers", &v))?;
                    f_numbers = Some(list);
                }
                "breathing" => c.effects.breathing_factor = number(&name, &v)?,
                "lossless" => {
                    lossless = v
                        .extract()
                        .map_err(|_| convert::argument_error(&name, "True or False", &v))?
                }
                "seed" => c.seed = count(&name, &v)? as u64,
                "textures" => {
                    let t: PathBuf = v.extract().map_err(|_| {
                        convert::argument_error(
                            &name,
                            "\"procedural\", \"photolike\" or a folder",
                            &v,
                        )
                    })?;
                    c.textures = TextureFamily::from_arg(&t.to_string_lossy());
                }
                "noise" if v.is_none() => {}
                "noise" => {
                    let sigma = number(&name, &v)?;
                    if sigma < 0.0 {
                        return Err(bad(&name, "must not be negative"));
                    }
                    noise = Some(sigma);
                }
                "jpeg" if v.is_none() => {}
                "jpeg" => {
                    let q = count(&name, &v)?;
                    if !(1..=100).contains(&q) {
                        return Err(bad(&name, format!("quality must be 1..=100, got {q}")));
                    }
                    jpeg = Some(q as u8);
                }
                other => {
                    return Err(PyTypeError::new_err(format!(
                        "unknown simulate option {other:?} (known: {})",
                        OPTIONS.join(", ")
                    )))
                }
            }
        }
    }
    if apertures.is_some() && f_numbers.is_some() {
        return Err(bad("apertures", "give apertures or f_numbers, not both"));
    }
    if let Some(f) = f_numbers {
        c.bracket.f_numbers = f;
    } else if let Some(n) = apertures {
        c.bracket.f_numbers = canon_f_numbers(n);
    }
    let breathing = c.effects.breathing_factor;
    match noise {
        // The camera preset: demosaiced noise, exposure jitter, JPEG unless lossless.
        Some(sigma) => {
            let quality = jpeg.unwrap_or(EffectsConfig::default().jpeg_quality);
            c.effects = EffectsConfig::camera(sigma, (!lossless).then_some(quality));
        }
        None => {
            if jpeg.is_some() {
                return Err(bad("jpeg", "needs noise= (the camera preset)"));
            }
            c.effects.lossless = lossless;
        }
    }
    c.effects.breathing_factor = breathing;
    c.validate()
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(c)
}

/// The simulator's default options (SimConfig::default()) under simulate()'s keywords.
#[pyfunction]
pub fn simulate_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let c = SimConfig::default();
    let d = PyDict::new(py);
    d.set_item("width", c.camera.width)?;
    d.set_item("height", c.camera.height)?;
    d.set_item("focus_steps", c.bracket.n_focus)?;
    d.set_item("apertures", c.bracket.f_numbers.len())?;
    d.set_item("f_numbers", c.bracket.f_numbers.clone())?;
    d.set_item("breathing", c.effects.breathing_factor)?;
    d.set_item("lossless", c.effects.lossless)?;
    d.set_item("seed", c.seed)?;
    d.set_item("textures", "procedural")?;
    d.set_item("noise", py.None())?;
    d.set_item("jpeg", py.None())?;
    Ok(d)
}

/// simulate(scene, out=None, force=False, progress=None, **options)
/// --
///
/// The native call behind dualbracket.simulate (see its docstring). With out: writes the
/// stack and returns its folder; else returns a dict of arrays.
#[pyfunction]
#[pyo3(signature = (scene, out = None, force = false, progress = None, **options))]
pub fn simulate<'py>(
    py: Python<'py>,
    scene: &str,
    out: Option<PathBuf>,
    force: bool,
    progress: Option<Py<PyAny>>,
    options: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let c = config(scene, options)?;
    if let Some(out) = out {
        // As `dualbracket simulate`: a folder holding a stack is only replaced with force.
        let manifest = out.join(dualbracket_sim::stack::MANIFEST);
        if manifest.exists() && !force {
            return Err(PyFileExistsError::new_err((
                17,
                "already holds a stack (bracket.json); pass force=True to replace it".to_string(),
                out.display().to_string(),
            )));
        }
        let report = super::progress::PyProgress::new(progress);
        let total = (c.bracket.n_focus * c.bracket.f_numbers.len()) as u64;
        use dualbracket_core::Progress;
        report.stage("simulating", total);
        let tick = |_done: usize, _total: usize| report.advance(1);
        let written = py.detach(|| {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                dualbracket_sim::write_stack(&out, &c, Some(&tick))
            }))
        });
        if let Some(e) = report.take_error() {
            return Err(e);
        }
        written.map_err(panic_error)?.map_err(|e| chain_error(&e))?;
        report.finish_stage();
        return Ok(out.into_pyobject(py)?.into_any());
    }
    let rendered = py.detach(|| {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let prepared = PreparedScene::new(&c)?;
            let frames = render_stack_in_memory(&prepared);
            Ok::<_, dualbracket_sim::SimError>((prepared, frames))
        }))
    });
    let (prepared, frames) = rendered
        .map_err(panic_error)?
        .map_err(|e| chain_error(&e))?;
    let manifest = dualbracket_sim::stack::manifest(&prepared);
    let d = PyDict::new(py);
    let arrays = PyList::empty(py);
    for f in &frames {
        arrays.append(convert::rgb(py, f)?)?;
    }
    d.set_item("frames", arrays)?;
    let e = &manifest.frames;
    d.set_item(
        "focus_index",
        e.iter().map(|f| f.focus_index).collect::<Vec<_>>(),
    )?;
    d.set_item(
        "aperture_index",
        e.iter().map(|f| f.aperture_index).collect::<Vec<_>>(),
    )?;
    d.set_item(
        "focus_distance_m",
        e.iter().map(|f| f.focus_distance_m).collect::<Vec<_>>(),
    )?;
    d.set_item("f_number", e.iter().map(|f| f.f_number).collect::<Vec<_>>())?;
    d.set_item("focal_length_mm", manifest.focal_length_mm)?;
    d.set_item("sensor_width_mm", manifest.sensor_width_mm)?;
    let scene = &prepared.scene;
    let gt = PyDict::new(py);
    gt.set_item("depth_m", convert::plane(py, &scene.reference_depth_m())?)?;
    gt.set_item(
        "focus_index",
        convert::plane(py, &dualbracket_sim::stack::focus_index_map(&prepared))?,
    )?;
    gt.set_item("sharp", convert::rgb(py, &scene.reference_sharp())?)?;
    let low: Vec<bool> = scene
        .reference_low_texture()
        .iter()
        .map(|&v| v > 127)
        .collect();
    let low = PyArray1::from_vec(py, low);
    gt.set_item(
        "low_texture",
        numpy::PyArrayMethods::reshape(&low, [scene.height, scene.width])?,
    )?;
    gt.set_item("magnification", prepared.magnification.clone())?;
    d.set_item("ground_truth", gt)?;
    Ok(d.into_any())
}
