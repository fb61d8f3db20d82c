//! The Magic Lantern script's card → a stack folder (docs/design.md#manifest).
//!
//! `ml/dualbracket.lua` logs one CSV row per frame to `ML/LOGS/DUALBRK.CSV` (columns by
//! name: `focus_index`, `aperture_index`, `file`, and optionally `focus_distance_mm`,
//! `f_number`, `shutter_s`, `iso`, `focal_length_mm`, ...). Every header line starts a run;
//! the last run is imported unless another is asked for. Its frames are found under the
//! card's `DCIM/*/` (or beside the CSV), copied (never moved: the card is only read) to
//! `fKK_aAA.jpg` in the stack folder, and `bracket.json` is written last, atomically. A run
//! stopped mid-step keeps its complete focus steps; a focus distance of 0 means "not
//! reported" and is left out.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use dualbracket_io::write::{ensure_dir, write_bytes, write_json};
use dualbracket_io::{FrameEntry, IoError, Manifest};

use crate::error::CaptureError;
use crate::plan::frame_file_name;

/// Where the script writes its log, relative to the card root.
pub const ML_LOG: &str = "ML/LOGS/DUALBRK.CSV";

/// Options of [`import_ml_card`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportOptions {
    /// The CSV, when not at `CARD/ML/LOGS/DUALBRK.CSV`.
    pub csv: Option<PathBuf>,
    /// Which run of the log (0 = first); default the last.
    pub run: Option<usize>,
    /// Replace a stack already in the output folder.
    pub force: bool,
    /// The sensor width for the manifest, mm (a 600D: 22.3).
    pub sensor_width_mm: Option<f64>,
}

/// What an import did.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportReport {
    pub manifest: Manifest,
    pub n_focus: usize,
    pub n_apertures: usize,
    /// Runs in the log, and which one was imported.
    pub runs: usize,
    pub run: usize,
    /// What was assumed or dropped, one line each.
    pub notes: Vec<String>,
}

fn bad(path: &Path, msg: impl Into<String>) -> CaptureError {
    CaptureError::Io(IoError::stack(path, msg.into()))
}

/// Reads a CSV log into runs of rows (column name → cell).
fn parse_runs(path: &Path, text: &str) -> Result<Vec<Vec<HashMap<String, String>>>, CaptureError> {
    let mut runs: Vec<Vec<HashMap<String, String>>> = Vec::new();
    let mut header: Option<Vec<String>> = None;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<String> = line.split(',').map(|c| c.trim().to_string()).collect();
        if cells.first().map(String::as_str) == Some("focus_index") {
            header = Some(cells);
            runs.push(Vec::new());
            continue;
        }
        let Some(h) = &header else {
            return Err(bad(
                path,
                format!("line {}: a row before the header", i + 1),
            ));
        };
        if cells.len() != h.len() {
            return Err(bad(
                path,
                format!(
                    "line {}: {} cells for {} columns (a row cut by a power loss?)",
                    i + 1,
                    cells.len(),
                    h.len()
                ),
            ));
        }
        runs.last_mut()
            .expect("a header started a run")
            .push(h.iter().cloned().zip(cells).collect());
    }
    if runs.iter().all(|r| r.is_empty()) {
        return Err(bad(path, "the log holds no frame"));
    }
    Ok(runs)
}

/// Every file under `dir/DCIM/*/` and `dir` itself, by name (case-insensitive).
fn card_files(dirs: &[PathBuf]) -> HashMap<String, PathBuf> {
    let mut out = HashMap::new();
    let mut visit = |d: &Path| {
        if let Ok(rd) = std::fs::read_dir(d) {
            for e in rd.flatten() {
                let p = e.path();
                if p.is_file() {
                    out.entry(e.file_name().to_string_lossy().to_ascii_uppercase())
                        .or_insert(p);
                }
            }
        }
    };
    for d in dirs {
        visit(d);
        if let Ok(rd) = std::fs::read_dir(d.join("DCIM")) {
            for e in rd.flatten() {
                if e.path().is_dir() {
                    visit(&e.path());
                }
            }
        }
    }
    out
}

