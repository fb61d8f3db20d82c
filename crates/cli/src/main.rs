//! `dualbracket`: depth maps from a camera's focus × aperture bracketing.
//!
//! A thin binary over the library crates: arguments ([`args`]) → a validated configuration →
//! one function per command. `main` prints the error chain once and returns a non-zero exit
//! code.

mod ablation;
mod args;
mod bench;
mod progress;
mod realism;
mod suite;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Parser;
use dualbracket::depth::{run_depth, DepthOptions, DepthRun};
use dualbracket::{eval, outputs};
use dualbracket_core::DepthParams;
use dualbracket_io::Stack;

use args::{CaptureFlags, Cli, Command, ImportMlFlags, ParamArgs, SimArgs};
use progress::Bars;

fn main() -> ExitCode {
    tune_allocator();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) {
                return ExitCode::SUCCESS;
            }
            eprintln!("dualbracket: error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}

/// One function per command.
fn run(cli: Cli) -> Result<()> {
    let quiet = cli.quiet;
    let bars = Bars::new(quiet);
    match cli.command {
        Command::Depth {
            stack,
            out,
            params,
            force,
            no_sheet,
            strict,
            stats_json,
        } => {
            let options = DepthOptions {
                force,
                strict,
                sheet: !no_sheet,
            };
            depth(&stack, &out, &params, options, stats_json, &bars, quiet)
        }
        Command::Simulate {
            scene,
            out,
            sim,
            force,
        } => simulate_command(&scene, &out, &sim, force, &bars, quiet),
        Command::Bench {
            dir,
            repeats,
            full,
            only,
            depth_args,
        } => bench::bench(
            &dir,
            &bench::default_cases(full)
                .into_iter()
                .filter(|c| only.as_ref().is_none_or(|o| c.name().contains(o.as_str())))
                .collect::<Vec<_>>(),
            repeats.max(1),
            &depth_args,
        ),
        Command::ImportMl(flags) => import_ml(&flags, quiet),
        Command::Capture(flags) => capture(&flags),
        Command::View { out, print } => view(&out, print),
        Command::Realism {
            stacks,
            sim_presets,
            json,
            data,
            sim_size,
        } => realism_command(stacks, sim_presets, json, data, &sim_size, quiet),
        Command::Eval {
            stack,
            out,
            border,
            ablation,
            json,
            suite,
            suite_json,
            textures,
            lightfield,
            work,
            keep,
        } => match suite {
            Some(size) => suite_command(&size, suite_json, textures, lightfield, work, keep),
            None => eval_command(stack, out, border, ablation, json, quiet),
        },
        Command::Demo {
            out,
            scene,
            sim,
            params,
            force,
        } => demo(
            &out,
            &scene,
            &sim,
            &params.to_params()?,
            force,
            &bars,
            quiet,
        ),
        Command::Lightfield {
            lf_dir,
            out,
            slices,
            radii,
            d_min,
            d_max,
            camera,
            force,
        } => lightfield(
            &lf_dir,
            &out,
            slices,
            &radii,
            (d_min, d_max),
            camera,
            force,
            quiet,
        ),
    }
}

/// `dualbracket depth`: the pipeline on a folder of frames, every output written.
fn depth(
    stack: &Path,
    out: &Path,
    params: &ParamArgs,
    options: DepthOptions,
    stats_json: Option<PathBuf>,
    bars: &Bars,
    quiet: bool,
) -> Result<()> {
    let t0 = Instant::now();
    let params = params.to_params()?;
    let run = depth_command(stack, out, &params, options, bars, quiet)?;
    if let Some(path) = stats_json {
        let (cpu_s, peak_rss_kb) = bench::self_stats();
        let v = serde_json::json!({
            "wall_s": t0.elapsed().as_secs_f64(),
            "cpu_s": cpu_s,
            "peak_rss_kb": peak_rss_kb,
            "stages": run.stages(),
        });
        dualbracket_io::write::write_bytes(&path, v.to_string().as_bytes())?;
    }
    if !quiet {
        for l in run.summary {
            eprintln!("{l}");
        }
    }
    Ok(())
}

/// Opens the stack, says what it holds and what was assumed, and runs `depth` on it.
fn depth_command(
    stack_dir: &Path,
    out: &Path,
    params: &DepthParams,
    options: DepthOptions,
    bars: &Bars,
    quiet: bool,
) -> Result<DepthRun> {
    let t0 = Instant::now();
    let stack = Stack::open(stack_dir)?;
    if !quiet {
        eprintln!(
            "{}: {} focus steps x {} apertures, {}x{}",
            stack_dir.display(),
            stack.n_focus,
            stack.n_apertures,
            stack.width,
            stack.height
        );
        for a in &stack.assumptions {
            eprintln!("  assumed: {a}");
        }
    }
    run_depth(&stack, out, params, options, bars, t0)
}

/// `dualbracket simulate`.
fn simulate_command(
    scene: &str,
    out: &Path,
    sim: &SimArgs,
    force: bool,
    bars: &Bars,
    quiet: bool,
) -> Result<()> {
    let config = sim.to_config(scene, false)?;
    simulate(out, &config, force, bars)?;
    if !quiet {
        eprintln!(
            "wrote {} frames and ground truth to {}",
            config.bracket.n_focus * config.bracket.f_numbers.len(),
            out.display()
        );
    }
    Ok(())
}

/// `dualbracket capture`.
fn capture(flags: &CaptureFlags) -> Result<()> {
    let outcome = dualbracket_capture::run_capture_command(&flags.to_args()?)?;
    print!("{}", outcome.text);
    Ok(())
}

/// `dualbracket realism`.
fn realism_command(
    stacks: Vec<PathBuf>,
    sim_presets: bool,
    json: Option<PathBuf>,
    data: PathBuf,
    sim_size: &str,
    quiet: bool,
) -> Result<()> {
    let sim_size = sim_size
        .split_once(['x', 'X'])
        .and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)))
        .with_context(|| format!("--sim-size {sim_size:?}: give WxH, e.g. 360x240"))?;
    let report = realism::realism(&realism::Options {
        stacks,
        sim_presets,
        data,
        sim_size,
        quiet,
    })?;
    for n in &report.notes {
        eprintln!("note: {n}");
    }
    print!("{}", realism::render_text(&report));
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&report)?;
        dualbracket_io::write::write_bytes(&path, text.as_bytes())?;
    }
    Ok(())
}

