//! The `depth` command as a library call: a stack through the pipeline and every output
//! written (the contracted files atomically, through a staging folder; then the contact sheet
//! and the report page). The command line and the Python package both call it, so that the
//! files are the same whoever asks.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;
use dualbracket_core::image::RgbImage;
use dualbracket_core::source::FrameSource;
use dualbracket_core::{estimate_depth, DepthParams, DepthResult, Method, Progress};
use dualbracket_io::Stack;
use dualbracket_report::{contact_sheet, SheetInput};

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
    let mut damage = None;
    let (result, notes, depth_s, outputs_s) = std::thread::scope(|scope| -> Result<_> {
        let early = outputs::EarlyOutputs {
            inner: progress,
            scope,
            dir: staging.dir(),
            started: Default::default(),
        };
        let t_depth = Instant::now();
        let result = estimate_depth(stack, params, &early)?;
        // Frames that decoded with errors: named, or (--strict) the run refused before an
        // earlier run's outputs are touched.
        damage = damaged::frames_with_errors(stack, strict)?;
        let depth_s = t_depth.elapsed().as_secs_f64();
        let t_out = Instant::now();
        // An earlier run's outputs (with --force) are removed while the last ones are written.
        let removing = force.then(|| scope.spawn(|| staging.remove_earlier()));
        let early_files = early.finish()?;
        let (_, notes) =
            outputs::write_depth_outputs(staging.dir(), &result, intrinsics, &early_files)?;
        if let Some(h) = removing {
            h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))?;
        }
        Ok((result, notes, depth_s, t_out.elapsed().as_secs_f64()))
    })?;
    staging.commit()?;
    let mut summary = summarise(&result, depth_s, outputs_s, t0.elapsed().as_secs_f64());
    summary.insert(0, format!("stack: {}", stack.dir.display()));
    if let Some(line) = damage {
        summary.insert(1, line);
    }
    summary.extend(notes);
    if sheet {
        let image = sheet_for(stack, &result, params)?;
        let ctx = report_context(stack, params, &summary);
        outputs::write_sheet_and_report(out, &result, Some(&image), ctx)?;
    }
    summary.push(format!("outputs in {}", out.display()));
    Ok(DepthRun { result, summary })
}

/// Writes every output of a result computed earlier (from `stack` with `params`) into `out`,
/// as [`run_depth`] would have: the contracted files through a staging folder, then (with
/// `sheet`) the contact sheet and the report page with `summary`.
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
    if force {
        staging.remove_earlier()?;
    }
    staging.commit()?;
    if sheet {
        // The report's summary ends with the writers' notes, as run_depth's does.
        let summary: Vec<String> = summary
            .iter()
            .cloned()
            .chain(notes.iter().cloned())
            .collect();
        let image = sheet_for(stack, result, params)?;
        let ctx = report_context(stack, params, &summary);
        outputs::write_sheet_and_report(out, result, Some(&image), ctx)?;
    }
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

/// What the report page needs from the stack beyond the result.
pub fn report_context<'a>(
    stack: &'a Stack,
    params: &DepthParams,
    summary: &[String],
) -> dualbracket_report::ReportContext<'a> {
    let (n, m) = (stack.n_focus, stack.n_apertures);
    let frame_names = (0..n * m)
        .map(|id| stack.frame_name(id / m, id % m).unwrap_or_default())
        .collect();
    let intrinsics = intrinsics_of(stack).map(|k| [k.fx, k.fy, k.cx, k.cy]);
    dualbracket_report::ReportContext {
        title: format!("dualbracket: {}", stack.dir.display()),
        summary: summary.to_vec(),
        method: match params.method {
            Method::Thesis => "thesis".into(),
            Method::Dual => "dual".into(),
        },
        focus_distances_m: stack.focus_distances_m.as_deref(),
        f_numbers: stack.f_numbers.as_deref(),
        frame_names,
        intrinsics,
        credibility_threshold: params.credibility_threshold,
        sheet_png: None,
    }
}

/// The summary of a run: `depth_s` in the pipeline, `outputs_s` writing the files, `wall_s`
/// in all so far.
pub fn summarise(r: &DepthResult, depth_s: f64, outputs_s: f64, wall_s: f64) -> Vec<String> {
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
            .unwrap_or(dualbracket_core::align::Similarity::IDENTITY);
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
    l.push(format!("wall time: {wall_s:.2} s"));
    l
}

/// The contact sheet: four frames (near, middle and far focus at the widest aperture, the
/// middle at the narrowest), the maps of each stage and, for a simulated stack, the truth.
pub fn sheet_for(stack: &Stack, r: &DepthResult, params: &DepthParams) -> Result<RgbImage> {
    let picks: Vec<(usize, usize)> = {
        let (n, m) = (stack.n_focus, stack.n_apertures);
        let mut v: Vec<(usize, usize)> = Vec::new();
        for p in [(0, 0), (n / 2, 0), (n - 1, 0), (n / 2, m - 1)] {
            if !v.contains(&p) {
                v.push(p);
            }
        }
        v
    };
    let mut frames = Vec::new();
    for &(k, a) in &picks {
        let fr = stack.load_frame(k, a, true)?;
        let rgb = fr
            .rgb
            .unwrap_or_else(|| dualbracket_core::all_in_focus::grey_to_rgb(&fr.luma));
        let f = stack
            .f_numbers
            .as_ref()
            .and_then(|f| f.get(a))
            .map(|n| format!(" F/{n:.1}"))
            .unwrap_or_default();
        frames.push((format!("FOCUS {k} AP {a}{f}"), rgb));
    }
    let gt = match stack
        .ground_truth
        .as_ref()
        .and_then(|g| g.focus_index.as_ref())
    {
        Some(name) => dualbracket_io::decode::read_tiff_f32(&stack.dir.join(name)).ok(),
        None => None,
    };
    Ok(contact_sheet(&SheetInput {
        title: format!(
            "DUALBRACKET  {} X {}  METHOD {:?}",
            r.n_focus, r.n_apertures, params.method
        ),
        frames: frames.iter().map(|(l, f)| (l.clone(), f)).collect(),
        initial: &r.initial,
        inpainted: &r.inpainted,
        final_index: &r.focus_index,
        credibility: &r.credibility,
        credibility_threshold: params.credibility_threshold,
        unreliable: &r.unreliable,
        all_in_focus: &r.all_in_focus,
        n_focus: r.n_focus,
        focus_distances_m: stack.focus_distances_m.as_deref(),
        ground_truth: gt
            .as_ref()
            .filter(|g| (g.width, g.height) == (r.width, r.height)),
    }))
}