/// Imports the card at `card` into the stack folder `out`.
pub fn import_ml_card(
    card: &Path,
    out: &Path,
    opts: &ImportOptions,
) -> Result<ImportReport, CaptureError> {
    let csv = opts.csv.clone().unwrap_or_else(|| card.join(ML_LOG));
    let text = std::fs::read_to_string(&csv).map_err(|e| IoError::io(&csv, e))?;
    let runs = parse_runs(&csv, &text)?;
    let run = pick_run(&csv, runs.len(), opts.run)?;
    let rows = &runs[run];
    if rows.is_empty() {
        return Err(bad(&csv, format!("run {run} holds no frame")));
    }
    let mut notes = Vec::new();
    if runs.len() > 1 {
        notes.push(format!(
            "{}: {} runs in the log; imported run {run}",
            csv.display(),
            runs.len()
        ));
    }
    let grid = log_grid(&csv, run, rows, &mut notes)?;
    let places = check_places(card, &csv, out, opts.force)?;
    let (mut frames, copies) = frame_entries(&places, &grid)?;
    // Distances only when every step has one.
    if frames.iter().any(|f| f.focus_distance_m.is_none()) {
        if frames.iter().any(|f| f.focus_distance_m.is_some()) {
            notes.push("focus distances reported for some steps only: left out".into());
        }
        for f in &mut frames {
            f.focus_distance_m = None;
        }
    }
    for (src, dst) in &copies {
        let bytes = std::fs::read(src).map_err(|e| IoError::io(src, e))?;
        write_bytes(dst, &bytes)?;
    }
    let manifest = Manifest {
        focal_length_mm: frames.first().and_then(|f| f.focal_length_mm),
        sensor_width_mm: opts.sensor_width_mm,
        frames,
        ground_truth: None,
    };
    write_json(&out.join("bracket.json"), &manifest)?;
    Ok(ImportReport {
        manifest,
        n_focus: grid.n_focus,
        n_apertures: grid.n_apertures,
        runs: runs.len(),
        run,
        notes,
    })
}

/// Which of the log's `n_runs` runs to import: the one asked for, else the last.
fn pick_run(csv: &Path, n_runs: usize, asked: Option<usize>) -> Result<usize, CaptureError> {
    match asked {
        Some(r) if r < n_runs => Ok(r),
        Some(r) => Err(bad(
            csv,
            format!("run {r} asked for, the log has {n_runs} (0..)"),
        )),
        None => Ok(n_runs - 1),
    }
}

/// One run's rows placed on the focus × aperture grid.
struct LogGrid<'r> {
    /// (focus_index, aperture_index) → the row logged for it.
    rows: BTreeMap<(usize, usize), &'r HashMap<String, String>>,
    /// Complete focus steps (an incomplete last one is left out).
    n_focus: usize,
    n_apertures: usize,
}

/// Places the run's rows on the grid, each cell once. A last focus step the run did not
/// finish is left out (with a note); any other gap means it is not a dual bracketing.
fn log_grid<'r>(
    csv: &Path,
    run: usize,
    rows: &'r [HashMap<String, String>],
    notes: &mut Vec<String>,
) -> Result<LogGrid<'r>, CaptureError> {
    let int =
        |row: &HashMap<String, String>, k: &str, line: usize| -> Result<usize, CaptureError> {
            row.get(k)
                .and_then(|v| v.parse::<usize>().ok())
                .ok_or_else(|| {
                    bad(
                        csv,
                        format!("frame {line} of run {run}: {k} missing or not a count"),
                    )
                })
        };
    let mut grid: BTreeMap<(usize, usize), &HashMap<String, String>> = BTreeMap::new();
    for (i, row) in rows.iter().enumerate() {
        let key = (int(row, "focus_index", i)?, int(row, "aperture_index", i)?);
        if grid.insert(key, row).is_some() {
            return Err(bad(
                csv,
                format!(
                    "focus {} aperture {} is logged twice in run {run}",
                    key.0, key.1
                ),
            ));
        }
    }
    let n_apertures = grid.keys().map(|k| k.1).max().unwrap() + 1;
    let n_logged = grid.keys().map(|k| k.0).max().unwrap() + 1;
    let complete = |k: usize| (0..n_apertures).all(|a| grid.contains_key(&(k, a)));
    let mut n_focus = n_logged;
    if !complete(n_logged - 1) {
        n_focus -= 1;
        notes.push(format!(
            "focus step {} is incomplete (the run was stopped): left out",
            n_logged - 1
        ));
    }
    if let Some(k) = (0..n_focus).find(|&k| !complete(k)) {
        return Err(bad(
            csv,
            format!("focus step {k} of run {run} lacks frames: not a dual bracketing"),
        ));
    }
    if n_focus == 0 {
        return Err(bad(csv, "no complete focus step to import"));
    }
    Ok(LogGrid {
        rows: grid,
        n_focus,
        n_apertures,
    })
}

