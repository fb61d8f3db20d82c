//! `dualbracket eval STACK --ablation`: one table of the final map's metrics against a
//! synthetic or light-field stack's ground truth, for the thesis method and its own chapter-4
//! experiments (window size, credibility threshold, β, Gaussian fit, aperture weights,
//! luminance normalisation, and table 16's half the apertures / half the focus steps), and
//! for the default method with each of its improvements taken out in turn.

use std::path::Path;
use std::time::Instant;

use anyhow::Result;
use dualbracket_core::{
    estimate_depth, ApertureWeights, DepthParams, FrameSource, NoProgress, Operator, Subset,
};
use dualbracket_io::Stack;
use serde::Serialize;

use dualbracket::eval::Truth;

/// One configuration of the table.
struct Case {
    label: &'static str,
    params: DepthParams,
    /// Every n-th focus step and aperture (1 = all).
    focus_every: usize,
    aperture_every: usize,
}

#[derive(Serialize)]
pub struct Row {
    pub label: String,
    pub mae_steps: f64,
    pub within_1_step: f64,
    pub mae_steps_low_texture: Option<f64>,
    pub absrel: Option<f64>,
    pub disparity_mse: Option<f64>,
    pub bumpiness: Option<f64>,
    pub all_in_focus_psnr_db: Option<f64>,
    pub unreliable_share: f64,
    pub seconds: f64,
}

/// Every case: the thesis's, then the default method's; no sampled focus surfaces.
fn cases() -> Vec<Case> {
    let mut v = thesis_cases();
    v.extend(dual_cases());
    for c in &mut v {
        c.params.inspect_samples = 0;
    }
    v
}

/// A case on every frame.
fn with(label: &'static str, params: DepthParams) -> Case {
    Case {
        label,
        params,
        focus_every: 1,
        aperture_every: 1,
    }
}

/// The thesis method and its chapter-4 experiments.
fn thesis_cases() -> Vec<Case> {
    let thesis = DepthParams::thesis;
    vec![
        with("thesis (docs/design.md#thesis)", thesis()),
        with("thesis, GLV window 5", {
            let mut p = thesis();
            p.focus.window = 5;
            p
        }),
        with("thesis, GLV window 7", {
            let mut p = thesis();
            p.focus.window = 7;
            p
        }),
        with(
            "thesis, threshold T = 0.5",
            DepthParams {
                credibility_threshold: 0.5,
                ..thesis()
            },
        ),
        with(
            "thesis, threshold T = 2",
            DepthParams {
                credibility_threshold: 2.0,
                ..thesis()
            },
        ),
        with(
            "thesis, beta = 0.5",
            DepthParams {
                beta: 0.5,
                ..thesis()
            },
        ),
        with(
            "thesis, beta = 2",
            DepthParams {
                beta: 2.0,
                ..thesis()
            },
        ),
        with(
            "thesis, Gaussian fit off (argmax)",
            DepthParams {
                gaussian_fit: false,
                ..thesis()
            },
        ),
        with(
            "thesis, uniform aperture weights",
            DepthParams {
                weights: ApertureWeights::Uniform,
                ..thesis()
            },
        ),
        with(
            "thesis, no luminance normalisation",
            DepthParams {
                normalise_luminance: false,
                ..thesis()
            },
        ),
        Case {
            label: "thesis, half the apertures",
            params: thesis(),
            focus_every: 1,
            aperture_every: 2,
        },
        Case {
            label: "thesis, half the focus steps",
            params: thesis(),
            focus_every: 2,
            aperture_every: 1,
        },
    ]
}

