//! `dualbracket bench`: the whole-process benchmark. It renders (or reuses) simulated
//! stacks (procedural textures, and the default stack with photographic ones where
//! ../shared/data/textures is at hand), measures the decode floor on the same files (every
//! frame decoded to luma, frames in parallel; and, where libjpeg-turbo's `djpeg` is
//! installed, `djpeg -grayscale` of every frame over the cores), then runs `dualbracket
//! depth` as a child process several times, every output written (the contact sheet and the
//! report included), and prints wall time (min/median/max), CPU time, peak resident memory
//! and time per megapixel-frame, the ratios to both floors, and the stages of the median run
//! as its summary lists them.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use dualbracket_core::{buffers, LoadRequest};
use rayon::prelude::*;

/// One benchmark configuration.
#[derive(Clone, Debug)]
pub struct Case {
    pub width: usize,
    pub height: usize,
    pub n_focus: usize,
    pub n_apertures: usize,
    /// Surfaces textured with photographs (a camera's noise, JPEG 95) rather than the
    /// procedural textures: their JPEGs hold less entropy-coded data and decode faster, so
    /// the decode floor is lower and the ratios to it are honest for photographs.
    pub photo: Option<PathBuf>,
}

impl Case {
    /// WxH_FOCUSxAPERTURES, with `_photo` for photographic textures.
    pub fn name(&self) -> String {
        format!(
            "{}x{}_{}x{}{}",
            self.width,
            self.height,
            self.n_focus,
            self.n_apertures,
            if self.photo.is_some() { "_photo" } else { "" }
        )
    }
    fn frames(&self) -> usize {
        self.n_focus * self.n_apertures
    }
    fn megapixels(&self) -> f64 {
        (self.width * self.height) as f64 / 1e6
    }
}

/// Resource use of the current process (Linux /proc), for `depth --stats-json`.
pub fn self_stats() -> (f64, u64) {
    let cpu = std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = s.rsplit_once(')')?.1.split_whitespace().collect::<Vec<_>>();
            // Fields after the command: state is index 0; utime 11, stime 12 (clock ticks).
            let ut: f64 = rest.get(11)?.parse().ok()?;
            let st: f64 = rest.get(12)?.parse().ok()?;
            Some((ut + st) / 100.0)
        })
        .unwrap_or(f64::NAN);
    let rss = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))?
                .split_whitespace()
                .nth(1)?
                .parse()
                .ok()
        })
        .unwrap_or(0);
    (cpu, rss)
}

/// The frames of the stack in `stack`, in its order.
fn frame_paths(stack: &Path) -> Result<Vec<PathBuf>> {
    let st = dualbracket_io::Stack::open(stack)?;
    Ok(st.frames.iter().map(|f| f.path.clone()).collect())
}

/// Every frame decoded to luma, frames in parallel. The frame buffers go back to the pool,
/// as in `depth`: the floor is the decoding, not the page faults of a fresh plane per frame
/// (docs/performance.md#allocator).
fn decode_floor(paths: &[PathBuf]) -> Result<f64> {
    let t = Instant::now();
    paths.par_iter().try_for_each(|p| {
        let frame = dualbracket_io::decode::decode_frame(p, LoadRequest::new(false))?.frame;
        frame.luma.give_back();
        anyhow::Ok(())
    })?;
    let s = t.elapsed().as_secs_f64();
    buffers::clear();
    Ok(s)
}

/// Whether libjpeg-turbo's `djpeg` is installed (`apt-get install libjpeg-turbo-progs`).
fn have_djpeg() -> bool {
    Command::new("djpeg").arg("-version").output().is_ok()
}

/// The issue's own floor: `djpeg -grayscale` of every frame, one process a frame, frames in
/// parallel over the cores. None where a frame is not a JPEG.
fn djpeg_floor(paths: &[PathBuf]) -> Result<Option<f64>> {
    let jpeg = |p: &Path| {
        p.extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"))
    };
    if !paths.iter().all(|p| jpeg(p)) {
        return Ok(None);
    }
    let t = Instant::now();
    paths.par_iter().try_for_each(|p| {
        let status = Command::new("djpeg")
            .args(["-grayscale", "-outfile", "/dev/null"])
            .arg(p)
            .status()
            .with_context(|| format!("running djpeg on {}", p.display()))?;
        if !status.success() {
            bail!("djpeg failed on {}", p.display());
        }
        Ok(())
    })?;
    Ok(Some(t.elapsed().as_secs_f64()))
}

struct Run {
    wall: f64,
    cpu: f64,
    rss_mb: f64,
    /// The run's stages and their seconds, as its summary lists them.
    stages: Vec<(String, f64)>,
}