/// Where the import reads and writes.
struct Places<'a> {
    card: &'a Path,
    csv: &'a Path,
    out: &'a Path,
    /// `out`, canonicalised, to recognise the frames' own folder.
    out_canon: PathBuf,
    /// The card's files by upper-case name ([`card_files`]).
    files: HashMap<String, PathBuf>,
}

/// `p` canonicalised, or unchanged when that fails.
fn canon(p: &Path) -> PathBuf {
    std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf())
}

/// Creates `out` and lists the card's files; refuses to write over a stack unless `force`.
fn check_places<'a>(
    card: &'a Path,
    csv: &'a Path,
    out: &'a Path,
    force: bool,
) -> Result<Places<'a>, CaptureError> {
    ensure_dir(out)?;
    let out_canon = canon(out);
    let csv_dir = csv.parent().map(Path::to_path_buf).unwrap_or_default();
    let files = card_files(&[card.to_path_buf(), csv_dir]);
    if out.join("bracket.json").exists() && !force {
        return Err(bad(
            out,
            "already holds a stack (bracket.json); pass --force to replace it",
        ));
    }
    Ok(Places {
        card,
        csv,
        out,
        out_canon,
        files,
    })
}

/// A logged number, when it parses, is finite and positive (0 means "not reported").
fn positive_number(row: &HashMap<String, String>, k: &str) -> Option<f64> {
    row.get(k)
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|v| v.is_finite() && *v > 0.0)
}

/// A frame to copy: (the file on the card, the file in the stack).
type FrameCopy = (PathBuf, PathBuf);

/// The manifest entry of every grid frame, focus step by step, and the (card file, stack
/// file) copies to make. Each step's focus distance is that of its first frame, when
/// reported. Refuses a frame not on the card and an output folder that holds the frames.
fn frame_entries(
    places: &Places,
    grid: &LogGrid,
) -> Result<(Vec<FrameEntry>, Vec<FrameCopy>), CaptureError> {
    let (csv, card, out) = (places.csv, places.card, places.out);
    let num = positive_number;
    let mut frames = Vec::new();
    let mut copies = Vec::new();
    for k in 0..grid.n_focus {
        // One focus distance per step: that of its first frame, when reported.
        let step_distance = num(grid.rows[&(k, 0)], "focus_distance_mm").map(|mm| mm / 1000.0);
        for a in 0..grid.n_apertures {
            let row = grid.rows[&(k, a)];
            let name = row.get("file").cloned().unwrap_or_default();
            if name.is_empty() {
                return Err(bad(
                    csv,
                    format!("focus {k} aperture {a}: no file name logged"),
                ));
            }
            let src = places
                .files
                .get(&name.to_ascii_uppercase())
                .ok_or_else(|| {
                    bad(
                        card,
                        format!("{name} (focus {k}, aperture {a}) is not on the card under DCIM/"),
                    )
                })?;
            if src.parent().map(canon).as_deref() == Some(places.out_canon.as_path()) {
                return Err(bad(
                    out,
                    "the output folder is where the frames are: choose another one",
                ));
            }
            let file = frame_file_name(k, a);
            copies.push((src.clone(), out.join(&file)));
            frames.push(FrameEntry {
                file,
                focus_index: k,
                aperture_index: a,
                focus_distance_m: step_distance,
                f_number: num(row, "f_number"),
                focal_length_mm: num(row, "focal_length_mm"),
                exposure_time_s: num(row, "shutter_s"),
                iso: num(row, "iso"),
            });
        }
    }
    Ok((frames, copies))
}
