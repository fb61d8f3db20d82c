//! The files `dualbracket depth` writes (docs/design.md#outputs; the names are a contract), all
//! atomically, plus the contact sheet and a self-contained report page. An existing output
//! folder is only written into with `--force`, and never where an output would replace an
//! input frame.
//!
//! A run's files are written into a hidden staging folder inside the output folder and moved
//! to their names together once every one is written ([`Staging`]): a run that fails leaves
//! the folder's earlier results as they were. The files that are final before the run ends
//! (the all-in-focus image, the source frames, the confidence) are written while the
//! regularisation runs ([`EarlyOutputs`]).

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use dualbracket_core::{DepthResult, EarlyOutputs, Plane, Ready, BEYOND, NEARER};
use dualbracket_io::{write, write_glb_mesh, write_ply_point_cloud, Intrinsics};
use rayon::prelude::*;

/// Contracted output names.
pub const FOCUS_INDEX: &str = "focus_index.tiff";
pub const DEPTH_M: &str = "depth_m.tiff";
pub const DEPTH_MM: &str = "depth_mm.png";
pub const CONFIDENCE: &str = "confidence.tiff";
pub const UNRELIABLE: &str = "unreliable.png";
pub const INITIAL_INDEX: &str = "initial_index.tiff";
pub const INPAINTED_INDEX: &str = "inpainted_index.tiff";
pub const ALL_IN_FOCUS: &str = "all_in_focus.png";
pub const REPORT: &str = "report.html";
pub const CONTACT_SHEET: &str = "contact_sheet.png";
/// 16-bit: the frame each all-in-focus pixel came from, focus_index · apertures + aperture_index.
pub const SOURCE_FRAME: &str = "source_frame.png";
/// 8-bit: 0 in range, 128 nearer than the nearest focus, 255 beyond the far limit.
pub const OUT_OF_RANGE: &str = "out_of_range.png";
/// Binary PLY point cloud coloured from the all-in-focus image (metric stacks only).
pub const POINT_CLOUD: &str = "point_cloud.ply";
/// glTF 2.0 binary mesh of the depth grid, cut at depth edges (metric stacks only).
pub const MESH: &str = "mesh.glb";
pub const ALL: [&str; 14] = [
    FOCUS_INDEX,
    DEPTH_M,
    DEPTH_MM,
    CONFIDENCE,
    UNRELIABLE,
    INITIAL_INDEX,
    INPAINTED_INDEX,
    ALL_IN_FOCUS,
    REPORT,
    CONTACT_SHEET,
    SOURCE_FRAME,
    OUT_OF_RANGE,
    POINT_CLOUD,
    MESH,
];

/// Checks that `out` may be written: refuses an existing folder that already holds outputs
/// unless `force`, and always refuses to overwrite any of `inputs`.
pub fn prepare_out_dir(out: &Path, force: bool, inputs: &[PathBuf]) -> Result<()> {
    if out.exists() && !out.is_dir() {
        bail!("{}: exists and is not a folder", out.display());
    }
    if out.is_dir() && !force {
        let existing: Vec<&str> = ALL
            .iter()
            .copied()
            .filter(|n| out.join(n).exists())
            .collect();
        if !existing.is_empty() {
            bail!(
                "{}: already holds results ({}); pass --force to replace them",
                out.display(),
                existing.join(", ")
            );
        }
    }
    write::ensure_dir(out)?;
    let canon_out = out
        .canonicalize()
        .with_context(|| format!("{}", out.display()))?;
    for input in inputs {
        if let (Some(dir), Some(name)) = (input.parent(), input.file_name()) {
            if dir.canonicalize().ok().as_deref() == Some(canon_out.as_path())
                && ALL.iter().any(|n| std::ffi::OsStr::new(n) == name)
            {
                bail!(
                    "{}: an output would overwrite this input frame; choose another --out",
                    input.display()
                );
            }
        }
    }
    Ok(())
}

/// A run's output files until they are all written: a hidden folder inside the output
/// folder, whose files [`Staging::commit`] moves to their names (a rename each, on the same
/// file system). Dropped without a commit, it is removed with whatever it holds.
pub struct Staging {
    dir: tempfile::TempDir,
    out: PathBuf,
}

impl Staging {
    pub fn new(out: &Path) -> Result<Self> {
        let dir = tempfile::Builder::new()
            .prefix(".dualbracket-staging-")
            .tempdir_in(out)
            .with_context(|| format!("{}: creating a staging folder", out.display()))?;
        Ok(Staging {
            dir,
            out: out.to_path_buf(),
        })
    }