fn run_depth(exe: &Path, stack: &Path, out: &Path, extra: &[String]) -> Result<Run> {
    let stats = out.with_extension("stats.json");
    let t = Instant::now();
    let status = Command::new(exe)
        .arg("depth")
        .arg(stack)
        .arg("--out")
        .arg(out)
        .arg("--force")
        .arg("--quiet")
        .arg("--stats-json")
        .arg(&stats)
        .args(extra)
        .status()
        .context("running dualbracket depth")?;
    let wall = t.elapsed().as_secs_f64();
    if !status.success() {
        bail!("dualbracket depth {} failed", stack.display());
    }
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats)?)?;
    Ok(Run {
        wall,
        cpu: v["cpu_s"].as_f64().unwrap_or(f64::NAN),
        rss_mb: v["peak_rss_kb"].as_f64().unwrap_or(0.0) / 1024.0,
        stages: serde_json::from_value(v["stages"].clone()).unwrap_or_default(),
    })
}

fn stats3(v: &mut [f64]) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2], v[v.len() - 1])
}

/// Runs the benchmark over `cases`, `repeats` times each, with extra `depth` arguments.
pub fn bench(dir: &Path, cases: &[Case], repeats: usize, extra: &[String]) -> Result<()> {
    let exe = std::env::current_exe().context("locating the dualbracket binary")?;
    let djpeg_installed = have_djpeg();
    dualbracket_io::write::ensure_dir(dir)?;
    println!(
        "{:<22} {:>6} {:>6} {:>9} {:>8} {:>24} {:>8} {:>9} {:>10} {:>7} {:>7}",
        "case",
        "frames",
        "MP",
        "decode s",
        "djpeg s",
        "depth wall s min/med/max",
        "CPU s",
        "peak MB",
        "ms/MP-frame",
        "x floor",
        "x djpeg"
    );
    let mut medians: Vec<(Case, f64)> = Vec::new();
    for case in cases {
        let stack = dir.join(case.name());
        if !stack.join("bracket.json").exists() && case.megapixels() > TILE_ABOVE_MP {
            render_tiled(&stack, case)?;
        } else if !stack.join("bracket.json").exists() {
            eprintln!("bench: rendering {} ...", case.name());
            render(&stack, case, 1)?;
        }
        let paths = frame_paths(&stack)?;
        let mut floors: Vec<f64> = (0..repeats)
            .map(|_| decode_floor(&paths))
            .collect::<Result<_>>()?;
        let (_, floor, _) = stats3(&mut floors);
        let mut djpeg: Vec<f64> = if djpeg_installed {
            (0..repeats)
                .map(|_| djpeg_floor(&paths))
                .collect::<Result<Option<_>>>()?
                .unwrap_or_default()
        } else {
            Vec::new()
        };
        let djpeg = (!djpeg.is_empty()).then(|| stats3(&mut djpeg).1);
        let or_dash =
            |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
        let out = dir.join(format!("{}_out", case.name()));
        let runs: Vec<Run> = (0..repeats)
            .map(|_| run_depth(&exe, &stack, &out, extra))
            .collect::<Result<_>>()?;
        let mut walls: Vec<f64> = runs.iter().map(|r| r.wall).collect();
        let (lo, med, hi) = stats3(&mut walls);
        let cpu = runs.iter().map(|r| r.cpu).sum::<f64>() / runs.len() as f64;
        let rss = runs.iter().map(|r| r.rss_mb).fold(0.0, f64::max);
        let per = 1000.0 * med / (case.frames() as f64 * case.megapixels());
        println!(
            "{:<22} {:>6} {:>6.2} {:>9.3} {:>8} {:>8.3}/{:>6.3}/{:>7.3} {:>8.2} {:>9.1} {:>10.2} {:>7.2} {:>7}",
            case.name(),
            case.frames(),
            case.megapixels(),
            floor,
            or_dash(djpeg, 3),
            lo,
            med,
            hi,
            cpu,
            rss,
            per,
            med / floor,
            or_dash(djpeg.map(|d| med / d), 2)
        );
        // The stages of the median run, as its summary lists them.
        let median_run = runs
            .iter()
            .min_by(|a, b| (a.wall - med).abs().total_cmp(&(b.wall - med).abs()));
        if let Some(r) = median_run {
            let stages: Vec<String> = r
                .stages
                .iter()
                .map(|(name, s)| format!("{name} {s:.3}"))
                .collect();
            println!("  stages (s): {}", stages.join(", "));
        }
        medians.push((case.clone(), med));
    }
    print_marginal(&medians);
    enfuse_side_by_side(dir, cases)
}

