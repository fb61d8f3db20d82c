//! The one place where the Python keywords meet [`DepthParams`]: every field of the core's
//! parameters as a keyword (nested structs flattened with their field's name as a prefix,
//! e.g. `inpaint_tolerance` for `inpaint.tolerance`), its kind, a line of help, and how it is
//! read from and written into a `DepthParams`.
//!
//! Defaults are never written here: [`defaults`] reads them from the core
//! (`DepthParams::default()` for the dual method, `DepthParams::thesis()` for the thesis's),
//! and a keyword the caller does not give keeps the method's value. When the core's
//! `DepthParams` changes shape, this file is the one to adapt; the test
//! `every_field_has_a_keyword` fails when a field has no keyword.
//!
//! Plain Rust (no PyO3): the extension converts each Python value to a [`Value`] of the
//! keyword's [`Kind`], so the mapping and its checks are tested by `cargo test`.

use dualbracket_core::{ApertureWeights, DepthParams, Method, Operator};

/// A keyword's value, as the extension hands it over.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Floats(Vec<f64>),
}

/// What a keyword accepts (the extension converts Python values by it; the stubs say it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Bool,
    /// A non-negative integer.
    Count,
    /// A non-negative integer or `None`.
    OptionalCount,
    Float,
    OptionalFloat,
    /// One of these names.
    Choice(&'static [&'static str]),
    /// "thesis", "uniform", or one weight per aperture (widest first).
    Weights,
}

/// One keyword of `depth()`.
pub struct Param {
    pub name: &'static str,
    pub kind: Kind,
    /// One line for `help()` and the docs.
    pub help: &'static str,
    get: fn(&DepthParams) -> Value,
    /// Writes a value already converted to `kind`; `Err` says what is wrong with it (the
    /// caller prefixes the keyword's name).
    set: fn(&mut DepthParams, Value) -> Result<(), String>,
}

/// A rejected keyword: its name and why.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamError {
    /// No such keyword (Python: `TypeError`).
    Unknown(String),
    /// The value is of the wrong type (Python: `TypeError`).
    Type { name: String, message: String },
    /// The value is out of range (Python: `ValueError`).
    Value { name: String, message: String },
}

impl std::fmt::Display for ParamError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ParamError::Unknown(name) => {
                write!(
                    f,
                    "unknown parameter {name:?} (see dualbracket.default_params())"
                )
            }
            ParamError::Type { name, message } | ParamError::Value { name, message } => {
                write!(f, "{name}: {message}")
            }
        }
    }
}

const METHODS: &[&str] = &["dual", "thesis"];
const OPERATORS: &[&str] = &["teng", "lapm", "glv", "sml"];

fn operator_name(o: Operator) -> &'static str {
    o.name()
}

/// The method's own parameters, before any keyword: the core's defaults.
pub fn base(method: Method) -> DepthParams {
    match method {
        Method::Dual => DepthParams::default(),
        Method::Thesis => DepthParams::thesis(),
    }
}

/// `"dual"` or `"thesis"` as a [`Method`].
pub fn method_from_name(name: &str) -> Result<Method, ParamError> {
    Method::from_name(name).ok_or_else(|| ParamError::Value {
        name: "method".into(),
        message: format!("unknown method {name:?} (known: {})", METHODS.join(", ")),
    })
}

pub fn method_name(method: Method) -> &'static str {
    match method {
        Method::Dual => "dual",
        Method::Thesis => "thesis",
    }
}