/// `dualbracket eval --suite SIZE`: the robustness suite's table on stdout.
fn suite_command(
    size: &str,
    suite_json: Option<PathBuf>,
    textures: Option<PathBuf>,
    lightfield: Option<PathBuf>,
    work: Option<PathBuf>,
    keep: bool,
) -> Result<()> {
    let size = suite::SuiteSize::from_name(size)?;
    let data = suite::SuiteData::discover(textures, lightfield);
    let tmp;
    let work = match work {
        Some(w) => w,
        None => {
            tmp = tempfile::tempdir()?;
            tmp.path().to_path_buf()
        }
    };
    println!("{}", suite::HEADER);
    let report = suite::run_suite(size, &data, &work, keep, 1, |r| {
        println!("{}", suite::markdown_row(r))
    })?;
    println!("\n{}", suite::markdown_summary(&report.summary));
    if let Some(p) = suite_json {
        dualbracket_io::write::write_json(&p, &report)?;
    }
    Ok(())
}

/// `dualbracket eval STACK OUT` (metrics as JSON) or `eval STACK --ablation` (the table).
fn eval_command(
    stack: Option<PathBuf>,
    out: Option<PathBuf>,
    border: usize,
    ablation: bool,
    json: bool,
    quiet: bool,
) -> Result<()> {
    let Some(stack) = stack else {
        bail!("eval needs a STACK folder (or --suite)");
    };
    if ablation {
        if !quiet {
            eprintln!("{}", ablation::HEADER);
        }
        let rows = ablation::ablation(&stack, border, quiet)?;
        if json {
            println!("{}", serde_json::to_string_pretty(&rows)?);
        } else {
            println!("{}", ablation::HEADER);
            for r in &rows {
                println!("{}", ablation::markdown_row(r));
            }
        }
        return Ok(());
    }
    let Some(out) = out else {
        bail!("eval needs the output folder of `depth` (or --ablation)");
    };
    let e = eval::evaluate(&stack, &out, border)?;
    println!("{}", serde_json::to_string_pretty(&e)?);
    Ok(())
}

