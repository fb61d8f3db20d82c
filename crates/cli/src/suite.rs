//! `dualbracket eval --suite`: the robustness suite. Simulated stacks over the conditions a
//! real camera brings (scene × texture family × sensor noise × JPEG × focus breathing ×
//! aperture count) and the HCI light field clean, noise-only and camera-like; every cell run
//! with the default method and the thesis method, one table and one JSON file.
//!
//! Defaults are chosen by the suite's worst cells, not by one scene: a method tuned on one
//! simulator's textures does not transfer to photographs.
//!
//! Sizes: `small` (CI: a few cells at 240×160), `standard` (each factor varied about a
//! camera-like base on every scene, plus the light field), `full` (the whole factorial).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use dualbracket_core::metrics::{confidence_metrics, ConfidenceMetrics};
use dualbracket_core::{estimate_depth, DepthParams, DepthResult, NoProgress};
use dualbracket_io::Stack;
use dualbracket_sim::{EffectsConfig, SceneKind, SimConfig, TextureFamily};
use serde::Serialize;

use dualbracket::eval::Truth;

/// How many cells the suite runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SuiteSize {
    Small,
    Standard,
    Full,
}

impl SuiteSize {
    pub fn from_name(name: &str) -> Result<SuiteSize> {
        Ok(match name {
            "small" => SuiteSize::Small,
            "standard" => SuiteSize::Standard,
            "full" => SuiteSize::Full,
            other => bail!("unknown suite size {other:?} (known: small, standard, full)"),
        })
    }
}

/// The texture family of a simulated cell.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum Textures {
    Procedural,
    /// Photographs from a folder (`--textures`), else the built-in photograph-like texture.
    Photographic,
}

/// One simulated condition.
#[derive(Clone, Debug, Serialize)]
pub struct SimCell {
    pub scene: String,
    pub textures: Textures,
    /// Sensor noise σ at mid-grey, /255 (demosaiced, signal-dependent).
    pub noise: f64,
    /// JPEG quality; `None` = lossless PNG.
    pub jpeg: Option<u8>,
    pub breathing: f64,
    pub apertures: usize,
    /// At the default stack's own size (720×480 × 34 focus steps) rather than the suite's
    /// half size: the half-size cells do not show every failure of the full-size stacks.
    pub full_size: bool,
}

/// One light-field condition.
#[derive(Clone, Debug, Serialize)]
pub struct LfCell {
    pub label: String,
    pub noise: f64,
    pub jitter: f64,
    pub jpeg: Option<u8>,
}

/// What one method scored on one cell.
#[derive(Clone, Debug, Serialize)]
pub struct Score {
    /// Final map's error, focus steps (MAE) and share within one step.
    pub mae_steps: f64,
    pub within_1_step: f64,
    /// Light field: disparity MSE, px².
    pub disparity_mse: Option<f64>,
    pub unreliable_share: f64,
    pub confidence: ConfidenceMetrics,
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub cell: String,
    pub dual: Score,
    pub thesis: Score,
}

#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub cells: usize,
    /// The default method's worst cell (largest MAE) and the median MAE.
    pub worst_cell: String,
    pub worst_mae: f64,
    pub median_mae: f64,
    /// Median over cells of thesis MAE / default MAE.
    pub median_gain: f64,
    /// The smallest gain, and its cell.
    pub worst_gain: f64,
    pub worst_gain_cell: String,
    /// Cells where the default is not better than the thesis.
    pub cells_not_better: Vec<String>,
    /// The default's mask, on the median cell by MAE: recall and precision.
    pub median_cell_mask: (Option<f64>, Option<f64>),
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub rows: Vec<Row>,
    pub summary: Summary,
}

/// Where the suite finds its external data (each optional: a cell that needs a missing
/// folder is left out, with a note).
pub struct SuiteData {
    /// Photographs for the photographic texture family (else the built-in photograph-like
    /// texture).
    pub textures: Option<PathBuf>,
    /// An HCI light field folder (e.g. antinous).
    pub lightfield: Option<PathBuf>,
}