/// The cost of a frame apart from each run's fixed part: per resolution with several frame
/// counts, the least-squares line wall = fixed + per-frame × frames over the cases' median
/// walls, the per-frame term in ms per megapixel-frame, and the same slope between each
/// pair of consecutive frame counts (flat when the cost is linear in frames).
fn print_marginal(medians: &[(Case, f64)]) {
    // The procedural-texture cases: the photographic one is the same size and frame count
    // as one of them, another stack rather than another frame count.
    let medians: Vec<&(Case, f64)> = medians.iter().filter(|(c, _)| c.photo.is_none()).collect();
    let mut sizes: Vec<(usize, usize)> = medians.iter().map(|(c, _)| (c.width, c.height)).collect();
    sizes.sort();
    sizes.dedup();
    let mut header = false;
    for (w, h) in sizes {
        let mut pts: Vec<(f64, f64)> = medians
            .iter()
            .filter(|(c, _)| (c.width, c.height) == (w, h))
            .map(|(c, t)| (c.frames() as f64, *t))
            .collect();
        if pts.len() < 2 {
            continue;
        }
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mp = (w * h) as f64 / 1e6;
        let n = pts.len() as f64;
        let (mx, my) = (
            pts.iter().map(|p| p.0).sum::<f64>() / n,
            pts.iter().map(|p| p.1).sum::<f64>() / n,
        );
        let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
        let slope = sxy / sxx;
        let fixed = my - slope * mx;
        let steps: Vec<String> = pts
            .windows(2)
            .map(|p| {
                let per = 1000.0 * (p[1].1 - p[0].1) / ((p[1].0 - p[0].0) * mp);
                format!("{}->{}: {per:.2}", p[0].0, p[1].0)
            })
            .collect();
        if !header {
            println!("\nper added frame (median walls; wall = fixed + per-frame x frames)");
            println!(
                "{:<12} {:>9} {:>18}  between consecutive frame counts, ms/MP-frame",
                "size", "fixed s", "per-frame ms/MP"
            );
            header = true;
        }
        println!(
            "{:<12} {:>9.3} {:>18.2}  {}",
            format!("{w}x{h}"),
            fixed,
            1000.0 * slope / mp,
            steps.join("  ")
        );
    }
}

/// Renders `case`'s bracketing at 1/`shrink` of its width and height into `stack`.
fn render(stack: &Path, case: &Case, shrink: usize) -> Result<()> {
    let mut c = dualbracket_sim::SimConfig::default();
    c.camera.width = case.width / shrink;
    c.camera.height = case.height / shrink;
    c.bracket.n_focus = case.n_focus;
    c.bracket.f_numbers = dualbracket_sim::canon_f_numbers(case.n_apertures);
    if let Some(dir) = &case.photo {
        c.textures = dualbracket_sim::TextureFamily::Photo { dir: dir.clone() };
        c.effects = dualbracket_sim::EffectsConfig::camera(2.0, Some(95));
    }
    dualbracket_sim::write_stack(stack, &c, None)?;
    Ok(())
}

/// Cases above this many megapixels are rendered at 1/8 of the width and height and tiled:
/// the simulator needs minutes per frame at 24 MP, and a timing needs frames of the right
/// size with detail that changes with focus, not new ground truth.
const TILE_ABOVE_MP: f64 = 4.0;

/// Renders `case` at 1/8 of its width and height, then writes every frame at full size as
/// 8 × 8 mirrored copies of it (seamless; each copy keeps its focus-dependent detail at the
/// native scale), JPEG quality 90, beside the same manifest without ground truth.
fn render_tiled(stack: &Path, case: &Case) -> Result<()> {
    const TILES: usize = 8;
    let small = stack.with_file_name(format!("{}_tile", case.name()));
    if !small.join("bracket.json").exists() {
        eprintln!("bench: rendering the tile of {} ...", case.name());
        render(&small, case, TILES)?;
    }
    let st = dualbracket_io::Stack::open(&small)?;
    dualbracket_io::write::ensure_dir(stack)?;
    eprintln!(
        "bench: tiling {} frames to {}x{} ...",
        st.frames.len(),
        case.width,
        case.height
    );
    for f in &st.frames {
        let rgb = dualbracket_io::decode::decode_frame(&f.path, LoadRequest::new(true))?
            .frame
            .rgb
            .context("a colour frame")?;
        let big = mirror_tile(&rgb, case.width, case.height);
        dualbracket_io::write::write_jpeg_rgb8(&stack.join(&f.entry.file), &big, 90)?;
    }
    let mut manifest: dualbracket_io::manifest::Manifest =
        serde_json::from_str(&std::fs::read_to_string(small.join("bracket.json"))?)?;
    manifest.ground_truth = None;
    dualbracket_io::write::write_json(&stack.join("bracket.json"), &manifest)?;
    Ok(())
}