/// `dualbracket lightfield`: a focus × aperture stack refocused from a 4D light field.
#[allow(clippy::too_many_arguments)]
fn lightfield(
    lf_dir: &Path,
    out: &Path,
    slices: usize,
    radii: &[String],
    (d_min, d_max): (Option<f64>, Option<f64>),
    camera: args::LightfieldCamera,
    force: bool,
    quiet: bool,
) -> Result<()> {
    let radii = radii
        .iter()
        .map(|r| {
            if r.eq_ignore_ascii_case("all") {
                Ok(f64::INFINITY)
            } else {
                r.parse::<f64>()
                    .with_context(|| format!("--radii: {r:?} is neither a number nor \"all\""))
            }
        })
        .collect::<Result<Vec<f64>>>()?;
    refuse_existing_stack(out, force)?;
    let disparity_range = match (d_min, d_max) {
        (Some(lo), Some(hi)) => Some((lo, hi)),
        (None, None) => None,
        _ => bail!("give both --d-min and --d-max, or neither"),
    };
    let opts = dualbracket_io::lightfield::LightFieldOptions {
        n_slices: slices,
        disparity_range,
        aperture_radii: radii,
        ..Default::default()
    };
    if !(camera.noise.is_finite() && camera.noise >= 0.0) {
        bail!("--noise must be a non-negative number (σ in /255 at mid-grey)");
    }
    if !(camera.jitter.is_finite() && camera.jitter >= 0.0) {
        bail!("--jitter must be a non-negative number (e.g. 0.03 for 3 %)");
    }
    dualbracket_io::lightfield::lightfield_to_stack(lf_dir, out, &opts)?;
    if camera.any() {
        dualbracket_sim::apply_camera_to_stack(
            out,
            camera.noise,
            camera.jitter,
            camera.jpeg,
            camera.seed,
        )?;
    }
    if !quiet {
        let effects = if camera.any() {
            format!(
                " (camera: noise σ {}/255, jitter {}, {})",
                camera.noise,
                camera.jitter,
                camera
                    .jpeg
                    .map_or("lossless PNG".to_string(), |q| format!("JPEG q{q}"))
            )
        } else {
            String::new()
        };
        eprintln!(
            "wrote a {slices}-slice light-field stack to {}{effects}",
            out.display()
        );
    }
    Ok(())
}

/// `dualbracket import-ml`: a Magic Lantern card into a stack folder.
fn import_ml(flags: &ImportMlFlags, quiet: bool) -> Result<()> {
    let opts = dualbracket_capture::ImportOptions {
        csv: flags.csv.clone(),
        run: flags.run,
        force: flags.force,
        sensor_width_mm: Some(flags.sensor_width),
    };
    let r = dualbracket_capture::import_ml_card(&flags.card, &flags.out, &opts)?;
    if !quiet {
        for n in &r.notes {
            eprintln!("note: {n}");
        }
    }
    println!(
        "{}: {} focus steps x {} f-numbers = {} frames (run {} of {})",
        flags.out.display(),
        r.n_focus,
        r.n_apertures,
        r.manifest.frames.len(),
        r.run,
        r.runs
    );
    Ok(())
}

/// A stack folder is only written into when it has no manifest yet, or with --force.
fn refuse_existing_stack(out: &Path, force: bool) -> Result<()> {
    if out.join("bracket.json").exists() && !force {
        bail!(
            "{}: already holds a stack (bracket.json); pass --force to replace it",
            out.display()
        );
    }
    Ok(())
}

fn simulate(
    out: &Path,
    config: &dualbracket_sim::SimConfig,
    force: bool,
    bars: &Bars,
) -> Result<()> {
    refuse_existing_stack(out, force)?;
    let total = (config.bracket.n_focus * config.bracket.f_numbers.len()) as u64;
    let bar = bars.simple("simulating", total);
    let tick = |done: usize, _total: usize| {
        if let Some(b) = &bar {
            b.set_position(done as u64);
        }
    };
    dualbracket_sim::write_stack(out, config, Some(&tick))?;
    if let Some(b) = bar {
        b.finish();
    }
    Ok(())
}