// Converters from an already-kinded value; the extension only produces the kind's variants.
fn bool_of(v: Value) -> Result<bool, String> {
    match v {
        Value::Bool(b) => Ok(b),
        other => Err(format!("expected True or False, got {other:?}")),
    }
}
fn count_of(v: Value) -> Result<usize, String> {
    match v {
        Value::Int(i) if i >= 0 => usize::try_from(i).map_err(|_| format!("{i} is too large")),
        Value::Int(i) => Err(format!("must not be negative, got {i}")),
        other => Err(format!("expected an integer, got {other:?}")),
    }
}
fn optional_count_of(v: Value) -> Result<Option<usize>, String> {
    match v {
        Value::None => Ok(None),
        v => count_of(v).map(Some),
    }
}
fn float_of(v: Value) -> Result<f64, String> {
    match v {
        Value::Float(x) if x.is_finite() => Ok(x),
        Value::Int(i) => Ok(i as f64),
        Value::Float(x) => Err(format!("must be finite, got {x}")),
        other => Err(format!("expected a number, got {other:?}")),
    }
}
fn positive(x: f64) -> Result<f64, String> {
    if x > 0.0 {
        Ok(x)
    } else {
        Err(format!("must be positive, got {x}"))
    }
}
fn non_negative(x: f64) -> Result<f64, String> {
    if x >= 0.0 {
        Ok(x)
    } else {
        Err(format!("must not be negative, got {x}"))
    }
}
fn at_least_one(n: usize) -> Result<usize, String> {
    if n >= 1 {
        Ok(n)
    } else {
        Err("must be at least 1".into())
    }
}
fn odd(n: usize) -> Result<usize, String> {
    if n % 2 == 1 {
        Ok(n)
    } else {
        Err(format!("must be odd and positive, got {n}"))
    }
}
fn str_of(v: Value) -> Result<String, String> {
    match v {
        Value::Str(s) => Ok(s),
        other => Err(format!("expected a name, got {other:?}")),
    }
}

/// An `f32` field as the shortest decimal that is the same `f32` (0.001, not
/// 0.0010000000474974513): what a person wrote, and it converts back to the same bits.
fn f32_value(x: f32) -> Value {
    Value::Float(x.to_string().parse().unwrap_or(x as f64))
}

fn weights_value(w: &ApertureWeights) -> Value {
    match w {
        ApertureWeights::Thesis => Value::Str("thesis".into()),
        ApertureWeights::Uniform => Value::Str("uniform".into()),
        ApertureWeights::Custom(list) => Value::Floats(
            list.iter()
                .map(|&x| x.to_string().parse().unwrap_or(x as f64))
                .collect(),
        ),
    }
}
fn weights_of(v: Value) -> Result<ApertureWeights, String> {
    match v {
        Value::Str(s) if s == "thesis" => Ok(ApertureWeights::Thesis),
        Value::Str(s) if s == "uniform" => Ok(ApertureWeights::Uniform),
        Value::Str(s) => Err(format!(
            "unknown weights {s:?} (known: thesis, uniform, or one number per aperture)"
        )),
        Value::Floats(list) => {
            if list.is_empty() {
                return Err("needs one weight per aperture, got none".into());
            }
            if let Some(bad) = list.iter().find(|w| !(w.is_finite() && **w > 0.0)) {
                return Err(format!(
                    "every weight must be positive and finite, got {bad}"
                ));
            }
            Ok(ApertureWeights::Custom(
                list.into_iter().map(|w| w as f32).collect(),
            ))
        }
        other => Err(format!(
            "expected \"thesis\", \"uniform\" or a list of numbers, got {other:?}"
        )),
    }
}

/// Declares one keyword: name, kind, help, the field's path, and how a value reaches it.
macro_rules! param {
    ($name:literal, $kind:expr, $help:literal, |$p:ident| $get:expr, |$q:ident, $v:ident| $set:expr) => {
        Param {
            name: $name,
            kind: $kind,
            help: $help,
            get: |$p: &DepthParams| $get,
            set: |$q: &mut DepthParams, $v: Value| {
                $set;
                Ok(())
            },
        }
    };
}

