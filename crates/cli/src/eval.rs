//! `dualbracket eval STACK OUT`: the metrics (docs/design.md#metrics) of the maps in OUT
//! against the ground truth that a synthetic stack's `bracket.json` names, as JSON.

use std::path::Path;

use anyhow::{bail, Context, Result};
use dualbracket_core::metrics::{
    confidence_metrics, disparity_metrics, interpolate_table, metric_depth_errors, psnr_rgb,
    step_metrics, ConfidenceMetrics, DisparityMetrics, StepMetrics,
};
use dualbracket_core::optics::index_to_distance_m;
use dualbracket_core::{LoadRequest, Plane, RgbImage};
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
    // The names of docs/design.md#metrics, for the final map.
    pub absrel: Option<f64>,
    pub rmse_m: Option<f64>,
    pub mae_steps: f64,
    pub within_1_step: f64,
    pub mae_steps_low_texture: Option<f64>,
    pub all_in_focus_psnr_db: Option<f64>,
    pub unreliable_share: Option<f64>,
    /// Per stage: initial, inpainted, final.
    pub stages: Vec<StageMetrics>,
    /// The credibility's sparsification curve and AUSE, and the unreliable mask's recall and
    /// precision for the initial map's gross errors.
    pub confidence: Option<ConfidenceMetrics>,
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

/// A synthetic stack's ground truth, loaded once.
pub struct Truth {
    pub index: Plane,
    pub depth_m: Option<Plane>,
    pub disparity: Option<Plane>,
    pub slice_disparity: Option<Vec<f64>>,
    pub low_texture: Option<Vec<bool>>,
    pub sharp: Option<RgbImage>,
    /// Focus distance of every step, from the manifest.
    pub distances: Option<Vec<f64>>,
}

impl Truth {
    pub fn load(stack: &Path) -> Result<Truth> {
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
        let index = read_tiff_f32(&stack.join(gt_index_name))?;
        let depth_m = gt
            .depth_m
            .as_ref()
            .map(|n| read_tiff_f32(&stack.join(n)))
            .transpose()?;
        let disparity = gt
            .disparity
            .as_ref()
            .map(|n| read_tiff_f32(&stack.join(n)))
            .transpose()?;
        let low_texture: Option<Vec<bool>> = match gt.low_texture.as_ref() {
            Some(n) => {
                let (w, h, m) = read_png_gray8(&stack.join(n))?;
                if (w, h) != (index.width, index.height) {
                    bail!(
                        "{}: size differs from the ground truth",
                        stack.join(n).display()
                    );
                }
                Some(m.iter().map(|&v| v > 127).collect())
            }
            None => None,
        };
        let sharp = match gt.sharp.as_ref() {
            Some(n) => {
                decode_frame(&stack.join(n), LoadRequest::new(true))?
                    .frame
                    .rgb
            }
            None => None,
        };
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
        Ok(Truth {
            index,
            depth_m,
            disparity,
            slice_disparity: gt.slice_disparity,
            low_texture,
            sharp,
            distances: distances.into_iter().collect(),
        })
    }

    /// Metrics of one focus-index map. `focus_table[j]` is the full stack's focus index of
    /// the estimate's step j when the estimate came from a subset of the steps.
    pub fn stage(
        &self,
        stage: &str,
        est: &Plane,
        focus_table: Option<&[f64]>,
        border: usize,
    ) -> StageMetrics {
        let est = match focus_table {
            Some(t) => Plane::from_vec(
                est.width,
                est.height,
                est.data
                    .iter()
                    .map(|&i| interpolate_table(i as f64, t) as f32)
                    .collect(),
            ),
            None => est.clone(),
        };
        let steps = step_metrics(&est, &self.index, self.low_texture.as_deref(), border);
        let (absrel, rmse_m) = match (&self.depth_m, &self.distances) {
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
        let disparity = match (&self.disparity, &self.slice_disparity) {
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
        StageMetrics {
            stage: stage.to_string(),
            steps,
            absrel,
            rmse_m,
            disparity,
        }
    }

    pub fn aif_psnr(&self, aif: &RgbImage) -> Option<f64> {
        self.sharp
            .as_ref()
            .filter(|s| s.data.len() == aif.data.len())
            .map(|s| psnr_rgb(s, aif))
    }
}

pub fn evaluate(stack: &Path, out: &Path, border: usize) -> Result<Evaluation> {
    let truth = Truth::load(stack)?;
    let mut stages = Vec::new();
    for (stage, name) in [
        ("initial", outputs::INITIAL_INDEX),
        ("inpainted", outputs::INPAINTED_INDEX),
        ("final", outputs::FOCUS_INDEX),
    ] {
        let path = out.join(name);
        let est = read_tiff_f32(&path)?;
        check_size(&est, &truth.index, &path)?;
        stages.push(truth.stage(stage, &est, None, border));
    }
    let aif_psnr = if truth.sharp.is_some() {
        decode_frame(&out.join(outputs::ALL_IN_FOCUS), LoadRequest::new(true))?
            .frame
            .rgb
            .and_then(|aif| truth.aif_psnr(&aif))
    } else {
        None
    };
    let unreliable_share = read_png_gray8(&out.join(outputs::UNRELIABLE))
        .ok()
        .map(|(_, _, m)| m.iter().filter(|&&v| v > 127).count() as f64 / m.len().max(1) as f64);
    let confidence = match (
        read_tiff_f32(&out.join(outputs::CONFIDENCE)),
        read_png_gray8(&out.join(outputs::UNRELIABLE)),
    ) {
        (Ok(c), Ok((w, h, m)))
            if (c.width, c.height) == (truth.index.width, truth.index.height)
                && (w, h) == (c.width, c.height) =>
        {
            let initial = read_tiff_f32(&out.join(outputs::INITIAL_INDEX))?;
            let mask: Vec<bool> = m.iter().map(|&v| v > 127).collect();
            Some(confidence_metrics(
                &initial,
                &c,
                &mask,
                &truth.index,
                border,
            ))
        }
        _ => None,
    };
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
        confidence,
    })
}