    /// Where the files are written.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// Takes an earlier run's outputs out of the output folder and deletes them, so that
    /// [`Staging::commit`] then renames onto free names: replacing a file by a rename frees
    /// the old one's blocks in the rename itself, which on a file system that discards freed
    /// blocks at once waits on the disk (580 MB of 24 MP outputs: 0.25–0.5 s). Run beside the
    /// writing of the last outputs, once nothing but writing is left to fail. The files are
    /// moved into a hidden folder first (a rename each), which is then removed; a file that
    /// will not move is left for the commit to replace, as it would have been.
    pub fn remove_earlier(&self) -> Result<()> {
        let old: Vec<PathBuf> = ALL
            .iter()
            .map(|n| self.out.join(n))
            .filter(|p| p.is_file())
            .collect();
        if old.is_empty() {
            return Ok(());
        }
        let aside = tempfile::Builder::new()
            .prefix(".dualbracket-replaced-")
            .tempdir_in(&self.out)
            .with_context(|| {
                format!(
                    "{}: creating a folder for the replaced outputs",
                    self.out.display()
                )
            })?;
        for p in old {
            let to = aside.path().join(p.file_name().expect("an output's name"));
            if std::fs::rename(&p, &to).is_err() {
                break;
            }
        }
        aside
            .close()
            .with_context(|| format!("{}: removing the replaced outputs", self.out.display()))
    }

    /// Moves every staged file to its name in the output folder (replacing an earlier run's),
    /// then removes the staging folder.
    pub fn commit(self) -> Result<()> {
        let entries =
            std::fs::read_dir(self.dir()).with_context(|| self.dir().display().to_string())?;
        for entry in entries {
            let entry = entry.with_context(|| self.dir().display().to_string())?;
            let to = self.out.join(entry.file_name());
            std::fs::rename(entry.path(), &to).with_context(|| format!("{}", to.display()))?;
        }
        Ok(())
    }
}

/// An early output under way: its name and the thread writing it.
pub type Started<'scope> = (
    &'static str,
    std::thread::ScopedJoinHandle<'scope, Result<()>>,
);

/// Writes the parts of the result that are final before the run ends ([`Ready`]) into the
/// staging folder, each on a thread of its own, while the pipeline goes on. The images and
/// planes are shared with the pipeline ([`Ready`]): each thread holds its part until
/// written, with no copy.
pub struct EarlyWriter<'scope, 'env> {
    pub scope: &'scope std::thread::Scope<'scope, 'env>,
    pub dir: &'env Path,
    /// The files under way: their names and threads.
    pub started: Mutex<Vec<Started<'scope>>>,
}

impl<'scope, 'env> EarlyWriter<'scope, 'env> {
    fn start(&self, name: &'static str, write: impl FnOnce(&Path) -> Result<()> + Send + 'scope) {
        let path = self.dir.join(name);
        let handle = self.scope.spawn(move || {
            lower_priority();
            write(&path)
        });
        self.started
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push((name, handle));
    }

    /// Waits for the files under way; returns their names, or the first failure.
    pub fn finish(self) -> Result<Vec<&'static str>> {
        let started = self.started.into_inner().unwrap_or_else(|e| e.into_inner());
        let mut names = Vec::new();
        for (name, handle) in started {
            handle
                .join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p))?;
            names.push(name);
        }
        Ok(names)
    }
}

impl EarlyOutputs for EarlyWriter<'_, '_> {
    fn ready(&self, part: Ready<'_>) {
        match part {
            Ready::AllInFocus {
                image,
                source_frame,
            } => {
                let (w, h) = (image.width, image.height);
                self.start(ALL_IN_FOCUS, move |p| Ok(write::write_png_rgb8(p, &image)?));
                let source = source_frame_u16(source_frame);
                self.start(SOURCE_FRAME, move |p| {
                    Ok(write::write_png_gray16(p, w, h, &source)?)
                });
            }
            Ready::Credibility(plane) => {
                self.start(CONFIDENCE, move |p| Ok(write::write_tiff_f32(p, &plane)?));
            }
            Ready::Initial(plane) => {
                self.start(INITIAL_INDEX, move |p| {
                    Ok(write::write_tiff_f32(p, &plane)?)
                });
            }
            _ => {}
        }
    }
}

/// Lowers the calling thread's scheduling priority (nice 10), so that an early output's
/// encoding takes the cores where the pipeline leaves them idle rather than slowing it down.
/// (On Linux a thread has a nice value of its own.) Elsewhere, and where refused, nothing.
fn lower_priority() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: a plain system call on the calling thread (who = 0); failure only leaves the
    // priority as it was.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, 10);
    }
}

/// The source frame of each pixel as the 16-bit PNG holds it (saturated).
fn source_frame_u16(source: &[u32]) -> Vec<u16> {
    map_par(source, |f| f.min(u16::MAX as u32) as u16)
}