/// Every keyword, in the order `help()` lists them.
pub static PARAMS: &[Param] = &[
    param!("normalise_luminance", Kind::Bool,
        "scale each frame's luma to the reference frame's mean (step 1)",
        |p| Value::Bool(p.normalise_luminance),
        |p, v| p.normalise_luminance = bool_of(v)?),
    param!("window", Kind::Count,
        "thesis method: gray-level-variance window side, odd (step 2)",
        |p| Value::Int(p.focus.window as i64),
        |p, v| p.focus.window = odd(count_of(v)?)?),
    param!("mean_window", Kind::Count,
        "thesis method: mean filter over the focus measure, odd; 1 = off (step 2)",
        |p| Value::Int(p.focus.mean_window as i64),
        |p, v| p.focus.mean_window = odd(count_of(v)?)?),
    param!("weights", Kind::Weights,
        "aperture weights W_a: \"thesis\" (1/a), \"uniform\", or one per aperture, widest first (step 4)",
        |p| weights_value(&p.weights),
        |p, v| p.weights = weights_of(v)?),
    param!("credibility_threshold", Kind::Float,
        "credibility threshold T in focus steps: pixels above it are unreliable and filled (step 5)",
        |p| f32_value(p.credibility_threshold),
        |p, v| p.credibility_threshold = positive(float_of(v)?)? as f32),
    param!("beta", Kind::Float,
        "TV fidelity trade-off beta, lambda = 1 / (2 beta sum W_a) (step 7)",
        |p| f32_value(p.beta),
        |p, v| p.beta = positive(float_of(v)?)? as f32),
    param!("tv_tau", Kind::Float,
        "Chambolle time step tau (step 7)",
        |p| f32_value(p.tv_tau),
        |p, v| p.tv_tau = positive(float_of(v)?)? as f32),
    param!("tv_tolerance", Kind::Float,
        "TV stopping tolerance, focus steps per pixel (step 7)",
        |p| f32_value(p.tv_tolerance),
        |p, v| p.tv_tolerance = positive(float_of(v)?)? as f32),
    param!("tv_max_iterations", Kind::Count,
        "TV iteration cap (step 7)",
        |p| Value::Int(p.tv_max_iterations as i64),
        |p, v| p.tv_max_iterations = at_least_one(count_of(v)?)?),
    param!("lambda_", Kind::OptionalFloat,
        "TV lambda, overriding the one from beta; None = from beta (step 7)",
        |p| p.lambda.map_or(Value::None, f32_value),
        |p, v| p.lambda = match v { Value::None => None, v => Some(positive(float_of(v)?)? as f32) }),
    param!("inpaint_tolerance", Kind::Float,
        "Laplace fill: CG relative residual to stop at (step 6)",
        |p| Value::Float(p.inpaint.tolerance),
        |p, v| p.inpaint.tolerance = positive(float_of(v)?)?),
    param!("inpaint_max_iterations", Kind::Count,
        "Laplace fill: CG iteration cap (step 6)",
        |p| Value::Int(p.inpaint.max_iterations as i64),
        |p, v| p.inpaint.max_iterations = at_least_one(count_of(v)?)?),
    param!("frames_in_flight", Kind::Count,
        "frames measured but not yet consumed, at most (memory bound)",
        |p| Value::Int(p.frames_in_flight as i64),
        |p, v| p.frames_in_flight = at_least_one(count_of(v)?)?),
    param!("operator", Kind::Choice(OPERATORS),
        "dual method: focus operator, teng (Tenengrad), lapm, glv or sml",
        |p| Value::Str(operator_name(p.dual.operator).into()),
        |p, v| p.dual.operator = {
            let s = str_of(v)?;
            Operator::from_name(&s)
                .ok_or_else(|| format!("unknown operator {s:?} (known: {})", OPERATORS.join(", ")))?
        }),
    param!("radius", Kind::OptionalCount,
        "dual method: focus-measure window radius in px; None = scales with the frame size",
        |p| p.dual.radius.map_or(Value::None, |r| Value::Int(r as i64)),
        |p, v| p.dual.radius = optional_count_of(v)?.map(at_least_one).transpose()?),
    param!("measure_stride", Kind::OptionalCount,
        "dual method: follow the focus curves per block of N x N px; None = from the radius",
        |p| p.dual.measure_stride.map_or(Value::None, |r| Value::Int(r as i64)),
        |p, v| p.dual.measure_stride = optional_count_of(v)?.map(at_least_one).transpose()?),
    param!("align", Kind::Bool,
        "dual method: register the focus steps against focus breathing",
        |p| Value::Bool(p.dual.align),
        |p, v| p.dual.align = bool_of(v)?),
    param!("edge_aware_smoothness", Kind::Float,
        "dual method: edge-aware fill's smoothness weight alpha",
        |p| Value::Float(p.dual.edge_aware.smoothness),
        |p, v| p.dual.edge_aware.smoothness = positive(float_of(v)?)?),
    param!("edge_aware_edge_sigma", Kind::Float,
        "dual method: edge-aware fill's colour difference (0..255) at which a link weakens by e",
        |p| Value::Float(p.dual.edge_aware.edge_sigma),
        |p, v| p.dual.edge_aware.edge_sigma = positive(float_of(v)?)?),
    param!("edge_aware_tolerance", Kind::Float,
        "dual method: edge-aware fill's CG relative residual per level",
        |p| Value::Float(p.dual.edge_aware.tolerance),
        |p, v| p.dual.edge_aware.tolerance = positive(float_of(v)?)?),
    param!("edge_aware_max_iterations", Kind::Count,
        "dual method: edge-aware fill's CG iteration cap per level",
        |p| Value::Int(p.dual.edge_aware.max_iterations as i64),
        |p, v| p.dual.edge_aware.max_iterations = at_least_one(count_of(v)?)?),
    param!("confidence_gain", Kind::Float,
        "dual method: data confidence per unit of credibility",
        |p| f32_value(p.dual.confidence_gain),
        |p, v| p.dual.confidence_gain = positive(float_of(v)?)? as f32),
    param!("inspect_samples", Kind::Count,
        "sample pixels that keep their whole focus x aperture surface (the report's inspector); 0 = none",
        |p| Value::Int(p.inspect_samples as i64),
        |p, v| p.inspect_samples = count_of(v)?),
    param!("gaussian_fit", Kind::Bool,
        "refine each peak by a Gaussian fit; off = the argmax k*",
        |p| Value::Bool(p.gaussian_fit),
        |p, v| p.gaussian_fit = bool_of(v)?),
    param!("edge_aware_fill", Kind::Bool,
        "dual method: the confidence-weighted edge-aware fill; off = the thesis's Laplace fill",
        |p| Value::Bool(p.dual.edge_aware_fill),
        |p, v| p.dual.edge_aware_fill = bool_of(v)?),
    param!("max_regularise_mp", Kind::Float,
        "dual method: frames above this many megapixels are regularised at a working resolution; 0 = never",
        |p| Value::Float(p.dual.max_regularise_mp),
        |p, v| p.dual.max_regularise_mp = non_negative(float_of(v)?)?),
    param!("edge_median", Kind::Bool,
        "dual method: the edge-aware weighted median against halos at occluding edges",
        |p| Value::Bool(p.dual.edge_median),
        |p, v| p.dual.edge_median = bool_of(v)?),
    param!("weighted_rof", Kind::Bool,
        "dual method: TV fidelity weighted per pixel by the confidence (Chambolle-Pock); off = constant",
        |p| Value::Bool(p.dual.weighted_rof),
        |p, v| p.dual.weighted_rof = bool_of(v)?),
    param!("texture_floor", Kind::Float,
        "dual method, < 3 apertures: texture below this share of the median is unreliable; 0 = off",
        |p| f32_value(p.dual.texture_floor),
        |p, v| p.dual.texture_floor = non_negative(float_of(v)?)? as f32),
    param!("region_edges", Kind::Bool,
        "dual method: measure the outlines of textureless regions again, colour-guided",
        |p| Value::Bool(p.dual.region_edges),
        |p, v| p.dual.region_edges = bool_of(v)?),
    param!("thin_lens_bound", Kind::Bool,
        "dual method: pixels whose widest aperture peaks well above the narrowest are the faintest data",
        |p| Value::Bool(p.dual.thin_lens_bound),
        |p, v| p.dual.thin_lens_bound = bool_of(v)?),
    param!("joint_fit_depth", Kind::Bool,
        "dual method: the measured pixels' depth from the joint thin-lens fit of every aperture's peak",
        |p| Value::Bool(p.dual.joint_fit_depth),
        |p, v| p.dual.joint_fit_depth = bool_of(v)?),
    param!("edge_response_budget", Kind::Count,
        "dual method: bytes of widest-aperture responses kept from the focus pass; 0 = always",
        |p| Value::Int(p.dual.edge_response_budget as i64),
        |p, v| p.dual.edge_response_budget = count_of(v)?),
    param!("held_steps_budget", Kind::Count,
        "dual method: bytes of a focus step's frames held for the all-in-focus colour; 0 = none",
        |p| Value::Int(p.dual.held_steps_budget as i64),
        |p, v| p.dual.held_steps_budget = count_of(v)?),
];

