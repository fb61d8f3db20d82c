//! `dualbracket eval STACK OUT`: DESIGN.md §6's metrics of the maps in OUT against the
//! ground truth that a synthetic stack's `bracket.json` names, as JSON.

use std::path::Path;

use anyhow::{bail, Context, Result};
use dualbracket_core::image::Plane;
use dualbracket_core::metrics::{
    disparity_metrics, interpolate_table, metric_depth_errors, psnr_rgb, step_metrics,
    DisparityMetrics, StepMetrics,
};
use dualbracket_core::optics::index_to_distance_m;
use dualbracket_io::decode::{decode_frame, read_png_gray8, read_tiff_f32};
use dualbracket_io::Manifest;
use serde::Serialize;

use crate::outputs;

#[derive(Serialize)]
pub struct StageMetrics {
    pub stage: String,
    #[serde(flatten)]
    pub steps: StepMetrics,
    pub absrel: Option<f64>,
    pub rmse_m: Option<f64>,
    pub disparity: Option<DisparityMetrics>,
}

#[derive(Serialize)]
pub struct Evaluation {
    pub stack: String,
    pub out: String,
    // DESIGN.md §6 names, for the final map.
    pub absrel: Option<f64>,
    pub rmse_m: Option<f64>,
    pub mae_steps: f64,
    pub within_1_step: f64,
    pub mae_steps_low_texture: Option<f64>,
    pub all_in_focus_psnr_db: Option<f64>,
    pub unreliable_share: Option<f64>,
    /// Per stage: initial, inpainted, final.
    pub stages: Vec<StageMetrics>,
}

fn check_size(p: &Plane, gt: &Plane, path: &Path) -> Result<()> {
    if (p.width, p.height) != (gt.width, gt.height) {
        bail!(
            "{}: {}x{} does not match the ground truth's {}x{}",
            path.display(),
            p.width,
            p.height,
            gt.width,
            gt.height
        );
    }
    Ok(())
}

pub fn evaluate(stack: &Path, out: &Path, border: usize) -> Result<Evaluation> {
    let manifest_path = stack.join("bracket.json");
    let text = std::fs::read_to_string(&manifest_path)
        .with_context(|| format!("{}", manifest_path.display()))?;
    let manifest = Manifest::from_json(&text)
        .with_context(|| format!("{}: not a valid manifest", manifest_path.display()))?;
    let Some(gt) = manifest.ground_truth.clone() else {
        bail!(
            "{}: has no ground truth (only simulated and light-field stacks do)",
            manifest_path.display()
        );
    };
    let Some(gt_index_name) = gt.focus_index.as_ref() else {
        bail!(
            "{}: ground truth names no focus_index map",
            manifest_path.display()
        );
    };
    let gt_index = read_tiff_f32(&stack.join(gt_index_name))?;
    let gt_depth = gt
        .depth_m
        .as_ref()
        .map(|n| read_tiff_f32(&stack.join(n)))
        .transpose()?;
    let gt_disp = gt
        .disparity
        .as_ref()
        .map(|n| read_tiff_f32(&stack.join(n)))
        .transpose()?;
    let low_texture: Option<Vec<bool>> = match gt.low_texture.as_ref() {
        Some(n) => {
            let (w, h, m) = read_png_gray8(&stack.join(n))?;
            if (w, h) != (gt_index.width, gt_index.height) {
                bail!(
                    "{}: size differs from the ground truth",
                    stack.join(n).display()
                );
            }
            Some(m.iter().map(|&v| v > 127).collect())
        }
        None => None,
    };
    // Focus distance per step, from the manifest.
    let n_focus = manifest
        .frames
        .iter()
        .map(|f| f.focus_index + 1)
        .max()
        .unwrap_or(0);
    let mut distances = vec![None; n_focus];
    for f in &manifest.frames {
        if let Some(d) = f.focus_distance_m {
            distances[f.focus_index] = Some(d);
        }
    }
    let distances: Option<Vec<f64>> = distances.into_iter().collect();

    let mut stages = Vec::new();
    for (stage, name) in [
        ("initial", outputs::INITIAL_INDEX),
        ("inpainted", outputs::INPAINTED_INDEX),
        ("final", outputs::FOCUS_INDEX),
    ] {
        let path = out.join(name);
        let est = read_tiff_f32(&path)?;
        check_size(&est, &gt_index, &path)?;
        let steps = step_metrics(&est, &gt_index, low_texture.as_deref(), border);
        let (absrel, rmse_m) = match (&gt_depth, &distances) {
            (Some(z), Some(d)) => {
                let est_m = Plane::from_vec(
                    est.width,
                    est.height,
                    est.data
                        .iter()
                        .map(|&i| index_to_distance_m(i as f64, d) as f32)
                        .collect(),
                );
                let (a, r) = metric_depth_errors(&est_m, z, border);
                (Some(a), Some(r))
            }
            _ => (None, None),
        };
        let disparity = match (&gt_disp, &gt.slice_disparity) {
            (Some(g), Some(table)) => {
                let est_d = Plane::from_vec(
                    est.width,
                    est.height,
                    est.data
                        .iter()
                        .map(|&i| interpolate_table(i as f64, table) as f32)
                        .collect(),
                );
                Some(disparity_metrics(&est_d, g, border))
            }
            _ => None,
        };
        stages.push(StageMetrics {
            stage: stage.to_string(),
            steps,
            absrel,
            rmse_m,
            disparity,
        });
    }
    let aif_psnr = match gt.sharp.as_ref() {
        Some(n) => {
            let sharp = decode_frame(&stack.join(n), true)?;
            let aif = decode_frame(&out.join(outputs::ALL_IN_FOCUS), true)?;
            match (sharp.rgb, aif.rgb) {
                (Some(a), Some(b)) if a.data.len() == b.data.len() => Some(psnr_rgb(&a, &b)),
                _ => None,
            }
        }
        None => None,
    };
    let unreliable_share = read_png_gray8(&out.join(outputs::UNRELIABLE))
        .ok()
        .map(|(_, _, m)| m.iter().filter(|&&v| v > 127).count() as f64 / m.len().max(1) as f64);
    let fin = &stages[2];
    Ok(Evaluation {
        stack: stack.display().to_string(),
        out: out.display().to_string(),
        absrel: fin.absrel,
        rmse_m: fin.rmse_m,
        mae_steps: fin.steps.mae_steps,
        within_1_step: fin.steps.within_1_step,
        mae_steps_low_texture: fin.steps.mae_steps_low_texture,
        all_in_focus_psnr_db: aif_psnr,
        unreliable_share,
        stages,
    })
}