impl SuiteData {
    /// `../shared/data`'s textures and light field beside the working directory or the
    /// executable's checkout, where present.
    pub fn discover(textures: Option<PathBuf>, lightfield: Option<PathBuf>) -> SuiteData {
        let shared = ["../shared/data", "shared/data"]
            .iter()
            .map(PathBuf::from)
            .find(|p| p.is_dir());
        let pick = |given: Option<PathBuf>, sub: &str| {
            given.or_else(|| shared.as_ref().map(|s| s.join(sub)).filter(|p| p.is_dir()))
        };
        SuiteData {
            textures: pick(textures, "textures"),
            lightfield: pick(lightfield, "hci-antinous-lightfield"),
        }
    }
}

/// Frame size and focus steps of the simulated cells: half the default 720×480 × 34 in each,
/// so that the blur per focus step in pixels is the default stack's.
fn geometry(size: SuiteSize) -> (usize, usize, usize) {
    match size {
        SuiteSize::Small => (240, 160, 12),
        _ => (360, 240, 17),
    }
}

/// The f-numbers of a cell with `count` apertures: spread over f/3.5 … f/22.
fn f_numbers(count: usize) -> Vec<f64> {
    match count {
        1 => vec![3.5],
        3 => vec![3.5, 8.0, 22.0],
        n => dualbracket_sim::canon_f_numbers(n),
    }
}

pub fn sim_cells(size: SuiteSize) -> Vec<SimCell> {
    let scenes = ["desk", "plane", "steps", "fine"];
    let base = |scene: &str| SimCell {
        scene: scene.to_string(),
        textures: Textures::Photographic,
        noise: 2.0,
        jpeg: Some(95),
        breathing: 1.0,
        apertures: 10,
        full_size: false,
    };
    match size {
        SuiteSize::Small => vec![
            base("desk"),
            SimCell {
                noise: 4.0,
                jpeg: Some(85),
                ..base("plane")
            },
            SimCell {
                textures: Textures::Procedural,
                noise: 0.0,
                jpeg: None,
                breathing: 0.0,
                ..base("steps")
            },
            SimCell {
                apertures: 3,
                ..base("fine")
            },
            SimCell {
                apertures: 1,
                noise: 1.0,
                ..base("desk")
            },
        ],
        SuiteSize::Standard => {
            let mut v = Vec::new();
            for s in scenes {
                v.push(base(s));
                v.push(SimCell {
                    textures: Textures::Procedural,
                    ..base(s)
                });
                for noise in [0.0, 1.0, 4.0] {
                    v.push(SimCell { noise, ..base(s) });
                }
                v.push(SimCell {
                    jpeg: None,
                    ..base(s)
                });
                v.push(SimCell {
                    jpeg: Some(85),
                    ..base(s)
                });
                v.push(SimCell {
                    breathing: 0.0,
                    ..base(s)
                });
                for apertures in [3, 1] {
                    v.push(SimCell {
                        apertures,
                        ..base(s)
                    });
                }
            }
            // The camera-like base at full size, on the scenes whose full-size stacks the
            // half-size cells misjudged.
            for s in ["desk", "steps"] {
                v.push(SimCell {
                    full_size: true,
                    ..base(s)
                });
            }
            v
        }
        SuiteSize::Full => {
            let mut v = Vec::new();
            for s in scenes {
                for textures in [Textures::Procedural, Textures::Photographic] {
                    for noise in [0.0, 1.0, 2.0, 4.0] {
                        for jpeg in [None, Some(95), Some(85)] {
                            for breathing in [0.0, 1.0] {
                                for apertures in [10, 3, 1] {
                                    v.push(SimCell {
                                        scene: s.to_string(),
                                        textures: textures.clone(),
                                        noise,
                                        jpeg,
                                        breathing,
                                        apertures,
                                        full_size: false,
                                    });
                                }
                            }
                        }
                    }
                }
            }
            v
        }
    }
}

pub fn lf_cells(size: SuiteSize) -> Vec<LfCell> {
    let all = vec![
        LfCell {
            label: "lightfield clean".into(),
            noise: 0.0,
            jitter: 0.0,
            jpeg: None,
        },
        LfCell {
            label: "lightfield noise 1.5".into(),
            noise: 1.5,
            jitter: 0.0,
            jpeg: None,
        },
        LfCell {
            label: "lightfield camera (1.5, 3 %, q92)".into(),
            noise: 1.5,
            jitter: 0.03,
            jpeg: Some(92),
        },
    ];
    match size {
        SuiteSize::Small => all.into_iter().skip(1).take(1).collect(),
        _ => all,
    }
}