/// The keyword called `name`.
pub fn find(name: &str) -> Result<&'static Param, ParamError> {
    PARAMS
        .iter()
        .find(|p| p.name == name)
        .ok_or_else(|| ParamError::Unknown(name.to_string()))
}

/// Every keyword with the method's default value, in [`PARAMS`] order.
pub fn defaults(method: Method) -> Vec<(&'static str, Value)> {
    values(&base(method))
}

/// Every keyword's value in `params`.
pub fn values(params: &DepthParams) -> Vec<(&'static str, Value)> {
    PARAMS.iter().map(|p| (p.name, (p.get)(params))).collect()
}

/// The method's parameters with `keywords` (already converted to their kinds) applied.
pub fn build(method: Method, keywords: Vec<(String, Value)>) -> Result<DepthParams, ParamError> {
    let mut params = base(method);
    for (name, value) in keywords {
        let p = find(&name)?;
        (p.set)(&mut params, value).map_err(|message| ParamError::Value { name, message })?;
    }
    Ok(params)
}

/// Checks that need the stack's shape: one custom weight per aperture (the core asserts it).
pub fn check_for_stack(params: &DepthParams, n_apertures: usize) -> Result<(), ParamError> {
    if let ApertureWeights::Custom(w) = &params.weights {
        if w.len() != n_apertures {
            return Err(ParamError::Value {
                name: "weights".into(),
                message: format!(
                    "{} weights given for a stack of {n_apertures} apertures (one per aperture, widest first)",
                    w.len()
                ),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The field names of a `Debug` dump, with nested structs as `outer.inner`.
    fn debug_fields(text: &str) -> Vec<String> {
        let mut fields = Vec::new();
        let mut stack: Vec<String> = Vec::new();
        for line in text.lines() {
            let indent = line.len() - line.trim_start().len();
            let depth = indent / 4;
            let line = line.trim();
            stack.truncate(depth.saturating_sub(1));
            if let Some((name, rest)) = line.split_once(": ") {
                let path = stack
                    .iter()
                    .cloned()
                    .chain([name.to_string()])
                    .collect::<Vec<_>>()
                    .join(".");
                if rest.ends_with('{') {
                    stack.push(name.to_string());
                } else {
                    fields.push(path);
                }
            }
        }
        fields
    }

    /// Keyword of a field path: nested fields are prefixed by their struct's field, except
    /// the focus-measure windows, which keep the command line's names, and the default
    /// method's own parameters (`dual.…`), which are keywords as they are; `lambda` is a
    /// Python keyword.
    fn keyword_of(path: &str) -> String {
        match path {
            "method" => "method".into(),
            "focus.window" => "window".into(),
            "focus.mean_window" => "mean_window".into(),
            "lambda" => "lambda_".into(),
            p => p.strip_prefix("dual.").unwrap_or(p).replace('.', "_"),
        }
    }

    #[test]
    fn every_field_has_a_keyword() {
        let fields = debug_fields(&format!("{:#?}", DepthParams::default()));
        assert!(fields.len() > 25, "parsed {fields:?}");
        for f in fields {
            let k = keyword_of(&f);
            if k == "method" {
                continue; // depth()'s own argument
            }
            assert!(find(&k).is_ok(), "DepthParams field {f} has no keyword {k}");
        }
    }

    #[test]
    fn defaults_are_the_cores() {
        // Building with no keyword is the core's own value, for both methods.
        assert_eq!(build(Method::Dual, vec![]).unwrap(), DepthParams::default());
        assert_eq!(
            build(Method::Thesis, vec![]).unwrap(),
            DepthParams::thesis()
        );
        // And writing every default back changes nothing.
        for method in [Method::Dual, Method::Thesis] {
            let kw = defaults(method)
                .into_iter()
                .map(|(n, v)| (n.to_string(), v))
                .collect();
            assert_eq!(build(method, kw).unwrap(), base(method));
        }
        let thesis: Vec<_> = defaults(Method::Thesis);
        let dual: Vec<_> = defaults(Method::Dual);
        let differ: Vec<_> = thesis
            .iter()
            .zip(&dual)
            .filter(|(a, b)| a != b)
            .map(|(a, _)| a.0)
            .collect();
        assert_eq!(differ, ["credibility_threshold"]);
        // f32 fields read as the decimal a person wrote.
        let dual = defaults(Method::Dual);
        let tol = dual.iter().find(|(n, _)| *n == "tv_tolerance").unwrap();
        assert_eq!(tol.1, Value::Float(0.001));
    }

    #[test]
    fn keywords_reach_their_fields() {
        let p = build(
            Method::Dual,
            vec![
                ("beta".into(), Value::Float(2.0)),
                ("inpaint_max_iterations".into(), Value::Int(7)),
                ("lambda_".into(), Value::Float(0.5)),
                ("operator".into(), Value::Str("lapm".into())),
                ("weights".into(), Value::Floats(vec![1.0, 0.5])),
                ("radius".into(), Value::Int(4)),
                ("align".into(), Value::Bool(false)),
            ],
        )
        .unwrap();
        assert_eq!(p.beta, 2.0);
        assert_eq!(p.inpaint.max_iterations, 7);
        assert_eq!(p.lambda, Some(0.5));
        assert_eq!(p.dual.operator, Operator::ModifiedLaplacian);
        assert_eq!(p.weights, ApertureWeights::Custom(vec![1.0, 0.5]));
        assert_eq!(p.dual.radius, Some(4));
        assert!(!p.dual.align);
        assert!(check_for_stack(&p, 2).is_ok());
        let e = check_for_stack(&p, 3).unwrap_err();
        assert!(e.to_string().starts_with("weights: 2 weights given"), "{e}");
    }

    #[test]
    fn bad_values_name_the_keyword() {
        for (name, value, says) in [
            ("beta", Value::Float(-1.0), "beta: must be positive"),
            ("window", Value::Int(4), "window: must be odd"),
            ("tv_tau", Value::Float(f64::NAN), "tv_tau: must be finite"),
            (
                "operator",
                Value::Str("sobel".into()),
                "operator: unknown operator",
            ),
            (
                "weights",
                Value::Floats(vec![1.0, 0.0]),
                "weights: every weight must be positive",
            ),
            (
                "measure_stride",
                Value::Int(0),
                "measure_stride: must be at least 1",
            ),
            (
                "frames_in_flight",
                Value::Int(-2),
                "frames_in_flight: must not be negative",
            ),
        ] {
            let e = build(Method::Dual, vec![(name.into(), value)]).unwrap_err();
            assert!(matches!(e, ParamError::Value { .. }), "{e:?}");
            assert!(e.to_string().starts_with(says), "{e} / {says}");
        }
        let e = build(Method::Dual, vec![("betta".into(), Value::Float(1.0))]).unwrap_err();
        assert_eq!(e, ParamError::Unknown("betta".into()));
        assert!(method_from_name("fast")
            .unwrap_err()
            .to_string()
            .starts_with("method:"));
    }
}