/// `dualbracket view`: finds the report page and hands it to the browser ($BROWSER, else the
/// desktop's opener); prints its location either way.
fn view(out: &Path, print_only: bool) -> Result<()> {
    let candidates = [
        out.to_path_buf(),
        out.join(outputs::REPORT),
        out.join("depth").join(outputs::REPORT),
    ];
    let page = candidates
        .iter()
        .find(|p| p.is_file())
        .with_context(|| {
            format!(
                "{}: no {} here (it is written by `dualbracket depth` unless --no-sheet, and by `dualbracket demo`)",
                out.display(),
                outputs::REPORT
            )
        })?
        .canonicalize()
        .with_context(|| format!("{}", out.display()))?;
    let url = format!("file://{}", page.display());
    println!("{url}");
    if print_only {
        return Ok(());
    }
    let mut openers: Vec<(String, Vec<String>)> = Vec::new();
    if let Ok(b) = std::env::var("BROWSER") {
        if !b.trim().is_empty() {
            openers.push((b, vec![]));
        }
    }
    if cfg!(target_os = "macos") {
        openers.push(("open".into(), vec![]));
    } else if cfg!(windows) {
        openers.push(("cmd".into(), vec!["/C".into(), "start".into(), "".into()]));
    } else {
        openers.push(("xdg-open".into(), vec![]));
    }
    for (prog, args) in openers {
        let started = std::process::Command::new(&prog)
            .args(&args)
            .arg(&url)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn();
        if started.is_ok() {
            return Ok(());
        }
    }
    eprintln!("no browser found to start (set $BROWSER); open the address above");
    Ok(())
}

fn demo(
    out: &Path,
    scene: &str,
    sim: &SimArgs,
    params: &DepthParams,
    force: bool,
    bars: &Bars,
    quiet: bool,
) -> Result<()> {
    let t0 = Instant::now();
    let config = sim.to_config(scene, true)?;
    let stack_dir = out.join("stack");
    let depth_dir = out.join("depth");
    if !quiet {
        eprintln!(
            "demo: simulating the {scene} scene: {} focus steps x {} f-numbers at {}x{} ...",
            config.bracket.n_focus,
            config.bracket.f_numbers.len(),
            config.camera.width,
            config.camera.height
        );
    }
    simulate(&stack_dir, &config, force, bars)?;
    let t_sim = t0.elapsed().as_secs_f64();
    let options = DepthOptions {
        force,
        strict: false,
        sheet: true,
    };
    let summary = depth_command(&stack_dir, &depth_dir, params, options, bars, quiet)?.summary;
    let evaluation = eval::evaluate(&stack_dir, &depth_dir, 0)?;
    let json = serde_json::to_string_pretty(&evaluation)?;
    dualbracket_io::write::write_bytes(&depth_dir.join("metrics.json"), json.as_bytes())?;
    if !quiet {
        eprintln!("simulation: {t_sim:.1} s");
        for l in &summary {
            eprintln!("{l}");
        }
        for s in &evaluation.stages {
            eprintln!(
                "  {:<9} mae {:.2} steps, within 1 step {:.1}%, low-texture mae {}, absrel {}",
                s.stage,
                s.steps.mae_steps,
                100.0 * s.steps.within_1_step,
                s.steps
                    .mae_steps_low_texture
                    .map(|v| format!("{v:.2}"))
                    .unwrap_or("-".into()),
                s.absrel.map(|v| format!("{v:.3}")).unwrap_or("-".into()),
            );
        }
        if let Some(p) = evaluation.all_in_focus_psnr_db {
            eprintln!("  all-in-focus PSNR {p:.2} dB");
        }
        eprintln!(
            "contact sheet: {}",
            depth_dir.join(outputs::CONTACT_SHEET).display()
        );
    }
    Ok(())
}

/// Keeps freed frame-sized buffers in the heap for the next frame (glibc only).
///
/// glibc serves blocks above its mmap threshold (128 KiB at start, adapting up to 32 MiB) with
/// fresh mappings and returns them on free, so every frame's planes (1.4 MB each at 720×480,
/// 96 MB at 24 MP) were page-faulted and zeroed anew, under the process's mm lock
/// (docs/performance.md#allocator). Raising both thresholds lets a freed plane serve the
/// next frame's allocation.
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 16 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 128 << 20);
    }
}