/// `f` of each element, across the cores in pieces whose loops vectorise (rayon's element-wise
/// `collect` does not: at 24 MP the outputs' per-pixel maps took 0.1 s of two cores' wall).
fn map_par<T: Copy + Sync, U: Copy + Default + Send>(v: &[T], f: impl Fn(T) -> U + Sync) -> Vec<U> {
    map_pieces(v, |v, o| {
        for (o, &v) in o.iter_mut().zip(v) {
            *o = f(v);
        }
    })
}

/// `piece(input, output)` over pieces of `v` and of a new buffer as long, across the cores.
fn map_pieces<T: Sync, U: Copy + Default + Send>(
    v: &[T],
    piece: impl Fn(&[T], &mut [U]) + Sync,
) -> Vec<U> {
    const PIECE: usize = 1 << 14;
    let mut out = vec![U::default(); v.len()];
    out.par_chunks_mut(PIECE)
        .zip(v.par_chunks(PIECE))
        .for_each(|(o, v)| piece(v, o));
    out
}

/// Metres → 16-bit millimetres, 0 = no value: [`mm_of`] per pixel, across the cores (at
/// 24 MP it took 0.15 s on one, at the end of the run).
pub fn depth_to_mm(depth_m: &Plane) -> Vec<u16> {
    map_pieces(&depth_m.data, mm_row)
}

dualbracket_core::avx2_kernel! {
    /// [`mm_of`] of each of `z` into `out`, without branches (so that it vectorises).
    fn mm_row(z: &[f32], out: &mut [u16]) {
        for (o, &z) in out.iter_mut().zip(z) {
            *o = mm_of(z);
        }
    }
}

/// One depth in metres as whole millimetres, rounded half away from zero; 0 where it is not
/// a number or outside 0.5 ..= 65535 mm. Within that range `(mm + 0.5)` truncated is
/// `mm.round()` to the bit (the sum is exact below 2⁵², and where it crosses a power of two
/// it rounds to a multiple of that power's ulp, never up to the next integer), without the
/// libm call `round` is on CPUs before SSE4.1.
#[inline(always)]
fn mm_of(z: f32) -> u16 {
    let mm = z as f64 * 1000.0;
    // Not a number and infinities fail the comparisons.
    let kept = if (0.5..=65535.0).contains(&mm) {
        mm + 0.5
    } else {
        0.0
    };
    // SAFETY: `kept` is 0 or within 1 ..= 65535.5: finite, and its truncation fits in u32.
    unsafe { kept.to_int_unchecked::<u32>() as u16 }
}

/// Points of the PLY cloud at most (larger frames are subsampled).
const CLOUD_MAX_POINTS: usize = 2_000_000;
/// Vertices of the GLB mesh at most.
const MESH_MAX_VERTICES: usize = 250_000;
/// The mesh is cut where depth jumps by more than this fraction within a grid cell.
const MESH_MAX_REL_JUMP: f32 = 0.1;

/// Subsampling stride that keeps `w · h / stride²` under `max`.
fn stride_for(w: usize, h: usize, max: usize) -> usize {
    (((w * h) as f64 / max as f64).sqrt().ceil() as usize).max(1)
}

/// Writes one output file to the given path, returning a note for the summary, if any.
type WriteTaskFn<'a> = Box<dyn FnOnce(&Path) -> Result<Option<String>> + Send + 'a>;
/// One output file: its name and the closure that writes it.
type WriteTask<'a> = (&'static str, WriteTaskFn<'a>);