/// `src` repeated to `width`×`height`, every other copy mirrored so that the seams match.
fn mirror_tile(
    src: &dualbracket_core::RgbImage,
    width: usize,
    height: usize,
) -> dualbracket_core::RgbImage {
    let (sw, sh) = (src.width, src.height);
    let fold = |v: usize, n: usize| {
        let m = v % (2 * n);
        if m < n {
            m
        } else {
            2 * n - 1 - m
        }
    };
    let mut data = vec![0u8; width * height * 3];
    data.par_chunks_mut(3 * width)
        .enumerate()
        .for_each(|(y, row)| {
            let sy = fold(y, sh);
            for x in 0..width {
                let i = 3 * (sy * sw + fold(x, sw));
                row[3 * x..3 * x + 3].copy_from_slice(&src.data[i..i + 3]);
            }
        });
    dualbracket_core::RgbImage::from_vec(width, height, data)
}

/// PSNR of `image` against the sharp ground truth, when it decodes and matches.
fn psnr_against(truth: &dualbracket::eval::Truth, image: &Path) -> Option<f64> {
    let rgb = dualbracket_io::decode::decode_frame(image, LoadRequest::new(true))
        .ok()?
        .frame
        .rgb?;
    truth.aif_psnr(&rgb)
}

/// The peer: enfuse's focus-stacking all-in-focus (contrast weight only, hard mask) on the
/// same frames, its wall time and PSNR against the ground truth beside ours. Skipped with a
/// note where enfuse is not installed (`apt-get install enfuse`).
fn enfuse_side_by_side(dir: &Path, cases: &[Case]) -> Result<()> {
    if Command::new("enfuse").arg("--version").output().is_err() {
        println!("enfuse not installed: no side-by-side (apt-get install enfuse)");
        return Ok(());
    }
    println!(
        "\n{:<22} {:>12} {:>16} {:>16}",
        "all-in-focus", "enfuse s", "enfuse PSNR dB", "ours PSNR dB"
    );
    for case in cases {
        let stack = dir.join(case.name());
        let st = dualbracket_io::Stack::open(&stack)?;
        let out = dir.join(format!("{}_enfuse.tif", case.name()));
        let t = Instant::now();
        let status = Command::new("enfuse")
            .args([
                "--exposure-weight=0",
                "--saturation-weight=0",
                "--contrast-weight=1",
                "--hard-mask",
                "--contrast-window-size=5",
                "--depth=8",
            ])
            .arg(format!("--output={}", out.display()))
            .args(st.frames.iter().map(|f| f.path.clone()))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .context("running enfuse")?;
        let secs = t.elapsed().as_secs_f64();
        let fmt = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.2}"));
        let truth = dualbracket::eval::Truth::load(&stack).ok();
        let psnr = |image: &Path| truth.as_ref().and_then(|t| psnr_against(t, image));
        let theirs = status.success().then(|| psnr(&out)).flatten();
        let ours = psnr(
            &dir.join(format!("{}_out", case.name()))
                .join(dualbracket::outputs::ALL_IN_FOCUS),
        );
        println!(
            "{:<22} {:>12.2} {:>16} {:>16}",
            case.name(),
            secs,
            if status.success() {
                fmt(theirs)
            } else {
                "failed".to_string()
            },
            fmt(ours)
        );
    }
    Ok(())
}

/// The default scaling table: frames from 10 to 340 at 720×480, and resolution up to 1440×960
/// (`full` adds 24 MP × 34 frames).
pub fn default_cases(full: bool) -> Vec<Case> {
    let case = |width, height, n_focus, n_apertures| Case {
        width,
        height,
        n_focus,
        n_apertures,
        photo: None,
    };
    let mut v = vec![
        case(720, 480, 10, 1),
        case(720, 480, 34, 1),
        case(720, 480, 34, 5),
        case(720, 480, 34, 10),
        case(1440, 960, 34, 1),
    ];
    // The default stack with photographic textures beside the procedural one, where the
    // photographs are at hand (../shared/data/textures).
    if let Some(dir) = crate::suite::SuiteData::discover(None, None).textures {
        v.push(Case {
            photo: Some(dir),
            ..case(720, 480, 34, 10)
        });
    }
    if full {
        v.push(case(6000, 4000, 34, 1));
    }
    v
}
