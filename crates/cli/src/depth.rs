//! The `depth` command as a library call: a stack through the pipeline and every output
//! written (the contracted files atomically, through a staging folder; then the contact sheet
//! and the report page). The command line and the Python package both call it, so that the
//! files are the same whoever asks.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;
use dualbracket_core::{estimate_depth_with_outputs, DepthParams, DepthResult, Progress};
use dualbracket_io::Stack;

use crate::visuals::{make_pictures, write_report, Thumbnails};
use crate::{damaged, outputs};

/// How `depth` treats the output folder and the frames.
#[derive(Clone, Copy, Debug, Default)]
pub struct DepthOptions {
    /// Replace results already in the output folder (input frames are never touched).
    pub force: bool,
    /// Refuse a stack with a frame that decodes with errors, instead of naming it.
    pub strict: bool,
    /// Write the contact sheet and the report page (and keep the report's focus samples).
    pub sheet: bool,
}

/// A finished `depth` run: the maps and the summary lines it printed into the report.
pub struct DepthRun {
    pub result: DepthResult,
    pub summary: Vec<String>,
    /// Where the time went besides the pipeline's stages ([`DepthResult::timings`]).
    pub times: Times,
}

impl DepthRun {
    /// Every stage of the run with its seconds: the pipeline's, the outputs' writing and the
    /// pictures' (the bench prints them).
    pub fn stages(&self) -> Vec<(String, f64)> {
        let mut v = self.result.timings.clone();
        v.push(("writing the outputs".into(), self.times.outputs_s));
        if let Some(s) = self.times.pictures_s {
            v.push(("contact sheet + report page".into(), s));
        }
        v
    }
}

/// Runs the pipeline on an opened stack and writes every output into `out`; `started` is
/// when the run began (the summary's wall time counts from it), `progress` gets the stages.
pub fn run_depth(
    stack: &Stack,
    out: &Path,
    params: &DepthParams,
    options: DepthOptions,
    progress: &dyn Progress,
    started: Instant,
) -> Result<DepthRun> {
    let DepthOptions {
        force,
        strict,
        sheet,
    } = options;
    let t0 = started;
    let inputs: Vec<PathBuf> = stack.frames.iter().map(|f| f.path.clone()).collect();
    outputs::prepare_out_dir(out, force, &inputs)?;
    // The sampled focus curves are the report's (its pixel inspector): without it, none.
    let unreported;
    let params = if sheet {
        params
    } else {
        unreported = DepthParams {
            inspect_samples: 0,
            ..params.clone()
        };
        &unreported
    };
    // Every file into a staging folder, moved to its name once all are written; those final
    // before the run ends are written meanwhile.
    let staging = outputs::Staging::new(out)?;
    let intrinsics = intrinsics_of(stack);
    let thumbnails = Thumbnails::new(stack);
    let mut damage = None;
    let (result, early_files, depth_s) = std::thread::scope(|scope| -> Result<_> {
        let early = outputs::EarlyWriter {
            scope,
            dir: staging.dir(),
            started: Default::default(),
        };
        let t_depth = Instant::now();
        let result = estimate_depth_with_outputs(&thumbnails.source(), params, progress, &early)?;
        // Frames that decoded with errors: named, or (--strict) the run refused before an
        // earlier run's outputs are touched.
        damage = damaged::frames_with_errors(stack, strict)?;
        let depth_s = t_depth.elapsed().as_secs_f64();
        Ok((result, early.finish()?, depth_s))
    })?;
    let t_out = Instant::now();
    let (notes, pictures, times) = std::thread::scope(|scope| -> Result<_> {
        // An earlier run's outputs (with --force) are removed while the last ones are written.
        let removing = force.then(|| scope.spawn(|| staging.remove_earlier()));
        // The sheet and the report page (but its summary) are made meanwhile too.
        let pictures = sheet.then(|| {
            scope.spawn(|| {
                let t = Instant::now();
                let p = make_pictures(staging.dir(), stack, &thumbnails, &result, params)?;
                anyhow::Ok((p, t.elapsed().as_secs_f64()))
            })
        });
        let (_, notes) =
            outputs::write_depth_outputs(staging.dir(), &result, intrinsics, &early_files)?;
        let outputs_s = t_out.elapsed().as_secs_f64();
        let pictures = match pictures {
            Some(h) => Some(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))?),
            None => None,
        };
        if let Some(h) = removing {
            h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))?;
        }
        let times = Times {
            depth_s,
            outputs_s,
            pictures_s: pictures.as_ref().map(|(_, s)| *s),
        };
        Ok((notes, pictures.map(|(p, _)| p), times))
    })?;
    // The summary counts everything but the summary's own insertion into the page and the
    // moves (milliseconds).
    let mut summary = summarise(&result, &times, t0.elapsed().as_secs_f64());
    summary.insert(0, format!("stack: {}", stack.dir.display()));
    if let Some(line) = damage {
        summary.insert(1, line);
    }
    summary.extend(notes);
    if let Some(pictures) = pictures {
        write_report(staging.dir(), &pictures, &summary)?;
    }
    staging.commit()?;
    summary.push(format!("outputs in {}", out.display()));
    Ok(DepthRun {
        result,
        summary,
        times,
    })
}