/// The default method, and each of its improvements taken out.
fn dual_cases() -> Vec<Case> {
    let dual = DepthParams::default;
    // The default method with one of its own parameters changed.
    let dual_with = |change: fn(&mut dualbracket_core::DualParams)| {
        let mut p = dual();
        change(&mut p.dual);
        p
    };
    let mut v = vec![
        with("dual (default: all improvements)", dual()),
        with("dual without alignment", dual_with(|d| d.align = false)),
        with(
            "dual with GLV instead of Tenengrad",
            dual_with(|d| d.operator = Operator::GrayLevelVariance),
        ),
        with(
            "dual with a 3x3 window (radius 1)",
            dual_with(|d| d.radius = Some(1)),
        ),
        with(
            "dual without the Gaussian fit (argmax)",
            DepthParams {
                gaussian_fit: false,
                ..dual()
            },
        ),
        with(
            "dual without the edge-aware median",
            dual_with(|d| d.edge_median = false),
        ),
        with(
            "dual without the textureless-edge pass",
            dual_with(|d| d.region_edges = false),
        ),
        with(
            "dual without the thin-lens bound",
            dual_with(|d| d.thin_lens_bound = false),
        ),
        with(
            "dual with the joint thin-lens fit's depth",
            dual_with(|d| d.joint_fit_depth = true),
        ),
        with(
            "dual with the Laplace fill",
            dual_with(|d| d.edge_aware_fill = false),
        ),
        with(
            "dual with the thesis threshold T = 1",
            DepthParams {
                credibility_threshold: 1.0,
                ..dual()
            },
        ),
        with(
            "dual with constant TV weights (Chambolle)",
            dual_with(|d| d.weighted_rof = false),
        ),
        with(
            "dual with uniform aperture weights",
            DepthParams {
                weights: ApertureWeights::Uniform,
                ..dual()
            },
        ),
    ];
    v.push(Case {
        label: "dual, half the apertures",
        params: dual(),
        focus_every: 1,
        aperture_every: 2,
    });
    v.push(Case {
        label: "dual, half the focus steps",
        params: dual(),
        focus_every: 2,
        aperture_every: 1,
    });
    v.push(Case {
        label: "dual, widest aperture only (a focus stack)",
        params: dual(),
        focus_every: 1,
        aperture_every: usize::MAX,
    });
    v
}

/// Runs every case on `stack_dir` and returns the rows, printing each as it comes.
pub fn ablation(stack_dir: &Path, border: usize, quiet: bool) -> Result<Vec<Row>> {
    let truth = Truth::load(stack_dir)?;
    let stack = Stack::open(stack_dir)?;
    let mut rows = Vec::new();
    for case in cases() {
        let sub = Subset::every(&stack, case.focus_every, case.aperture_every);
        if sub.n_focus() < 2 {
            continue;
        }
        let t = Instant::now();
        let r = estimate_depth(&sub, &case.params, &NoProgress)?;
        let seconds = t.elapsed().as_secs_f64();
        let table: Vec<f64> = sub.focus.iter().map(|&k| k as f64).collect();
        let m = truth.stage("final", &r.focus_index, Some(&table), border);
        let row = Row {
            label: case.label.to_string(),
            mae_steps: m.steps.mae_steps,
            within_1_step: m.steps.within_1_step,
            mae_steps_low_texture: m.steps.mae_steps_low_texture,
            absrel: m.absrel,
            disparity_mse: m.disparity.as_ref().map(|d| d.mse),
            bumpiness: m.disparity.as_ref().map(|d| d.bumpiness),
            all_in_focus_psnr_db: truth.aif_psnr(&r.all_in_focus),
            unreliable_share: r.unreliable.iter().filter(|&&u| u).count() as f64
                / r.unreliable.len().max(1) as f64,
            seconds,
        };
        if !quiet {
            eprintln!("{}", markdown_row(&row));
        }
        rows.push(row);
    }
    Ok(rows)
}

pub const HEADER: &str = "| configuration | mae (steps) | within 1 step | low-texture mae | absrel | disparity MSE | bumpiness | AIF PSNR (dB) | unreliable | time (s) |\n|---|---|---|---|---|---|---|---|---|---|";

pub fn markdown_row(r: &Row) -> String {
    let o = |v: Option<f64>, d: usize| v.map_or("–".to_string(), |v| format!("{v:.d$}"));
    format!(
        "| {} | {:.3} | {:.1}% | {} | {} | {} | {} | {} | {:.1}% | {:.2} |",
        r.label,
        r.mae_steps,
        100.0 * r.within_1_step,
        o(r.mae_steps_low_texture, 2),
        o(r.absrel, 3),
        o(r.disparity_mse, 3),
        o(r.bumpiness, 3),
        o(r.all_in_focus_psnr_db, 1),
        100.0 * r.unreliable_share,
        r.seconds
    )
}