/// Writes every contracted file for `result` into `out` but those named in `written` (already
/// there), and the 3D exports when the depth is metric and `intrinsics` are known; returns the
/// files and notes for the summary. The files are independent and written in parallel (each
/// atomically).
pub fn write_depth_outputs<'a>(
    out: &Path,
    r: &'a DepthResult,
    intrinsics: Option<Intrinsics>,
    written: &[&str],
) -> Result<(Vec<PathBuf>, Vec<String>)> {
    let (w, h) = (r.width, r.height);
    // The two shapes most files take: a float map as TIFF, a per-pixel code as 8-bit PNG.
    let tiff = |plane: &'a Plane| -> WriteTaskFn<'a> {
        Box::new(move |p| {
            write::write_tiff_f32(p, plane)?;
            Ok(None)
        })
    };
    let png8 = |code: Box<dyn Fn() -> Vec<u8> + Send + 'a>| -> WriteTaskFn<'a> {
        Box::new(move |p| {
            write::write_png_gray8(p, w, h, &code())?;
            Ok(None)
        })
    };
    let mut tasks: Vec<WriteTask> = vec![
        (FOCUS_INDEX, tiff(&r.focus_index)),
        (INITIAL_INDEX, tiff(&r.initial)),
        (INPAINTED_INDEX, tiff(&r.inpainted)),
        (CONFIDENCE, tiff(&r.credibility)),
        (
            UNRELIABLE,
            png8(Box::new(|| {
                map_par(&r.unreliable, |u| if u { 255 } else { 0 })
            })),
        ),
        (
            ALL_IN_FOCUS,
            Box::new(|p| Ok(write::write_png_rgb8(p, &r.all_in_focus).map(|_| None)?)),
        ),
        (
            SOURCE_FRAME,
            Box::new(move |p| {
                write::write_png_gray16(p, w, h, &source_frame_u16(&r.source_frame))?;
                Ok(None)
            }),
        ),
        (
            OUT_OF_RANGE,
            png8(Box::new(|| {
                map_par(&r.range, |c| match c {
                    NEARER => 128,
                    BEYOND => 255,
                    _ => 0,
                })
            })),
        ),
    ];
    let mut notes = Vec::new();
    if let Some(d) = &r.depth_m {
        tasks.push((DEPTH_M, tiff(d)));
        tasks.push((
            DEPTH_MM,
            Box::new(move |p| {
                write::write_png_gray16(p, w, h, &depth_to_mm(d))?;
                Ok(None)
            }),
        ));
    }
    match (&r.depth_m, intrinsics) {
        (Some(d), Some(k)) => {
            let rgb = &r.all_in_focus.data;
            tasks.push((
                POINT_CLOUD,
                Box::new(move |p| {
                    let stride = stride_for(w, h, CLOUD_MAX_POINTS);
                    let points = write_ply_point_cloud(p, &d.data, w, h, rgb, &k, stride)?;
                    Ok(Some(format!(
                        "3D: {points} points (every {stride} px) in {POINT_CLOUD}"
                    )))
                }),
            ));
            tasks.push((
                MESH,
                Box::new(move |p| {
                    let stride = stride_for(w, h, MESH_MAX_VERTICES);
                    let (vertices, triangles) =
                        write_glb_mesh(p, &d.data, w, h, rgb, &k, stride, MESH_MAX_REL_JUMP)?;
                    Ok(Some(format!(
                        "3D: {vertices} vertices and {triangles} triangles (every {stride} px) in {MESH}"
                    )))
                }),
            ));
        }
        (None, _) => notes.push(
            "no metric depth (focus distances unknown): no depth_m/depth_mm, point cloud or mesh"
                .into(),
        ),
        (Some(_), None) => notes.push(
            "no point cloud or mesh: focal length or sensor width unknown (add them to bracket.json)"
                .into(),
        ),
    }
    let files: Vec<PathBuf> = tasks.iter().map(|(name, _)| out.join(name)).collect();
    tasks.retain(|(name, _)| !written.contains(name));
    // A thread per file rather than the cores' pool: each file ends with an fsync that waits
    // on the disk, and the other files' encoding goes on meanwhile.
    let results: Vec<Result<Option<String>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = tasks
            .into_iter()
            .map(|(name, write)| {
                let path = out.join(name);
                scope.spawn(move || write(&path))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    let mut written_notes = Vec::new();
    for res in results {
        if let Some(note) = res? {
            written_notes.push(note);
        }
    }
    written_notes.extend(notes);
    Ok((files, written_notes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn millimetres_with_no_value_as_zero() {
        let p = Plane::from_vec(4, 1, vec![0.25, f32::INFINITY, 70.0, f32::NAN]);
        assert_eq!(depth_to_mm(&p), vec![250, 0, 0, 0]);
    }

    /// The truncated sum is `round` to the bit: at the ends of the range, at halves and just
    /// beside them, and on a million random depths of every scale; one at a time and in rows.
    #[test]
    fn millimetres_round_as_round_does() {
        let plain = |z: f32| -> u16 {
            let mm = z as f64 * 1000.0;
            if mm.is_finite() && (0.5..=65535.0).contains(&mm) {
                mm.round() as u16
            } else {
                0
            }
        };
        let mut zs: Vec<f32> = vec![
            0.0,
            -0.001,
            0.0005,
            0.000_499_9,
            0.0015,
            0.0025,
            1.2345,
            65.535,
            65.5354,
            65.536,
            65.534_5,
        ];
        for k in 1..70_000u32 {
            let z = (k as f32 - 0.5) / 1000.0;
            zs.extend([
                z,
                f32::from_bits(z.to_bits() - 1),
                f32::from_bits(z.to_bits() + 1),
            ]);
        }
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..1_000_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            // Uniform in log over 1e-5 .. 1e3 m.
            let t = (state >> 11) as f64 / (1u64 << 53) as f64;
            zs.push(10f64.powf(-5.0 + 8.0 * t) as f32);
        }
        for &z in &zs {
            assert_eq!(mm_of(z), plain(z), "{z:e} m");
        }
        // And in rows, as the kernel's copy for this CPU runs them.
        let n = zs.len();
        let got = depth_to_mm(&Plane::from_vec(n, 1, zs.clone()));
        let expected: Vec<u16> = zs.iter().map(|&z| plain(z)).collect();
        assert_eq!(got, expected);
    }
}