impl SimCell {
    pub fn label(&self) -> String {
        format!(
            "{}{} {} σ{} {} b{} {}ap",
            self.scene,
            if self.full_size { " 720×480×34" } else { "" },
            match self.textures {
                Textures::Procedural => "proc",
                Textures::Photographic => "photo",
            },
            self.noise,
            self.jpeg.map_or("png".to_string(), |q| format!("q{q}")),
            self.breathing,
            self.apertures
        )
    }

    fn config(&self, size: SuiteSize, data: &SuiteData, seed: u64) -> Result<SimConfig> {
        let (w, h, n) = if self.full_size {
            (720, 480, 34)
        } else {
            geometry(size)
        };
        let mut c = SimConfig {
            scene: SceneKind::from_name(&self.scene)?,
            seed,
            ..SimConfig::default()
        };
        c.camera.width = w;
        c.camera.height = h;
        c.bracket.n_focus = n;
        c.bracket.f_numbers = f_numbers(self.apertures);
        c.textures = match (&self.textures, &data.textures) {
            (Textures::Procedural, _) => TextureFamily::Procedural,
            (Textures::Photographic, Some(dir)) => TextureFamily::Photo { dir: dir.clone() },
            (Textures::Photographic, None) => TextureFamily::PhotoLike,
        };
        c.effects = EffectsConfig::camera(self.noise, self.jpeg);
        c.effects.breathing_factor = self.breathing;
        Ok(c)
    }
}

/// Both methods on the stack in `dir` against its ground truth.
fn score_both(dir: &Path) -> Result<(Score, Score)> {
    let truth = Truth::load(dir)?;
    let stack = Stack::open(dir).with_context(|| format!("{}", dir.display()))?;
    let run = |params: DepthParams| -> Result<Score> {
        let params = DepthParams {
            inspect_samples: 0,
            ..params
        };
        let t = Instant::now();
        let r: DepthResult = estimate_depth(&stack, &params, &NoProgress)?;
        let seconds = t.elapsed().as_secs_f64();
        let m = truth.stage("final", &r.focus_index, None, 0);
        let confidence =
            confidence_metrics(&r.initial, &r.credibility, &r.unreliable, &truth.index, 0);
        Ok(Score {
            mae_steps: m.steps.mae_steps,
            within_1_step: m.steps.within_1_step,
            disparity_mse: m.disparity.as_ref().map(|d| d.mse),
            unreliable_share: r.unreliable.iter().filter(|&&u| u).count() as f64
                / r.unreliable.len().max(1) as f64,
            confidence,
            seconds,
        })
    };
    Ok((run(DepthParams::default())?, run(DepthParams::thesis())?))
}

/// A fresh scratch folder under `root`.
fn scratch(root: &Path, name: &str) -> Result<PathBuf> {
    let d = root.join(name);
    if d.exists() {
        std::fs::remove_dir_all(&d).with_context(|| format!("{}", d.display()))?;
    }
    std::fs::create_dir_all(&d).with_context(|| format!("{}", d.display()))?;
    Ok(d)
}

/// Runs the suite; `work` holds the stacks (each removed after its cell unless `keep`).
/// `on_row` sees each row as it comes.
pub fn run_suite(
    size: SuiteSize,
    data: &SuiteData,
    work: &Path,
    keep: bool,
    seed: u64,
    mut on_row: impl FnMut(&Row),
) -> Result<Report> {
    let mut rows = Vec::new();
    // Scores the stack `make` writes into a fresh folder, one row.
    let mut cell_row = |name: String, label: String, make: &dyn Fn(&Path) -> Result<()>| {
        let dir = scratch(work, &name)?;
        make(&dir).with_context(|| format!("making the stack of {label}"))?;
        let (dual, thesis) = score_both(&dir)?;
        let row = Row {
            cell: label,
            dual,
            thesis,
        };
        on_row(&row);
        rows.push(row);
        if !keep {
            std::fs::remove_dir_all(&dir).ok();
        }
        anyhow::Ok(())
    };
    for (i, cell) in sim_cells(size).iter().enumerate() {
        let config = cell.config(size, data, seed)?;
        cell_row(format!("cell{i:03}"), cell.label(), &|dir| {
            dualbracket_sim::write_stack(dir, &config, None)?;
            Ok(())
        })?;
    }
    match &data.lightfield {
        Some(lf) => {
            for (i, cell) in lf_cells(size).iter().enumerate() {
                cell_row(format!("lf{i}"), cell.label.clone(), &|dir| {
                    let opts = dualbracket_io::lightfield::LightFieldOptions {
                        n_slices: 15,
                        ..Default::default()
                    };
                    dualbracket_io::lightfield::lightfield_to_stack(lf, dir, &opts)?;
                    dualbracket_sim::apply_camera_to_stack(
                        dir,
                        cell.noise,
                        cell.jitter,
                        cell.jpeg,
                        seed,
                    )?;
                    Ok(())
                })?;
            }
        }
        None => eprintln!("note: no light field found; its cells are left out"),
    }
    let summary = summarise(&rows);
    Ok(Report { rows, summary })
}