/// Writes every output of a result computed earlier (from `stack` with `params`) into `out`,
/// as [`run_depth`] would have: the contracted files and (with `sheet`) the contact sheet
/// and the report page with `summary`, through a staging folder.
pub fn save_depth(
    stack: &Stack,
    result: &DepthResult,
    params: &DepthParams,
    out: &Path,
    force: bool,
    sheet: bool,
    summary: &[String],
) -> Result<Vec<String>> {
    let inputs: Vec<PathBuf> = stack.frames.iter().map(|f| f.path.clone()).collect();
    outputs::prepare_out_dir(out, force, &inputs)?;
    let staging = outputs::Staging::new(out)?;
    let (_, notes) =
        outputs::write_depth_outputs(staging.dir(), result, intrinsics_of(stack), &[])?;
    if sheet {
        let t = Instant::now();
        let pictures = make_pictures(
            staging.dir(),
            stack,
            &Thumbnails::new(stack),
            result,
            params,
        )?;
        // The report's summary: the run's, with the pictures' time before its wall time (as
        // run_depth's has it), and ending with the writers' notes.
        let mut summary = summary.to_vec();
        let at = summary
            .iter()
            .position(|l| l.starts_with("wall time:"))
            .unwrap_or(summary.len());
        summary.insert(at, pictures_line(t.elapsed().as_secs_f64()));
        summary.extend(notes.iter().cloned());
        write_report(staging.dir(), &pictures, &summary)?;
    }
    if force {
        staging.remove_earlier()?;
    }
    staging.commit()?;
    Ok(notes)
}

/// Pinhole intrinsics from the stack's focal length and sensor width, when both are known.
pub fn intrinsics_of(stack: &Stack) -> Option<dualbracket_io::Intrinsics> {
    dualbracket_io::Intrinsics::from_focal_length(
        stack.focal_length_mm? * 1e-3,
        stack.sensor_width_mm.map(|w| w * 1e-3),
        stack.width,
        stack.height,
    )
}

/// The summary's line for the time the contact sheet and the report page took.
fn pictures_line(seconds: f64) -> String {
    format!("  contact sheet + report page (beside the writing): {seconds:.2} s")
}

/// Where a run's time went besides the pipeline's own stages.
#[derive(Clone, Copy, Debug, Default)]
pub struct Times {
    /// In the pipeline.
    pub depth_s: f64,
    /// Writing the contracted files.
    pub outputs_s: f64,
    /// Making the contact sheet and the report page (beside the files' writing).
    pub pictures_s: Option<f64>,
}

/// The summary of a run: its maps, the pipeline's stages, the outputs and pictures, and
/// `wall_s` in all so far.
pub fn summarise(r: &DepthResult, times: &Times, wall_s: f64) -> Vec<String> {
    let Times {
        depth_s,
        outputs_s,
        pictures_s,
    } = *times;
    let share =
        r.unreliable.iter().filter(|&&u| u).count() as f64 / r.unreliable.len().max(1) as f64;
    let mut l = vec![
        format!(
            "{} focus steps x {} apertures, {}x{} px",
            r.n_focus, r.n_apertures, r.width, r.height
        ),
        format!("unreliable (inpainted): {:.1}% of pixels", 100.0 * share),
    ];
    if let Some(e) = &r.edges {
        l.push(format!(
            "textureless edges: {} px measured again from {} frames, {} kept as their region's \
             own edge, {} measured px handed to the fill",
            e.band, e.frames, e.measured, e.dropped
        ));
    }
    l.extend([
        format!(
            "inpainting: {} unknowns, {} CG iterations, residual {:.1e}",
            r.inpaint_report.unknowns,
            r.inpaint_report.iterations,
            r.inpaint_report.relative_residual
        ),
        format!(
            "TV (ROF, {}): lambda {:.4}, {} iterations, {} {:.1e}{}",
            if r.rof_report.weighted {
                "confidence-weighted, Chambolle-Pock"
            } else {
                "Chambolle"
            },
            r.rof_params.lambda,
            r.rof_report.iterations,
            if r.rof_report.weighted {
                "last change (steps)"
            } else {
                "duality gap per pixel"
            },
            r.rof_report.gap,
            if r.rof_report.converged {
                ""
            } else {
                " (iteration cap reached)"
            }
        ),
    ]);
    if let Some(a) = &r.alignment {
        let last = a
            .last()
            .copied()
            .unwrap_or(dualbracket_core::Similarity::IDENTITY);
        l.push(format!(
            "alignment: last focus step scaled {:.5} and shifted ({:.2}, {:.2}) px relative to the first",
            last.scale, last.tx, last.ty
        ));
    }
    let staged: f64 = r.timings.iter().map(|(_, s)| s).sum();
    for (stage, s) in &r.timings {
        l.push(format!("  {stage}: {s:.2} s"));
    }
    l.push(format!(
        "  other pipeline work: {:.2} s",
        (depth_s - staged).max(0.0)
    ));
    l.push(format!("  writing the outputs: {outputs_s:.2} s"));
    if let Some(s) = pictures_s {
        l.push(pictures_line(s));
    }
    l.push(format!("wall time: {wall_s:.2} s"));
    l
}