/// The cell's error for ranking: disparity MSE on the light field, else MAE in steps.
fn error(s: &Score) -> f64 {
    s.disparity_mse.unwrap_or(s.mae_steps)
}

pub fn summarise(rows: &[Row]) -> Summary {
    let mut by_err: Vec<&Row> = rows.iter().collect();
    by_err.sort_by(|a, b| a.dual.mae_steps.total_cmp(&b.dual.mae_steps));
    let worst = by_err.last();
    let median = by_err.get(by_err.len() / 2);
    let gains: Vec<(f64, &str)> = rows
        .iter()
        .map(|r| (error(&r.thesis) / error(&r.dual).max(1e-9), r.cell.as_str()))
        .collect();
    let mut sorted: Vec<f64> = gains.iter().map(|g| g.0).collect();
    sorted.sort_by(f64::total_cmp);
    let worst_gain = gains
        .iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .copied()
        .unwrap_or((f64::NAN, ""));
    Summary {
        cells: rows.len(),
        worst_cell: worst.map_or(String::new(), |r| r.cell.clone()),
        worst_mae: worst.map_or(f64::NAN, |r| r.dual.mae_steps),
        median_mae: median.map_or(f64::NAN, |r| r.dual.mae_steps),
        median_gain: sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN),
        worst_gain: worst_gain.0,
        worst_gain_cell: worst_gain.1.to_string(),
        cells_not_better: gains
            .iter()
            .filter(|g| g.0 <= 1.0)
            .map(|g| g.1.to_string())
            .collect(),
        median_cell_mask: median.map_or((None, None), |r| {
            (
                r.dual.confidence.mask_recall,
                r.dual.confidence.mask_precision,
            )
        }),
    }
}

pub const HEADER: &str = "| cell | default MAE | within 1 | disp. MSE | unreliable | mask recall / precision | AUSE | thesis MAE | thesis disp. MSE | gain |\n|---|---|---|---|---|---|---|---|---|---|";

pub fn markdown_row(r: &Row) -> String {
    let o = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.3}"));
    let p = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{:.2}", v));
    format!(
        "| {} | {:.3} | {:.1}% | {} | {:.1}% | {} / {} | {:.3} | {:.3} | {} | {:.1}× |",
        r.cell,
        r.dual.mae_steps,
        100.0 * r.dual.within_1_step,
        o(r.dual.disparity_mse),
        100.0 * r.dual.unreliable_share,
        p(r.dual.confidence.mask_recall),
        p(r.dual.confidence.mask_precision),
        r.dual.confidence.ause,
        r.thesis.mae_steps,
        o(r.thesis.disparity_mse),
        error(&r.thesis) / error(&r.dual).max(1e-9),
    )
}

pub fn markdown_summary(s: &Summary) -> String {
    format!(
        "cells: {} · worst: {} (MAE {:.3}) · median MAE {:.3} · median gain over the thesis {:.1}× · smallest gain {:.2}× ({}) · not better than the thesis: {} · mask on the median cell: recall {} precision {}",
        s.cells,
        s.worst_cell,
        s.worst_mae,
        s.median_mae,
        s.median_gain,
        s.worst_gain,
        s.worst_gain_cell,
        if s.cells_not_better.is_empty() {
            "none".to_string()
        } else {
            s.cells_not_better.join(", ")
        },
        s.median_cell_mask.0.map_or("–".into(), |v| format!("{v:.2}")),
        s.median_cell_mask.1.map_or("–".into(), |v| format!("{v:.2}")),
    )
}
