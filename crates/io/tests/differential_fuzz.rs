//! Differential fuzzing on stable Rust, without cargo-fuzz: valid files mutated by a plain
//! deterministic generator (docs/fuzzing.md).
//!
//! JPEG: the seeds are the workspace encoder's files (jpeg-encoder, as the simulator writes
//! them, and at every sampling, restart interval, quality, progressive, optimised tables),
//! libjpeg-turbo's when `cjpeg` is installed, and the JPEGs of `shared/data` (their first rows:
//! the frame header lowered as `decode_frame` lowers it for the first rows). Each input is a seed with one
//! to four mutations: bit flips, byte overwrites, random runs in the entropy-coded data,
//! truncations (with and without an end of image after them), markers inserted, removed or
//! renumbered, Huffman and quantisation tables, segment lengths, dimensions, sampling
//! factors, scan headers and restart intervals altered, segments copied or dropped, splices.
//! For each one our own decoder and zune-jpeg must agree: where ours gives pixels, zune-jpeg
//! gives the same ones (ours may hand any file over to zune-jpeg, as designed); and the
//! whole frame decode (`decode_frame`'s path, every variant) never panics, hangs or takes
//! memory out of proportion to the file (beyond a fixed allowance).
//!
//! PNG, TIFF and EXIF: the crate's writers' files, the png and tiff encoders' other layouts,
//! hand-made TIFFs and EXIF blocks (IFD chains, an EXIF IFD, a Canon maker note with its
//! ShotInfo) and the real EXIF blocks of `shared/data`, mutated in their structure (IFD entry
//! counts, types and offsets, next-IFD links into loops, huge counts, PNG chunks with their
//! CRC fixed) and byte by byte, through `decode_frame`, `read_dimensions`, `read_exif` and
//! `Stack::open` of a folder holding the file: no panic, no hang, bounded memory, every
//! error naming the file, and a file's EXIF read from it as from its raw block.
//!
//! `fuzz_ci_subset` runs a fixed seed for a bounded time; `DUALBRACKET_FUZZ_INPUTS=N` runs N
//! JPEG inputs (and N / 10 file inputs, or `DUALBRACKET_FUZZ_FILE_INPUTS`) with no time
//! bound. Inputs that fail are written (shrunk) to `target/fuzz-findings/`; those kept as
//! regressions live in `tests/regressions/` and are replayed by `regressions_replay`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use dualbracket_core::LoadRequest;
use dualbracket_io::decode::MAX_PIXELS;
use dualbracket_io::fuzzing::{jpeg_frame, ours};
use dualbracket_io::DecodedFrame;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

// ---------------------------------------------------------------------------------------
// Memory: a counting allocator, per thread (an input runs on one thread).

struct Counting;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn count(delta: isize) {
    let _ = LIVE.try_with(|l| {
        let v = l.get() + delta;
        l.set(v);
        let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
    });
}

// SAFETY: every call is forwarded to the system allocator unchanged; the counters are
// thread-local cells without destructors.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(layout.size() as isize);
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count(layout.size() as isize);
        System.alloc_zeroed(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count(-(layout.size() as isize));
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new: usize) -> *mut u8 {
        count(new as isize - layout.size() as isize);
        System.realloc(ptr, layout, new)
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f`, returning its result and the most memory it held at once beyond what was held
/// before (bytes, this thread's allocations).
fn measured<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let start = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(start));
    let out = f();
    let peak = PEAK.with(Cell::get);
    (out, (peak - start).max(0) as usize)
}

// ---------------------------------------------------------------------------------------
// Panics: those of the third-party decoders are expected (the crate runs them under
// catch_unwind) and kept quiet; any other one is printed as usual.

thread_local! {
    static QUIET: Cell<bool> = const { Cell::new(false) };
}

fn install_quiet_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET.with(Cell::get) {
                default(info);
            }
        }));
    });
}

/// `f` under catch_unwind with the panic message suppressed: Err when it panicked.
fn quietly<T>(f: impl FnOnce() -> T) -> Result<T, ()> {
    QUIET.with(|q| q.set(true));
    let r = catch_unwind(AssertUnwindSafe(f)).map_err(|_| ());
    QUIET.with(|q| q.set(false));
    r
}

// ---------------------------------------------------------------------------------------
// A plain deterministic generator (SplitMix64).

#[derive(Clone)]
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Self {
        let mut r = Rng(seed ^ 0x9E37_79B9_7F4A_7C15);
        r.next();
        r
    }
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in 0..n (n ≥ 1).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn chance(&mut self, p: f64) -> bool {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 > 1.0 - p
    }
    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
    /// A value that tends to find bugs for a field of `bits` bits, around `old`.
    fn interesting(&mut self, old: u64, bits: u32) -> u64 {
        let max = if bits >= 64 {
            u64::MAX
        } else {
            (1 << bits) - 1
        };
        let v = match self.below(9) {
            0 => 0,
            1 => 1,
            2 => max,
            3 => max / 2 + self.below(2) as u64,
            4 => old.wrapping_add(1 + self.below(16) as u64),
            5 => old.wrapping_sub(1 + self.below(16) as u64),
            6 => old.wrapping_mul(2 + self.below(3) as u64),
            7 => 1 << self.below(bits as usize),
            _ => self.next(),
        };
        v & max
    }
}

// ---------------------------------------------------------------------------------------
// Settings.

fn env_usize(name: &str) -> Option<usize> {
    std::env::var(name).ok().and_then(|v| v.trim().parse().ok())
}

fn base_seed() -> u64 {
    std::env::var("DUALBRACKET_FUZZ_SEED")
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(20_240_601)
}

fn findings_dir() -> PathBuf {
    std::env::var_os("DUALBRACKET_FUZZ_FINDINGS")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/fuzz-findings"))
}

fn shared_data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

/// The seed of input `index` of a run seeded `seed`, for one family (JPEG or files).
fn input_rng(seed: u64, family: u64, index: usize) -> Rng {
    let mut r = Rng::new(seed ^ family.wrapping_mul(0xA24B_AED4_963E_E407));
    let mixed = r.next() ^ (index as u64).wrapping_mul(0x9FB2_1C65_1E98_DF25);
    Rng::new(mixed)
}

// ---------------------------------------------------------------------------------------
// Seed images.

/// A simulator-like picture: smooth shading, a texture, sharp edges, flat patches and noise.
fn picture(w: usize, h: usize, seed: u32) -> Vec<u8> {
    let mut x = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
    let mut out = Vec::with_capacity(3 * w * h);
    for py in 0..h {
        for px in 0..w {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let noise = (x >> 28) as f32 - 8.0;
            let t = ((px as f32 * 0.37).sin() * (py as f32 * 0.23).cos()) * 60.0;
            let edge = if (px * 3 + py * 2) % 41 < 20 {
                50.0
            } else {
                -30.0
            };
            let flat = (px / 12 + py / 12) % 5 == 0;
            for c in 0..3 {
                let base = 40.0 + 150.0 * px as f32 / w.max(1) as f32 + 20.0 * c as f32;
                let v = if flat {
                    90.0 + 40.0 * c as f32
                } else {
                    base + t + edge + noise
                };
                out.push(v.clamp(0.0, 255.0) as u8);
            }
        }
    }
    out
}

struct Seed {
    name: String,
    data: Vec<u8>,
    /// The frame header's height was lowered (a real file's first rows): the scan goes on
    /// past them, as `decode_frame` reads the first rows.
    partial: bool,
}

fn encode_jpeg(
    w: usize,
    h: usize,
    sampling: Option<jpeg_encoder::SamplingFactor>,
    restart: u16,
    quality: u8,
    progressive: bool,
    optimized: bool,
) -> Vec<u8> {
    let rgb = picture(w, h, (w * 131 + h * 7 + quality as usize) as u32);
    let mut out = Vec::new();
    let mut enc = jpeg_encoder::Encoder::new(&mut out, quality);
    enc.set_restart_interval(restart);
    enc.set_progressive(progressive);
    enc.set_optimized_huffman_tables(optimized);
    match sampling {
        Some(s) => {
            enc.set_sampling_factor(s);
            enc.encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
                .unwrap();
        }
        None => {
            let grey: Vec<u8> = rgb.iter().step_by(3).copied().collect();
            enc.encode(&grey, w as u16, h as u16, jpeg_encoder::ColorType::Luma)
                .unwrap();
        }
    }
    out
}

/// Segment boundaries of a JPEG up to its first scan: (offset of the marker, marker, offset
/// past the segment). The scan's entry holds its header; the data follows it.
fn segments(data: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut out = Vec::new();
    let mut pos = 2usize;
    while pos + 4 <= data.len() && out.len() < 200 {
        if data[pos] != 0xFF {
            break;
        }
        let m = data[pos + 1];
        if m == 0xFF {
            pos += 1;
            continue;
        }
        if matches!(m, 0x01 | 0xD0..=0xD8) {
            out.push((pos, m, pos + 2));
            pos += 2;
            continue;
        }
        let len = u16::from_be_bytes([data[pos + 2], data[pos + 3]]) as usize;
        let end = (pos + 2 + len).min(data.len());
        out.push((pos, m, end));
        if m == 0xDA || m == 0xD9 {
            break;
        }
        pos = end.max(pos + 2);
    }
    out
}

/// The entropy-coded data of the first scan: (start, end before the marker that ends it).
fn scan_data(data: &[u8]) -> Option<(usize, usize)> {
    let &(_, m, start) = segments(data).last()?;
    if m != 0xDA {
        return None;
    }
    let mut i = start;
    while i + 1 < data.len() {
        if data[i] == 0xFF && !matches!(data[i + 1], 0x00 | 0xD0..=0xD7 | 0xFF) {
            return Some((start, i));
        }
        i += 1;
    }
    Some((start, data.len()))
}

/// The first frame header's (offset of its segment, marker).
fn sof(data: &[u8]) -> Option<(usize, u8)> {
    segments(data)
        .into_iter()
        .find(|&(_, m, _)| matches!(m, 0xC0..=0xCF) && !matches!(m, 0xC4 | 0xC8 | 0xCC))
        .map(|(p, m, _)| (p, m))
}

/// Declared (width, height) of the first frame header.
fn declared_size(data: &[u8]) -> Option<(usize, usize)> {
    let (p, _) = sof(data)?;
    let b = data.get(p + 5..p + 9)?;
    Some((
        u16::from_be_bytes([b[2], b[3]]) as usize,
        u16::from_be_bytes([b[0], b[1]]) as usize,
    ))
}

/// A real file's first rows: its frame header lowered to `rows`, the scan cut some way past
/// them (with an end of image), as `decode_frame` reads a file's first rows.
fn first_rows_of(data: &[u8], rows: usize) -> Option<Vec<u8>> {
    let (p, m) = sof(data)?;
    if !matches!(m, 0xC0 | 0xC1) {
        return None;
    }
    let (_, h) = declared_size(data)?;
    let (start, end) = scan_data(data)?;
    let mut out = data.to_vec();
    out[p + 5..p + 7].copy_from_slice(&(rows.min(h) as u16).to_be_bytes());
    // Enough data for the rows (and some more), the rest cut.
    let share = (end - start) * (rows + 32) / h.max(1);
    let keep = (start + share + 4096).min(end);
    out.truncate(keep);
    // No marker cut in half.
    while out.last() == Some(&0xFF) {
        out.pop();
    }
    out.extend_from_slice(&[0xFF, 0xD9]);
    Some(out)
}

fn jpeg_seeds() -> Vec<Seed> {
    use jpeg_encoder::SamplingFactor as S;
    let mut seeds = Vec::new();
    let mut add = |name: String, data: Vec<u8>, partial: bool| {
        seeds.push(Seed {
            name,
            data,
            partial,
        })
    };
    // As the simulator writes its frames.
    for (w, h) in [(48usize, 32usize), (61, 37)] {
        let img = dualbracket_core::RgbImage::from_vec(w, h, picture(w, h, 5));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sim.jpg");
        dualbracket_io::write::write_jpeg_rgb8(&p, &img, 95).unwrap();
        add(format!("sim-{w}x{h}"), std::fs::read(&p).unwrap(), false);
    }
    let samplings: [(Option<S>, &str); 10] = [
        (None, "grey"),
        (Some(S::R_4_4_4), "444"),
        (Some(S::R_4_2_2), "422"),
        (Some(S::R_4_2_0), "420"),
        (Some(S::R_4_4_0), "440"),
        (Some(S::F_2_2), "F22"),
        (Some(S::F_2_1), "F21"),
        (Some(S::F_1_2), "F12"),
        (Some(S::R_4_1_1), "411"),
        (Some(S::R_4_4_1), "441"),
    ];
    let sizes = [(8usize, 8usize), (17, 13), (33, 24), (40, 40)];
    let mut n = 0usize;
    for (si, &(s, sname)) in samplings.iter().enumerate() {
        for restart in [0u16, 1, 2, 5] {
            let (w, h) = sizes[(si + restart as usize) % sizes.len()];
            let quality = [30u8, 75, 95, 100][n % 4];
            n += 1;
            add(
                format!("{sname}-ri{restart}-q{quality}-{w}x{h}"),
                encode_jpeg(w, h, s, restart, quality, false, false),
                false,
            );
        }
    }
    for (s, sname) in [(Some(S::R_4_2_0), "420"), (None, "grey")] {
        add(
            format!("{sname}-progressive"),
            encode_jpeg(24, 16, s, 0, 85, true, false),
            false,
        );
        add(
            format!("{sname}-optimised"),
            encode_jpeg(24, 16, s, 0, 85, false, true),
            false,
        );
    }
    // libjpeg-turbo's, where installed (optimised tables with long codes, restarts by rows).
    if std::process::Command::new("cjpeg")
        .arg("-version")
        .output()
        .is_ok()
    {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (37usize, 29usize);
        let ppm = dir.path().join("in.ppm");
        let mut bytes = format!("P6\n{w} {h}\n255\n").into_bytes();
        bytes.extend_from_slice(&picture(w, h, 9));
        std::fs::write(&ppm, bytes).unwrap();
        let options: [&[&str]; 4] = [
            &["-quality", "90", "-optimize"],
            &["-quality", "80", "-sample", "2x1", "-restart", "1"],
            &["-quality", "95", "-sample", "2x2", "-restart", "3B"],
            &["-quality", "85", "-grayscale", "-optimize"],
        ];
        for (i, opts) in options.iter().enumerate() {
            if let Ok(out) = std::process::Command::new("cjpeg")
                .args(*opts)
                .arg(&ppm)
                .output()
            {
                if out.status.success() {
                    add(format!("cjpeg-{i}"), out.stdout, false);
                }
            }
        }
    }
    // The real files' first rows.
    let mut real: Vec<PathBuf> = Vec::new();
    for dir in [
        "focus-stack-pcb",
        "phone-balls-unaligned",
        "pixel5-metric",
        "textures",
    ] {
        if let Ok(entries) = std::fs::read_dir(shared_data().join(dir)) {
            let mut files: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension()
                        .and_then(|e| e.to_str())
                        .is_some_and(|e| e.eq_ignore_ascii_case("jpg"))
                })
                .collect();
            files.sort();
            real.extend(files.into_iter().take(2));
        }
    }
    for (i, p) in real.iter().enumerate() {
        let Ok(data) = std::fs::read(p) else { continue };
        let rows = [16usize, 24, 40][i % 3];
        if let Some(cut) = first_rows_of(&data, rows) {
            let name = p.file_stem().unwrap().to_string_lossy().into_owned();
            add(format!("real-{name}-{rows}rows"), cut, true);
        }
    }
    seeds
}

// ---------------------------------------------------------------------------------------
// JPEG mutations.

const MARKERS: [u8; 14] = [
    0xD0, 0xD3, 0xD7, 0xD9, 0xDA, 0xC4, 0xDB, 0xDD, 0xC0, 0xC2, 0xFE, 0xE1, 0xD8, 0x01,
];

/// One mutation of `d` (a JPEG), named for the report.
fn mutate_jpeg(d: &mut Vec<u8>, r: &mut Rng, other: &[u8]) -> &'static str {
    let segs = segments(d);
    let scan = scan_data(d);
    let pick_seg = |r: &mut Rng, want: &[u8]| {
        let c: Vec<_> = segs.iter().filter(|s| want.contains(&s.1)).collect();
        (!c.is_empty()).then(|| *c[r.below(c.len())])
    };
    let in_scan = |r: &mut Rng| {
        scan.filter(|&(s, e)| e > s)
            .map(|(s, e)| s + r.below(e - s))
    };
    match r.below(20) {
        0 => flip_bits(d, r),
        1 => overwrite_bytes(d, r),
        2 | 3 => {
            // A run of random bytes inside the entropy-coded data (50 as the frame).
            let Some(at) = in_scan(r) else {
                return "no scan";
            };
            let n = [1, 4, 16, 50, 64][r.below(5)];
            let end = (at + n).min(scan.unwrap().1);
            for b in &mut d[at..end] {
                *b = r.byte();
            }
            "random run in the scan"
        }
        4 => {
            let cut = r.below(d.len());
            d.truncate(cut.max(2));
            if r.chance(0.5) {
                d.extend_from_slice(&[0xFF, 0xD9]);
                "truncated, end of image after"
            } else {
                "truncated"
            }
        }
        5 => {
            // A marker inserted, in the scan mostly.
            let at = in_scan(r)
                .filter(|_| r.chance(0.8))
                .unwrap_or_else(|| r.below(d.len()));
            let m = if r.chance(0.3) {
                r.byte()
            } else {
                MARKERS[r.below(MARKERS.len())]
            };
            let mut ins = vec![0xFF, m];
            if !matches!(m, 0xD0..=0xD9 | 0x01) && r.chance(0.6) {
                let len = r.below(40) as u16 + 2;
                ins.extend_from_slice(&len.to_be_bytes());
                ins.extend((2..len).map(|_| r.byte()));
            }
            d.splice(at..at, ins);
            "marker inserted"
        }
        6 => {
            // A restart marker removed, or renumbered.
            let rst: Vec<usize> = scan
                .map(|(s, e)| {
                    (s..e.saturating_sub(1))
                        .filter(|&i| d[i] == 0xFF && (0xD0..=0xD7).contains(&d[i + 1]))
                        .collect()
                })
                .unwrap_or_default();
            if rst.is_empty() {
                return "no restart marker";
            }
            let i = rst[r.below(rst.len())];
            if r.chance(0.5) {
                d.drain(i..i + 2);
                "restart marker removed"
            } else {
                d[i + 1] = 0xD0 + r.below(8) as u8;
                "restart marker renumbered"
            }
        }
        7 => {
            // A segment removed.
            let Some((p, _, e)) = pick_seg(r, &[0xC4, 0xDB, 0xDD, 0xC0, 0xC1, 0xE0, 0xE1, 0xFE])
            else {
                return "no segment";
            };
            d.drain(p..e);
            "segment removed"
        }
        8 => {
            // A Huffman table: its class and number, a code count, a symbol.
            let Some((p, _, e)) = pick_seg(r, &[0xC4]) else {
                return "no DHT";
            };
            if e <= p + 4 + 17 {
                return "short DHT";
            }
            let at = match r.below(3) {
                0 => p + 4,
                1 => p + 5 + r.below(16),
                _ => p + 4 + 17 + r.below(e - p - 4 - 17),
            };
            d[at] = match r.below(3) {
                0 => d[at].wrapping_add(1),
                1 => d[at].wrapping_sub(1),
                _ => r.byte(),
            };
            "Huffman table altered"
        }
        9 => {
            let Some((p, _, e)) = pick_seg(r, &[0xDB]) else {
                return "no DQT";
            };
            if e <= p + 5 {
                return "short DQT";
            }
            let at = if r.chance(0.3) {
                p + 4
            } else {
                p + 5 + r.below(e - p - 5)
            };
            d[at] = [0, 1, 255, 0x10, 0x01, r.byte()][r.below(6)];
            "quantisation table altered"
        }
        10 => {
            // A segment's length.
            let Some((p, _, _)) = pick_seg(
                r,
                &[0xC4, 0xDB, 0xDD, 0xC0, 0xC1, 0xC2, 0xDA, 0xE0, 0xE1, 0xFE],
            ) else {
                return "no segment";
            };
            if p + 4 > d.len() {
                return "short";
            }
            let old = u16::from_be_bytes([d[p + 2], d[p + 3]]) as u64;
            let v = r.interesting(old, 16) as u16;
            d[p + 2..p + 4].copy_from_slice(&v.to_be_bytes());
            "segment length"
        }
        11 => {
            // Dimensions.
            let Some((p, _)) = sof(d) else {
                return "no frame header";
            };
            if p + 9 > d.len() {
                return "short";
            }
            let at = p + 5 + 2 * r.below(2);
            let old = u16::from_be_bytes([d[at], d[at + 1]]) as u64;
            // Mostly near the old size; sometimes huge (a small file that claims 100 MP).
            let v = if r.chance(0.8) {
                (old as i64 + r.below(33) as i64 - 16).clamp(0, 4096) as u64
            } else {
                r.interesting(old, 16)
            };
            d[at..at + 2].copy_from_slice(&(v as u16).to_be_bytes());
            "dimensions"
        }
        12 => {
            // Sampling factors, component count, ids, table numbers, precision.
            let Some((p, _)) = sof(d) else {
                return "no frame header";
            };
            let n = d.get(p + 9).copied().unwrap_or(0) as usize;
            let at = match r.below(4) {
                0 => p + 4,
                1 => p + 9,
                _ => p + 10 + r.below(3 * n.clamp(1, 4)),
            };
            if at >= d.len() {
                return "short";
            }
            d[at] = if at == p + 4 {
                [8, 12, 16, 0, r.byte()][r.below(5)]
            } else if r.chance(0.5) {
                (r.below(5) as u8) << 4 | r.below(5) as u8
            } else {
                r.byte()
            };
            "frame header fields"
        }
        13 => {
            // The scan header: component count, selectors, tables, spectral selection.
            let Some((p, _, e)) = pick_seg(r, &[0xDA]) else {
                return "no scan";
            };
            if e <= p + 4 {
                return "short";
            }
            let at = p + 4 + r.below(e - p - 4);
            d[at] = if r.chance(0.5) {
                d[at] ^ (1 << r.below(8))
            } else {
                r.byte()
            };
            "scan header"
        }
        14 => {
            // The restart interval: changed, added or dropped.
            match pick_seg(r, &[0xDD]) {
                Some((p, _, _)) if p + 6 <= d.len() => {
                    let old = u16::from_be_bytes([d[p + 4], d[p + 5]]) as u64;
                    let v = r.interesting(old, 16) as u16;
                    d[p + 4..p + 6].copy_from_slice(&v.to_be_bytes());
                    "restart interval changed"
                }
                _ => {
                    let Some(&(p, _, _)) = segs.iter().find(|s| s.1 == 0xDA) else {
                        return "no scan";
                    };
                    let v = [1u16, 2, 3, 7, 1000][r.below(5)];
                    let mut seg = vec![0xFF, 0xDD, 0, 4];
                    seg.extend_from_slice(&v.to_be_bytes());
                    d.splice(p..p, seg);
                    "restart interval added"
                }
            }
        }
        15 => {
            let Some((p, _)) = sof(d) else {
                return "no frame header";
            };
            d[p + 1] = [0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC9, 0xCB, 0xCF][r.below(8)];
            "frame type"
        }
        16 => {
            // A segment copied elsewhere (a second frame header, tables redefined, ...).
            if segs.len() < 2 {
                return "no segment";
            }
            let (p, _, e) = segs[r.below(segs.len())];
            let copy = d[p..e].to_vec();
            let (to, _, _) = segs[r.below(segs.len())];
            d.splice(to..to, copy);
            "segment copied"
        }
        17 => {
            // Bytes of another seed spliced in.
            if other.len() < 8 {
                return "no other";
            }
            let a = r.below(other.len());
            let n = 1 + r.below(64.min(other.len() - a));
            let at = r.below(d.len());
            let end = (at + n).min(d.len());
            d.splice(at..end, other[a..a + n].iter().copied());
            "splice"
        }
        18 => {
            let at = r.below(d.len());
            if r.chance(0.5) {
                let n = 1 + r.below(16);
                let ins: Vec<u8> = (0..n).map(|_| r.byte()).collect();
                d.splice(at..at, ins);
                "bytes inserted"
            } else {
                let end = (at + 1 + r.below(16)).min(d.len());
                d.drain(at..end);
                "bytes removed"
            }
        }
        _ => {
            // The end of image removed, or data after it.
            if r.chance(0.5) && d.ends_with(&[0xFF, 0xD9]) {
                d.truncate(d.len() - 2);
                "end of image removed"
            } else {
                let n = r.below(64);
                d.extend((0..n).map(|_| r.byte()));
                "data after the end"
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// The JPEG checks.

/// What went wrong with an input.
#[derive(Clone, Debug)]
struct Finding {
    kind: &'static str,
    detail: String,
}

impl Finding {
    fn new(kind: &'static str, detail: impl Into<String>) -> Self {
        Finding {
            kind,
            detail: detail.into(),
        }
    }
}

#[derive(Default)]
struct Stats {
    inputs: AtomicUsize,
    ours_decoded: AtomicUsize,
    ours_corrupt: AtomicUsize,
    ours_unsupported: AtomicUsize,
    compared: AtomicUsize,
    frames_ok: AtomicUsize,
    frames_with_errors: AtomicUsize,
    frames_refused: AtomicUsize,
    third_party_panics: AtomicUsize,
    slowest_ms: AtomicU64,
    /// The slowest input's label and time.
    slowest: Mutex<(u64, String)>,
    most_memory: AtomicUsize,
}

impl Stats {
    fn add(c: &AtomicUsize) {
        c.fetch_add(1, Ordering::Relaxed);
    }
}

/// zune-jpeg as `decode_frame` runs it: its input colour space and declared size, or why
/// its headers are refused; and then its pixels in `out`.
fn zune_headers(data: &[u8]) -> Result<(usize, usize, Option<ColorSpace>), String> {
    quietly(|| {
        let opts = DecoderOptions::default()
            .set_max_width(65_535)
            .set_max_height(65_535)
            .set_strict_mode(true);
        let mut dec = zune_jpeg::JpegDecoder::new_with_options(data, opts);
        dec.decode_headers().map_err(|e| format!("{e:?}"))?;
        let (w, h) = dec.dimensions().ok_or("no dimensions")?;
        Ok((w, h, dec.get_input_colorspace()))
    })
    .unwrap_or_else(|_| Err("zune-jpeg panicked".into()))
}

fn zune_pixels(data: &[u8], out: ColorSpace) -> Result<Vec<u8>, String> {
    quietly(|| {
        let opts = DecoderOptions::default()
            .set_max_width(65_535)
            .set_max_height(65_535)
            .set_strict_mode(true)
            .jpeg_set_out_colorspace(out);
        let mut dec = zune_jpeg::JpegDecoder::new_with_options(data, opts);
        dec.decode().map_err(|e| format!("{e:?}"))
    })
    .unwrap_or_else(|_| Err("zune-jpeg panicked".into()))
}

/// Our decoder against zune-jpeg on `data` (`whole`: the frame header's height is the
/// file's own), and the frame decode's path; `variant` picks that path's arguments.
fn check_jpeg(data: &[u8], whole: bool, variant: u64, stats: &Stats) -> Result<(), Finding> {
    let declared = declared_size(data).map_or(0, |(w, h)| w * h);
    let t0 = Instant::now();
    let headers = zune_headers(data);
    let mut verdicts = Vec::new();
    for colour in [false, true] {
        let (o, mem) = measured(|| quietly(|| ours(data, colour, whole)));
        let Ok(o) = o else {
            return Err(Finding::new(
                "panic in our decoder",
                format!("colour {colour}"),
            ));
        };
        if mem > 16 * 1024 * 1024 + 1100 * data.len() {
            return Err(Finding::new(
                "memory",
                format!(
                    "our decoder held {mem} bytes for a {}-byte file",
                    data.len()
                ),
            ));
        }
        let o = match o {
            Ok(o) => o,
            Err((corrupt, why)) => {
                verdicts.push(corrupt.then_some(why));
                Stats::add(if corrupt {
                    &stats.ours_corrupt
                } else {
                    &stats.ours_unsupported
                });
                continue;
            }
        };
        Stats::add(&stats.ours_decoded);
        verdicts.push(None);
        // zune-jpeg must see the same picture.
        let (zw, zh, input) = headers
            .clone()
            .map_err(|e| Finding::new("ours decodes, zune-jpeg refuses", e))?;
        // decode_frame hands ours only grey and YCbCr files (the colour for YCbCr only).
        if !matches!(input, Some(ColorSpace::Luma | ColorSpace::YCbCr)) {
            continue;
        }
        if (o.width, o.height) != (zw, zh) {
            return Err(Finding::new(
                "size differs",
                format!("ours {}x{}, zune-jpeg {zw}x{zh}", o.width, o.height),
            ));
        }
        if zw * zh > MAX_PIXELS {
            return Err(Finding::new("ours decodes past the pixel limit", ""));
        }
        let want = |space: ColorSpace| {
            zune_pixels(data, space).map_err(|e| Finding::new("ours decodes, zune-jpeg refuses", e))
        };
        let differ = |a: &[u8], b: &[u8], what: &str| {
            let at = a.iter().zip(b).position(|(x, y)| x != y);
            Finding::new(
                "pixels differ",
                format!(
                    "{what}: lengths {} and {}, first difference at {at:?}",
                    a.len(),
                    b.len()
                ),
            )
        };
        // A colour file's Y from zune-jpeg's YCbCr output: its luma output of a file with
        // the chroma halved down only decodes twice the MCU rows there are (its padding),
        // which in strict mode fails on data a file has past its last MCU.
        let zune_y = || -> Result<Vec<u8>, Finding> {
            if input == Some(ColorSpace::Luma) {
                want(ColorSpace::Luma)
            } else {
                Ok(want(ColorSpace::YCbCr)?.into_iter().step_by(3).collect())
            }
        };
        if o.channels == 1 {
            let z = zune_y()?;
            if z != o.pixels {
                return Err(differ(&o.pixels, &z, "luma"));
            }
        } else {
            let z = want(ColorSpace::RGB)?;
            if z != o.pixels {
                return Err(differ(&o.pixels, &z, "RGB"));
            }
            let zl = zune_y()?;
            if o.luma.as_deref() != Some(&zl[..]) {
                return Err(differ(o.luma.as_deref().unwrap_or(&[]), &zl, "Y of RGB"));
            }
        }
        Stats::add(&stats.compared);
    }
    // The frame decode's path: no panic; an error names the file.
    let want_rgb = variant & 1 == 1;
    let keep_codes = variant & 2 == 2;
    let rows = if variant & 12 == 4 {
        8 + (variant >> 8) as usize % 40
    } else {
        usize::MAX
    };
    let request = LoadRequest {
        rgb: want_rgb,
        codes: keep_codes,
        rows: (rows != usize::MAX).then_some(rows),
    };
    let (r, mem) = measured(|| quietly(|| jpeg_frame(data.to_vec(), request)));
    // A JPEG holds at most 512 pixels a byte (a bit a block; decode.rs refuses a file that
    // declares more), so memory stays in proportion to the file: its RGB (3 bytes a pixel)
    // and the decoder's copies.
    let limit = 128 * 1024 * 1024 + 4000 * data.len();
    if mem > limit {
        return Err(Finding::new(
            "memory",
            format!(
                "the frame decode held {mem} bytes for a {}-byte file declaring {declared} pixels",
                data.len()
            ),
        ));
    }
    match r {
        Err(()) => return Err(Finding::new("panic in the frame decode", "")),
        Ok(Ok(DecodedFrame {
            frame,
            height: full_h,
            corrupt,
        })) => {
            let (fw, fh) = frame.size();
            if fw * fh == 0 || fh > full_h {
                return Err(Finding::new(
                    "frame size",
                    format!("{fw}x{fh}, full height {full_h}"),
                ));
            }
            // Damage our decoder found (in the decode that decode_frame hands it, whole) is
            // reported.
            let colour = match &headers {
                Ok((_, _, Some(ColorSpace::YCbCr))) => Some(want_rgb),
                Ok((_, _, Some(ColorSpace::Luma))) => Some(false),
                _ => None,
            };
            let same = colour.and_then(|c| verdicts.get(c as usize).copied().flatten());
            if whole && rows == usize::MAX && same.is_some() && corrupt.is_none() {
                return Err(Finding::new(
                    "damage not reported",
                    format!("ours: {same:?}"),
                ));
            }
            Stats::add(if corrupt.is_some() {
                &stats.frames_with_errors
            } else {
                &stats.frames_ok
            });
        }
        Ok(Err(e)) => {
            let msg = e.to_string();
            if !msg.contains("fuzz.jpg") {
                return Err(Finding::new("error without the file's name", msg));
            }
            if msg.contains("decoder failed on malformed data") {
                Stats::add(&stats.third_party_panics);
            }
            Stats::add(&stats.frames_refused);
        }
    }
    let ms = t0.elapsed().as_millis() as u64;
    stats.slowest_ms.fetch_max(ms, Ordering::Relaxed);
    if ms > 10_000 {
        return Err(Finding::new("slow", format!("{ms} ms")));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// PNG, TIFF and EXIF.

/// A TIFF built by hand: little- or big-endian, IFD0 (an 8-bit RGB or grey strip image,
/// Make, Model, a link to an EXIF IFD and to a next IFD), the EXIF IFD (FNumber,
/// ExposureTime, ISO, FocalLength, SubjectDistance, DateTimeOriginal, a Canon maker note
/// with a ShotInfo array), and IFD1.
fn hand_tiff(le: bool, w: u32, h: u32, channels: u16, with_pixels: bool) -> Vec<u8> {
    struct B {
        le: bool,
        v: Vec<u8>,
    }
    impl B {
        fn u16(&mut self, x: u16) {
            let b = if self.le {
                x.to_le_bytes()
            } else {
                x.to_be_bytes()
            };
            self.v.extend_from_slice(&b);
        }
        fn u32(&mut self, x: u32) {
            let b = if self.le {
                x.to_le_bytes()
            } else {
                x.to_be_bytes()
            };
            self.v.extend_from_slice(&b);
        }
        fn at_u32(&mut self, at: usize, x: u32) {
            let b = if self.le {
                x.to_le_bytes()
            } else {
                x.to_be_bytes()
            };
            self.v[at..at + 4].copy_from_slice(&b);
        }
    }
    // Entries: (tag, type, count, value or offset placeholder).
    enum V {
        Inline(u32),
        Data(Vec<u8>),
    }
    let mut b = B {
        le,
        v: if le {
            b"II\x2a\0".to_vec()
        } else {
            b"MM\0\x2a".to_vec()
        },
    };
    b.u32(8);
    let be_or_le16 = |x: u16| if le { x.to_le_bytes() } else { x.to_be_bytes() };
    let be_or_le32 = |x: u32| if le { x.to_le_bytes() } else { x.to_be_bytes() };
    let rational = |n: u32, d: u32| {
        let mut v = be_or_le32(n).to_vec();
        v.extend_from_slice(&be_or_le32(d));
        v
    };
    let pixels: Vec<u8> = picture(w as usize, h as usize, 3)
        .chunks_exact(3)
        .flat_map(|p| p[..channels as usize].to_vec())
        .collect();
    // Writes an IFD at the end with `entries`; returns the offset of its next-IFD link.
    let write_ifd = |b: &mut B, entries: Vec<(u16, u16, u32, V)>| -> (usize, Vec<usize>) {
        let start = b.v.len();
        b.u16(entries.len() as u16);
        let mut pending = Vec::new();
        let mut value_at = Vec::new();
        for (tag, typ, count, v) in entries {
            b.u16(tag);
            b.u16(typ);
            b.u32(count);
            value_at.push(b.v.len());
            match v {
                V::Inline(x) => {
                    if typ == 3 && count == 1 {
                        let s = be_or_le16(x as u16);
                        b.v.extend_from_slice(&s);
                        b.v.extend_from_slice(&[0, 0]);
                    } else {
                        b.u32(x);
                    }
                }
                V::Data(d) => {
                    pending.push((b.v.len(), d));
                    b.u32(0);
                }
            }
        }
        let next = b.v.len();
        b.u32(0);
        for (at, d) in pending {
            let off = b.v.len() as u32;
            b.at_u32(at, off);
            b.v.extend_from_slice(&d);
            if b.v.len() % 2 == 1 {
                b.v.push(0);
            }
        }
        let _ = start;
        (next, value_at)
    };
    // Canon maker note: one entry, ShotInfo (tag 4, SHORT × 34), entries 19/20 the focus
    // distance in cm; the value offset relative to the TIFF header (patched below).
    let mut ifd0 = vec![
        (256u16, 4u16, 1u32, V::Inline(w)),
        (257, 4, 1, V::Inline(h)),
        (
            258,
            3,
            channels as u32,
            if channels == 1 {
                V::Inline(8)
            } else {
                V::Data([8u16; 3].iter().flat_map(|&x| be_or_le16(x)).collect())
            },
        ),
        (259, 3, 1, V::Inline(1)),
        (262, 3, 1, V::Inline(if channels == 1 { 1 } else { 2 })),
        (271, 2, 6, V::Data(b"Canon\0".to_vec())),
        (272, 2, 8, V::Data(b"EOS 600D".to_vec())),
        (273, 4, 1, V::Inline(0)),
        (277, 3, 1, V::Inline(channels as u32)),
        (278, 4, 1, V::Inline(h)),
        (279, 4, 1, V::Inline(pixels.len() as u32)),
        (0x8769, 4, 1, V::Inline(0)),
    ];
    if !with_pixels {
        ifd0.retain(|e| !matches!(e.0, 256..=279));
    }
    let (next0, at0) = write_ifd(&mut b, ifd0);
    // Where the strip offset and the EXIF IFD link are, to patch.
    let strip_at = with_pixels.then(|| at0[7]);
    let exif_link_at = *at0.last().unwrap();
    let exif_ifd = b.v.len() as u32;
    b.at_u32(exif_link_at, exif_ifd);
    let mut shot = [0u16; 34];
    shot[0] = 68;
    shot[19] = 123;
    shot[20] = 119;
    let shot_bytes: Vec<u8> = shot.iter().flat_map(|&x| be_or_le16(x)).collect();
    // The maker note's bytes: an IFD of one entry whose value offset is fixed up once the
    // note's place is known (the note is the EXIF IFD's last data).
    let mut note = Vec::new();
    note.extend_from_slice(&be_or_le16(1));
    note.extend_from_slice(&be_or_le16(4));
    note.extend_from_slice(&be_or_le16(3));
    note.extend_from_slice(&be_or_le32(34));
    note.extend_from_slice(&be_or_le32(0));
    note.extend_from_slice(&be_or_le32(0));
    note.extend_from_slice(&shot_bytes);
    let note_len = note.len() as u32;
    let exif_entries = vec![
        (0x829A, 5, 1, V::Data(rational(1, 60))),
        (0x829D, 5, 1, V::Data(rational(56, 10))),
        (0x8827, 3, 1, V::Inline(400)),
        (0x9003, 2, 20, V::Data(b"2024:01:02 03:04:05\0".to_vec())),
        (0x9206, 5, 1, V::Data(rational(150, 100))),
        (0x920A, 5, 1, V::Data(rational(50, 1))),
        (0x927C, 7, note_len, V::Data(note)),
    ];
    let (_next_exif, _) = write_ifd(&mut b, exif_entries);
    // The maker note is the last data written: its ShotInfo's offset.
    let note_at = b.v.len() - note_len as usize - (note_len as usize % 2);
    let shot_off = (note_at + 18) as u32;
    b.at_u32(note_at + 10, shot_off);
    // IFD1 (a thumbnail's directory, here only an orientation), linked from IFD0.
    let ifd1 = b.v.len() as u32;
    b.at_u32(next0, ifd1);
    write_ifd(&mut b, vec![(274, 3, 1, V::Inline(1))]);
    if let Some(at) = strip_at {
        let off = b.v.len() as u32;
        b.at_u32(at, off);
        b.v.extend_from_slice(&pixels);
    }
    b.v
}

/// The IFD structure of TIFF-structured bytes: whether little-endian, the offsets of every
/// IFD found, of every entry, and of every next-IFD link (`links[k]` ends `ifds[k]`).
struct IfdLayout {
    le: bool,
    ifds: Vec<usize>,
    entries: Vec<usize>,
    links: Vec<usize>,
}

fn ifd_layout(t: &[u8]) -> Option<IfdLayout> {
    let le = match t.get(..2)? {
        b"II" => true,
        b"MM" => false,
        _ => return None,
    };
    let u16_at = |i: usize| {
        t.get(i..i + 2).map(|b| {
            if le {
                u16::from_le_bytes([b[0], b[1]])
            } else {
                u16::from_be_bytes([b[0], b[1]])
            }
        })
    };
    let u32_at = |i: usize| {
        t.get(i..i + 4).map(|b| {
            let a = [b[0], b[1], b[2], b[3]];
            if le {
                u32::from_le_bytes(a)
            } else {
                u32::from_be_bytes(a)
            }
        })
    };
    let mut todo = vec![u32_at(4)? as usize];
    let (mut ifds, mut entries, mut links) = (Vec::new(), Vec::new(), Vec::new());
    while let Some(at) = todo.pop() {
        if at == 0 || ifds.contains(&at) || ifds.len() > 16 {
            continue;
        }
        let Some(n) = u16_at(at) else { continue };
        if n > 200 || at + 2 + 12 * n as usize + 4 > t.len() {
            continue;
        }
        ifds.push(at);
        for k in 0..n as usize {
            let e = at + 2 + 12 * k;
            entries.push(e);
            let tag = u16_at(e)?;
            if matches!(tag, 0x8769 | 0x8825 | 0xA005) {
                todo.push(u32_at(e + 8)? as usize);
            }
            if tag == 0x927C {
                // A maker note that is a bare IFD.
                todo.push(u32_at(e + 8)? as usize);
            }
        }
        let link = at + 2 + 12 * n as usize;
        links.push(link);
        todo.push(u32_at(link)? as usize);
    }
    Some(IfdLayout {
        le,
        ifds,
        entries,
        links,
    })
}

/// One structural mutation of TIFF-structured bytes `t` (a TIFF file or an EXIF block).
fn mutate_ifds(t: &mut Vec<u8>, r: &mut Rng) -> &'static str {
    let Some(IfdLayout {
        le,
        ifds,
        entries,
        links,
    }) = ifd_layout(t)
    else {
        return mutate_bytes(t, r);
    };
    let put16 = |t: &mut Vec<u8>, at: usize, v: u16| {
        if at + 2 <= t.len() {
            t[at..at + 2].copy_from_slice(&if le { v.to_le_bytes() } else { v.to_be_bytes() });
        }
    };
    let put32 = |t: &mut Vec<u8>, at: usize, v: u32| {
        if at + 4 <= t.len() {
            t[at..at + 4].copy_from_slice(&if le { v.to_le_bytes() } else { v.to_be_bytes() });
        }
    };
    let get32 = |t: &[u8], at: usize| -> u32 {
        t.get(at..at + 4).map_or(0, |b| {
            let a = [b[0], b[1], b[2], b[3]];
            if le {
                u32::from_le_bytes(a)
            } else {
                u32::from_be_bytes(a)
            }
        })
    };
    let pick = |r: &mut Rng, v: &[usize]| (!v.is_empty()).then(|| v[r.below(v.len())]);
    match r.below(9) {
        0 => {
            // A huge or odd count.
            let Some(e) = pick(r, &entries) else {
                return "no entry";
            };
            let old = get32(t, e + 4) as u64;
            let v = [
                u32::MAX,
                0x7FFF_FFFF,
                0x1_0000,
                0,
                r.interesting(old, 32) as u32,
            ][r.below(5)];
            put32(t, e + 4, v);
            "IFD entry count"
        }
        1 => {
            let Some(e) = pick(r, &entries) else {
                return "no entry";
            };
            put16(t, e + 2, r.below(20) as u16);
            "IFD entry type"
        }
        2 => {
            // A bad value offset: past the end, into the header, into an IFD, self.
            let Some(e) = pick(r, &entries) else {
                return "no entry";
            };
            let v = match r.below(5) {
                0 => t.len() as u32 + r.below(64) as u32,
                1 => u32::MAX - r.below(8) as u32,
                2 => r.below(8) as u32,
                3 => e as u32,
                _ => r.next() as u32,
            };
            put32(t, e + 8, v);
            "IFD value offset"
        }
        3 => {
            // A next-IFD link into a loop: to itself, to IFD0, to another IFD.
            if links.is_empty() {
                return "no link";
            }
            // links[k] ends ifds[k].
            let k = r.below(links.len());
            let to = match r.below(3) {
                0 => ifds[k] as u32,
                1 => get32(t, 4),
                _ => pick(r, &ifds).unwrap_or(8) as u32,
            };
            put32(t, links[k], to);
            "IFD loop"
        }
        4 => {
            // A sub-IFD link (EXIF, maker note) to an IFD already seen: a loop.
            let Some(e) = pick(r, &entries) else {
                return "no entry";
            };
            let to = pick(r, &ifds).unwrap_or(8) as u32;
            put32(t, e + 8, to);
            "sub-IFD loop"
        }
        5 => {
            // An IFD's entry count.
            let Some(i) = pick(r, &ifds) else {
                return "no IFD";
            };
            put16(t, i, [0u16, 1, 0xFFFF, 0x1000, r.byte() as u16][r.below(5)]);
            "IFD size"
        }
        6 => {
            // The first IFD's offset.
            let v = [0u32, 1, 7, u32::MAX, t.len() as u32, r.next() as u32][r.below(6)];
            put32(t, 4, v);
            "first IFD offset"
        }
        7 => {
            // The byte order flipped (every value then read the other way).
            if t.len() >= 4 {
                let flip: &[u8; 4] = if le { b"MM\0\x2a" } else { b"II\x2a\0" };
                t[..4].copy_from_slice(flip);
            }
            "byte order"
        }
        _ => {
            // An entry's tag changed (a known tag with a value of the wrong kind).
            let Some(e) = pick(r, &entries) else {
                return "no entry";
            };
            let tags = [
                256u16, 257, 258, 273, 279, 0x8769, 0x927C, 0x829D, 0x9206, 271, 0x0004, 274,
            ];
            put16(t, e, tags[r.below(tags.len())]);
            "IFD entry tag"
        }
    }
}

/// Byte-level mutations of any file.
/// One to eight single-bit flips at random places of the (non-empty) bytes.
fn flip_bits(d: &mut [u8], r: &mut Rng) -> &'static str {
    for _ in 0..1 + r.below(8) {
        let i = r.below(d.len());
        d[i] ^= 1 << r.below(8);
    }
    "bit flips"
}

/// One to four bytes overwritten with 0, 0xFF, 0x7F, 0x80 or a random byte.
fn overwrite_bytes(d: &mut [u8], r: &mut Rng) -> &'static str {
    for _ in 0..1 + r.below(4) {
        let i = r.below(d.len());
        d[i] = [0x00, 0xFF, 0x7F, 0x80, r.byte()][r.below(5)];
    }
    "byte overwrites"
}

fn mutate_bytes(d: &mut Vec<u8>, r: &mut Rng) -> &'static str {
    if d.is_empty() {
        d.push(r.byte());
        return "grown";
    }
    match r.below(4) {
        0 => flip_bits(d, r),
        1 => overwrite_bytes(d, r),
        2 => {
            let cut = r.below(d.len());
            d.truncate(cut);
            "truncated"
        }
        _ => {
            let at = r.below(d.len());
            let n = 1 + r.below(16);
            if r.chance(0.5) {
                let ins: Vec<u8> = (0..n).map(|_| r.byte()).collect();
                d.splice(at..at, ins);
                "bytes inserted"
            } else {
                let end = (at + n).min(d.len());
                d.drain(at..end);
                "bytes removed"
            }
        }
    }
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 == 1 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// PNG chunks: (offset of the length field, length, type).
fn png_chunks(d: &[u8]) -> Vec<(usize, usize, [u8; 4])> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 12 <= d.len() && out.len() < 1000 {
        let len = u32::from_be_bytes([d[pos], d[pos + 1], d[pos + 2], d[pos + 3]]) as usize;
        let ty = [d[pos + 4], d[pos + 5], d[pos + 6], d[pos + 7]];
        if pos + 12 + len > d.len() {
            break;
        }
        out.push((pos, len, ty));
        pos += 12 + len;
    }
    out
}

fn fix_png_crc(d: &mut [u8], at: usize, len: usize) {
    if at + 12 + len <= d.len() {
        let c = crc32(&d[at + 4..at + 8 + len]);
        d[at + 8 + len..at + 12 + len].copy_from_slice(&c.to_be_bytes());
    }
}

/// One mutation of a PNG: its header's fields, a chunk's length, an eXIf block's IFDs, the
/// image data (with the CRCs fixed, so that the decoder reads past them), or its bytes.
fn mutate_png(d: &mut Vec<u8>, r: &mut Rng) -> &'static str {
    let chunks = png_chunks(d);
    if chunks.is_empty() || r.chance(0.3) {
        return mutate_bytes(d, r);
    }
    let (at, len, ty) = chunks[r.below(chunks.len())];
    match (&ty, r.below(4)) {
        (b"IHDR", _) if len >= 13 => {
            let f = at + 8 + r.below(13);
            d[f] = if f < at + 16 {
                [0, 0xFF, 0x7F, 1, r.byte()][r.below(5)]
            } else {
                [0u8, 1, 2, 3, 4, 6, 8, 16, r.byte()][r.below(9)]
            };
            fix_png_crc(d, at, len);
            "PNG header field"
        }
        (b"eXIf", _) => {
            let mut t = d[at + 8..at + 8 + len].to_vec();
            let what = mutate_ifds(&mut t, r);
            let mut chunk = (t.len() as u32).to_be_bytes().to_vec();
            chunk.extend_from_slice(b"eXIf");
            chunk.extend_from_slice(&t);
            chunk.extend_from_slice(&crc32(&chunk[4..]).to_be_bytes());
            d.splice(at..at + 12 + len, chunk);
            what
        }
        (_, 0) => {
            let v = [
                0u32,
                1,
                0x7FFF_FFFF,
                u32::MAX,
                len as u32 + 1,
                r.next() as u32,
            ][r.below(6)];
            d[at..at + 4].copy_from_slice(&v.to_be_bytes());
            "PNG chunk length"
        }
        (_, 1) if len > 0 => {
            for _ in 0..1 + r.below(4) {
                let i = at + 8 + r.below(len);
                d[i] = r.byte();
            }
            fix_png_crc(d, at, len);
            "PNG chunk data (CRC fixed)"
        }
        (_, 2) => {
            d.drain(at..at + 12 + len);
            "PNG chunk removed"
        }
        _ => {
            let copy = d[at..at + 12 + len].to_vec();
            let to = chunks[r.below(chunks.len())].0;
            d.splice(to..to, copy);
            "PNG chunk copied"
        }
    }
}

/// The TIFF block of a JPEG's first EXIF APP1: (offset of the block, its length).
fn exif_block(d: &[u8]) -> Option<(usize, usize)> {
    segments(d).into_iter().find_map(|(p, m, e)| {
        (m == 0xE1 && d.get(p + 4..p + 10) == Some(b"Exif\0\0")).then_some((p + 10, e - p - 10))
    })
}

/// A small JPEG carrying `tiff` as its EXIF.
fn jpeg_with_exif(tiff: &[u8]) -> Vec<u8> {
    let rgb = picture(16, 16, 1);
    let mut out = Vec::new();
    let mut enc = jpeg_encoder::Encoder::new(&mut out, 80);
    let mut app = b"Exif\0\0".to_vec();
    app.extend_from_slice(tiff);
    enc.add_app_segment(1, &app).unwrap();
    enc.encode(&rgb, 16, 16, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    out
}

/// One mutation of a JPEG's EXIF block, in place (the APP1 length kept right).
fn mutate_jpeg_exif(d: &mut Vec<u8>, r: &mut Rng) -> &'static str {
    let Some((at, len)) = exif_block(d) else {
        return mutate_bytes(d, r);
    };
    let mut t = d[at..at + len].to_vec();
    let what = if r.chance(0.7) {
        mutate_ifds(&mut t, r)
    } else {
        mutate_bytes(&mut t, r)
    };
    if t.len() + 8 > 0xFFFF {
        t.truncate(0xFFFF - 8);
    }
    d.splice(at..at + len, t.iter().copied());
    let seg_len = (t.len() + 8) as u16;
    d[at - 8..at - 6].copy_from_slice(&seg_len.to_be_bytes());
    what
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum FileKind {
    Png,
    Tiff,
    JpegExif,
}

struct FileSeed {
    name: String,
    kind: FileKind,
    data: Vec<u8>,
}

fn file_seeds() -> Vec<FileSeed> {
    use dualbracket_core::{Plane, RgbImage};
    let dir = tempfile::tempdir().unwrap();
    let mut seeds = Vec::new();
    let mut add = |name: &str, kind, data: Vec<u8>| {
        seeds.push(FileSeed {
            name: name.into(),
            kind,
            data,
        })
    };
    let img = RgbImage::from_vec(13, 9, picture(13, 9, 2));
    let p = dir.path().join("a.png");
    dualbracket_io::write::write_png_rgb8(&p, &img).unwrap();
    add("png-rgb8", FileKind::Png, std::fs::read(&p).unwrap());
    let grey: Vec<u8> = img.data.iter().step_by(3).copied().collect();
    dualbracket_io::write::write_png_gray8(&p, 13, 9, &grey).unwrap();
    add("png-grey8", FileKind::Png, std::fs::read(&p).unwrap());
    let g16: Vec<u16> = grey.iter().map(|&g| g as u16 * 257 + 3).collect();
    dualbracket_io::write::write_png_gray16(&p, 13, 9, &g16).unwrap();
    add("png-grey16", FileKind::Png, std::fs::read(&p).unwrap());
    // The png encoder's other layouts: RGBA, palette, interlaced, grey + alpha, 16-bit RGB,
    // and an eXIf chunk.
    let png_with = |ct, depth, data: &[u8], palette: Option<Vec<u8>>, exif: Option<&[u8]>| {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, 13, 9);
            enc.set_color(ct);
            enc.set_depth(depth);
            if let Some(p) = palette {
                enc.set_palette(p);
            }
            let mut w = enc.write_header().unwrap();
            if let Some(e) = exif {
                w.write_chunk(png::chunk::ChunkType(*b"eXIf"), e).unwrap();
            }
            w.write_image_data(data).unwrap();
        }
        out
    };
    let rgba: Vec<u8> = img
        .data
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 200])
        .collect();
    let exif = hand_tiff(true, 0, 0, 3, false);
    add(
        "png-rgba-exif",
        FileKind::Png,
        png_with(
            png::ColorType::Rgba,
            png::BitDepth::Eight,
            &rgba,
            None,
            Some(&exif),
        ),
    );
    let idx: Vec<u8> = grey.iter().map(|&g| g % 4).collect();
    add(
        "png-palette",
        FileKind::Png,
        png_with(
            png::ColorType::Indexed,
            png::BitDepth::Eight,
            &idx,
            Some(vec![0, 0, 0, 80, 80, 80, 160, 160, 160, 255, 255, 255]),
            None,
        ),
    );
    let ga: Vec<u8> = grey.iter().flat_map(|&g| [g, 255]).collect();
    add(
        "png-grey-alpha",
        FileKind::Png,
        png_with(
            png::ColorType::GrayscaleAlpha,
            png::BitDepth::Eight,
            &ga,
            None,
            None,
        ),
    );
    let rgb16: Vec<u8> = img.data.iter().flat_map(|&v| [v, v ^ 0x55]).collect();
    add(
        "png-rgb16",
        FileKind::Png,
        png_with(
            png::ColorType::Rgb,
            png::BitDepth::Sixteen,
            &rgb16,
            None,
            None,
        ),
    );
    // TIFF: the crate's float writer, the tiff encoder's 8/16-bit layouts, hand-made ones
    // with EXIF and a Canon maker note.
    let t = dir.path().join("a.tif");
    let plane = Plane::from_vec(11, 7, (0..77).map(|i| i as f32 / 77.0).collect());
    dualbracket_io::write::write_tiff_f32(&t, &plane).unwrap();
    add("tiff-f32", FileKind::Tiff, std::fs::read(&t).unwrap());
    type Encoder<'a> = tiff::encoder::TiffEncoder<&'a mut std::io::Cursor<Vec<u8>>>;
    let tiff_with = |f: &dyn Fn(&mut Encoder)| {
        let mut c = std::io::Cursor::new(Vec::new());
        {
            let mut enc = tiff::encoder::TiffEncoder::new(&mut c).unwrap();
            f(&mut enc);
        }
        c.into_inner()
    };
    let img2 = img.data.clone();
    add(
        "tiff-rgb8",
        FileKind::Tiff,
        tiff_with(&|e| {
            e.write_image::<tiff::encoder::colortype::RGB8>(13, 9, &img2)
                .unwrap()
        }),
    );
    let g16b = g16.clone();
    add(
        "tiff-grey16",
        FileKind::Tiff,
        tiff_with(&|e| {
            e.write_image::<tiff::encoder::colortype::Gray16>(13, 9, &g16b)
                .unwrap()
        }),
    );
    add(
        "tiff-hand-le-rgb",
        FileKind::Tiff,
        hand_tiff(true, 9, 6, 3, true),
    );
    add(
        "tiff-hand-be-grey",
        FileKind::Tiff,
        hand_tiff(false, 9, 6, 1, true),
    );
    // JPEG EXIF: the hand-made Canon block, and the real files' blocks.
    add(
        "jpeg-exif-canon-le",
        FileKind::JpegExif,
        jpeg_with_exif(&hand_tiff(true, 0, 0, 3, false)),
    );
    add(
        "jpeg-exif-canon-be",
        FileKind::JpegExif,
        jpeg_with_exif(&hand_tiff(false, 0, 0, 3, false)),
    );
    for f in [
        "focus-stack-pcb/pcb_000.JPG",
        "pixel5-metric/image_1_0.35.jpg",
    ] {
        if let Ok(d) = std::fs::read(shared_data().join(f)) {
            if let Some((at, len)) = exif_block(&d) {
                add(
                    &format!("jpeg-exif-{}", f.split('/').next().unwrap()),
                    FileKind::JpegExif,
                    jpeg_with_exif(&d[at..at + len]),
                );
            }
        }
    }
    seeds
}

/// Runs the file checks on `data` as a file of `kind` in `dir` (emptied first).
fn check_file(dir: &Path, kind: FileKind, data: &[u8], stats: &Stats) -> Result<(), Finding> {
    let name = match kind {
        FileKind::Png => "frame_1.png",
        FileKind::Tiff => "frame_1.tif",
        FileKind::JpegExif => "frame_1.jpg",
    };
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let _ = std::fs::remove_file(e.path());
    }
    let path = dir.join(name);
    std::fs::write(&path, data).unwrap();
    let t0 = Instant::now();
    let names_file = |e: &dualbracket_io::IoError| -> Result<(), Finding> {
        let msg = e.to_string();
        if !msg.contains(name) {
            return Err(Finding::new("error without the file's name", msg));
        }
        if msg.contains("decoder failed on malformed data") {
            Stats::add(&stats.third_party_panics);
        }
        Ok(())
    };
    let (r, mem) = measured(|| {
        quietly(|| -> Result<(), Finding> {
            let dims = dualbracket_io::read_dimensions(&path);
            if let Err(e) = &dims {
                names_file(e)?;
            }
            for want_rgb in [false, true] {
                match dualbracket_io::decode_frame(&path, LoadRequest::new(want_rgb)) {
                    Ok(c) => {
                        Stats::add(&stats.frames_ok);
                        let size = c.frame.size();
                        if let Ok(d) = &dims {
                            if *d != size {
                                return Err(Finding::new(
                                    "size differs",
                                    format!("header {d:?}, decoded {size:?}"),
                                ));
                            }
                        }
                    }
                    Err(e) => {
                        Stats::add(&stats.frames_refused);
                        names_file(&e)?
                    }
                }
            }
            let exif = dualbracket_io::read_exif(&path);
            if let Some(x) = &exif {
                let fine = |v: Option<f64>| v.is_none_or(|v| v > 0.0 && !v.is_nan());
                if !(fine(x.f_number)
                    && fine(x.exposure_time_s)
                    && fine(x.iso)
                    && fine(x.focal_length_mm)
                    && fine(x.subject_distance_m)
                    && fine(x.canon_focus_distance_upper_m)
                    && fine(x.canon_focus_distance_lower_m)
                    && fine(x.focus_distance_m()))
                {
                    return Err(Finding::new("EXIF value out of range", format!("{x:?}")));
                }
            }
            // The file's EXIF is its block's.
            if kind == FileKind::JpegExif {
                if let Some((at, len)) = exif_block(data) {
                    if segments(data).iter().filter(|s| s.1 == 0xE1).count() == 1 {
                        let raw = dualbracket_io::exif::read_exif_raw(data[at..at + len].to_vec());
                        if raw != exif {
                            return Err(Finding::new(
                                "EXIF differs between the file and its block",
                                format!("file {exif:?}, block {raw:?}"),
                            ));
                        }
                    }
                }
            }
            // Through Stack::open: the folder with a second, valid frame (fallback path: the
            // EXIF and sizes of both).
            let second = dir.join(name.replace('1', "2"));
            std::fs::copy(&path, &second).unwrap();
            if let Err(e) = dualbracket_io::Stack::open(dir) {
                let msg = e.to_string();
                if !msg.contains("frame_") && !msg.contains(&*dir.to_string_lossy()) {
                    return Err(Finding::new("stack error naming nothing", msg));
                }
            }
            Ok(())
        })
    });
    let r = r.map_err(|_| Finding::new("panic", "outside the guarded decoders"))?;
    r?;
    // At most 4096 pixel bytes a byte (decode.rs), and the frame's planes made of them.
    let limit = 128 * 1024 * 1024 + 20_000 * data.len();
    if mem > limit {
        return Err(Finding::new(
            "memory",
            format!("held {mem} bytes for a {}-byte file", data.len()),
        ));
    }
    let ms = t0.elapsed().as_millis() as u64;
    stats.slowest_ms.fetch_max(ms, Ordering::Relaxed);
    stats.most_memory.fetch_max(mem, Ordering::Relaxed);
    if ms > 10_000 {
        return Err(Finding::new("slow", format!("{ms} ms")));
    }
    Ok(())
}

/// Raw EXIF blocks (no file): the parser alone, fast.
fn check_raw_exif(t: &[u8]) -> Result<(), Finding> {
    let (r, mem) = measured(|| quietly(|| dualbracket_io::exif::read_exif_raw(t.to_vec())));
    r.map_err(|_| Finding::new("panic", "in the EXIF reader"))?;
    if mem > 16 * 1024 * 1024 + 64 * t.len() {
        return Err(Finding::new("memory", format!("{mem} bytes")));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Running: workers, a watchdog, findings.

/// What a worker is on: when it started (ms since the run's start), and its label.
struct Current {
    started_ms: AtomicU64,
    label: Mutex<String>,
}

struct Run {
    t0: Instant,
    deadline: Option<Instant>,
    stop: AtomicBool,
    findings: Mutex<Vec<(String, Finding, Vec<u8>)>>,
    stats: Stats,
}

impl Run {
    fn new(seconds: Option<f64>) -> Self {
        Run {
            t0: Instant::now(),
            deadline: seconds.map(|s| Instant::now() + Duration::from_secs_f64(s)),
            stop: AtomicBool::new(false),
            findings: Mutex::new(Vec::new()),
            stats: Stats::default(),
        }
    }

    fn out_of_time(&self) -> bool {
        self.stop.load(Ordering::Relaxed) || self.deadline.is_some_and(|d| Instant::now() > d)
    }

    fn record(&self, label: String, f: Finding, input: Vec<u8>, ext: &str) {
        let dir = findings_dir();
        let _ = std::fs::create_dir_all(&dir);
        let safe: String = format!("{}-{label}", f.kind)
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let path = dir.join(format!("{safe}.{ext}"));
        let _ = std::fs::write(&path, &input);
        eprintln!(
            "FINDING {label}: {}: {} ({} bytes, written to {})",
            f.kind,
            f.detail,
            input.len(),
            path.display()
        );
        let mut all = self.findings.lock().unwrap();
        all.push((label, f, input));
        if all.len() >= 50 {
            self.stop.store(true, Ordering::Relaxed);
        }
    }
}

/// Shrinks `input` while `fails` still says the same kind of finding: ranges removed, a
/// bounded number of tries.
fn shrink(input: Vec<u8>, kind: &str, fails: &dyn Fn(&[u8]) -> Option<Finding>) -> Vec<u8> {
    let mut best = input;
    let mut tries = 0;
    let mut chunk = best.len() / 2;
    while chunk >= 1 && tries < 3000 {
        let mut i = 0;
        while i + chunk <= best.len() && tries < 3000 {
            let mut cand = best.clone();
            cand.drain(i..i + chunk);
            tries += 1;
            if fails(&cand).is_some_and(|f| f.kind == kind) {
                best = cand;
            } else {
                i += chunk;
            }
        }
        chunk /= 2;
    }
    best
}

/// An input made: its label, bytes, file extension and what its check needs besides.
type Made = (String, Vec<u8>, &'static str, u64);

/// Checks an input: (its label, its bytes, what it needs besides, a scratch folder).
type Check<'a> = dyn Fn(&str, &[u8], u64, &Path) -> Option<Finding> + Sync + 'a;

/// Runs inputs `0..n` over the workers until the run's deadline: `make(index)` builds one,
/// `check(label, bytes, aux, scratch folder)` checks it (and its shrunk versions).
fn run_inputs(run: &Run, n: usize, make: &(dyn Fn(usize) -> Made + Sync), check: &Check) -> usize {
    let workers = std::thread::available_parallelism()
        .map_or(2, |n| n.get())
        .clamp(1, 16);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let current: Vec<Current> = (0..workers)
        .map(|_| Current {
            started_ms: AtomicU64::new(u64::MAX),
            label: Mutex::new(String::new()),
        })
        .collect();
    let finished = AtomicBool::new(false);
    let hang_s = env_usize("DUALBRACKET_FUZZ_HANG_SECONDS").unwrap_or(60) as u64;
    std::thread::scope(|s| {
        // The watchdog: an input that runs past `hang_s` is named and the run aborted (the
        // input is made again from its index: DUALBRACKET_FUZZ_ONLY).
        s.spawn(|| {
            while !finished.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(200));
                let now = run.t0.elapsed().as_millis() as u64;
                for c in &current {
                    let st = c.started_ms.load(Ordering::Relaxed);
                    if st != u64::MAX && now.saturating_sub(st) > hang_s * 1000 {
                        eprintln!(
                            "HANG: input {} over {hang_s} s (seed {})",
                            c.label.lock().unwrap(),
                            base_seed()
                        );
                        std::process::abort();
                    }
                }
            }
        });
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                let (next, done, current) = (&next, &done, &current);
                s.spawn(move || {
                    let scratch = tempfile::tempdir().unwrap();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= n || run.out_of_time() {
                            break;
                        }
                        let (label, input, ext, aux) = make(i);
                        *current[w].label.lock().unwrap() = label.clone();
                        current[w]
                            .started_ms
                            .store(run.t0.elapsed().as_millis() as u64, Ordering::Relaxed);
                        let t = Instant::now();
                        let finding = check(&label, &input, aux, scratch.path());
                        let ms = t.elapsed().as_millis() as u64;
                        current[w].started_ms.store(u64::MAX, Ordering::Relaxed);
                        {
                            let mut slowest = run.stats.slowest.lock().unwrap();
                            if ms > slowest.0 {
                                *slowest = (ms, label.clone());
                            }
                        }
                        let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                        Stats::add(&run.stats.inputs);
                        if d % 100_000 == 0 {
                            eprintln!(
                                "{d} inputs, {:.0} s, {} findings",
                                run.t0.elapsed().as_secs_f64(),
                                run.findings.lock().unwrap().len()
                            );
                        }
                        if let Some(f) = finding {
                            let again = |d: &[u8]| check(&label, d, aux, scratch.path());
                            let small = shrink(input, f.kind, &again);
                            let f = again(&small).unwrap_or(f);
                            run.record(label, f, small, ext);
                        }
                    }
                })
            })
            .collect();
        for h in handles {
            h.join().unwrap();
        }
        finished.store(true, Ordering::Relaxed);
    });
    done.load(Ordering::Relaxed)
}

/// The JPEG input `index`: (label, input, whether whole, the frame path's variant).
fn jpeg_input(seeds: &[Seed], seed: u64, index: usize) -> (String, Vec<u8>, bool, u64) {
    let mut r = input_rng(seed, 1, index);
    let s = &seeds[r.below(seeds.len())];
    let other = &seeds[r.below(seeds.len())].data;
    let mut d = s.data.clone();
    let mut whole = !s.partial;
    // A whole file sometimes read for its first rows, as decode_frame reads its first rows.
    if whole && r.chance(0.15) {
        if let Some((p, m)) = sof(&d) {
            if matches!(m, 0xC0 | 0xC1) && p + 7 <= d.len() {
                let h = u16::from_be_bytes([d[p + 5], d[p + 6]]);
                if h > 8 {
                    let rows = 1 + r.below(h as usize - 1) as u16;
                    d[p + 5..p + 7].copy_from_slice(&rows.to_be_bytes());
                    whole = false;
                }
            }
        }
    }
    let mut names = Vec::new();
    for _ in 0..1 + r.below(3) {
        if d.len() < 4 {
            break;
        }
        names.push(mutate_jpeg(&mut d, &mut r, other));
    }
    let variant = r.next();
    if std::env::var_os("DUALBRACKET_FUZZ_VERBOSE").is_some() {
        eprintln!("input {index}: {} {names:?}", s.name);
    }
    (format!("{}-{index}", s.name), d, whole, variant)
}

fn file_input(seeds: &[FileSeed], seed: u64, index: usize) -> (String, FileKind, Vec<u8>) {
    let mut r = input_rng(seed, 2, index);
    let s = &seeds[r.below(seeds.len())];
    let mut d = s.data.clone();
    for _ in 0..1 + r.below(3) {
        match s.kind {
            FileKind::Png => mutate_png(&mut d, &mut r),
            FileKind::Tiff if r.chance(0.7) => mutate_ifds(&mut d, &mut r),
            FileKind::Tiff => mutate_bytes(&mut d, &mut r),
            FileKind::JpegExif => mutate_jpeg_exif(&mut d, &mut r),
        };
    }
    (format!("{}-{index}", s.name), s.kind, d)
}

fn ext_of(kind: FileKind) -> &'static str {
    match kind {
        FileKind::Png => "png",
        FileKind::Tiff => "tif",
        FileKind::JpegExif => "jpg",
    }
}

/// Runs `jpeg_n` JPEG inputs and `file_n` file inputs (each family until its deadline, if
/// any), prints what happened, and fails on any finding.
fn fuzz(jpeg_n: usize, file_n: usize, jpeg_s: Option<f64>, file_s: Option<f64>) {
    install_quiet_hook();
    let seed = base_seed();
    let only = env_usize("DUALBRACKET_FUZZ_ONLY");
    let jseeds = jpeg_seeds();
    let fseeds = file_seeds();
    let mut failures = Vec::new();
    // JPEG.
    {
        let run = Run::new(jpeg_s);
        let n = if only.is_some() { 1 } else { jpeg_n };
        let make = |i: usize| -> Made {
            let i = only.unwrap_or(i);
            let (label, d, whole, variant) = jpeg_input(&jseeds, seed, i);
            let label = format!("{label}{}", if whole { "" } else { "-rows" });
            (label, d, "jpg", variant)
        };
        let check = |label: &str, d: &[u8], variant: u64, _: &Path| {
            check_jpeg(d, !label.ends_with("-rows"), variant, &run.stats).err()
        };
        let done = run_inputs(&run, n, &make, &check);
        let st = &run.stats;
        let g = |c: &AtomicUsize| c.load(Ordering::Relaxed);
        eprintln!(
            "JPEG: {done} inputs (seed {seed}, {} seeds) in {:.1} s: ours decoded {} (compared with zune-jpeg: {}), found corrupt {}, left unsupported {}; frame decodes: {} clean, {} with errors reported, {} refused ({} of them a third-party decoder's panic, contained); slowest input {:?} ms",
            jseeds.len(),
            run.t0.elapsed().as_secs_f64(),
            g(&st.ours_decoded),
            g(&st.compared),
            g(&st.ours_corrupt),
            g(&st.ours_unsupported),
            g(&st.frames_ok),
            g(&st.frames_with_errors),
            g(&st.frames_refused),
            g(&st.third_party_panics),
            st.slowest.lock().unwrap(),
        );
        failures.extend(run.findings.into_inner().unwrap());
    }
    // PNG, TIFF, EXIF.
    if only.is_none() {
        let run = Run::new(file_s);
        let make = |i: usize| -> Made {
            let (label, kind, d) = file_input(&fseeds, seed, i);
            (label, d, ext_of(kind), kind as u64)
        };
        let check = |_: &str, d: &[u8], kind: u64, dir: &Path| {
            let kind = [FileKind::Png, FileKind::Tiff, FileKind::JpegExif][kind as usize];
            check_file(dir, kind, d, &run.stats).err().or_else(|| {
                // The EXIF block alone, as the parser sees it.
                let block = match kind {
                    FileKind::Png => None,
                    FileKind::JpegExif => exif_block(d).map(|(a, l)| d[a..a + l].to_vec()),
                    FileKind::Tiff => Some(d.to_vec()),
                };
                block.and_then(|b| check_raw_exif(&b).err())
            })
        };
        let done = run_inputs(&run, file_n, &make, &check);
        let st = &run.stats;
        let g = |c: &AtomicUsize| c.load(Ordering::Relaxed);
        eprintln!(
            "PNG/TIFF/EXIF: {done} inputs (seed {seed}, {} seeds) in {:.1} s: decodes {} ok, {} refused ({} of them a third-party decoder's panic, contained); slowest input {:?} ms, most memory {} KiB",
            fseeds.len(),
            run.t0.elapsed().as_secs_f64(),
            g(&st.frames_ok),
            g(&st.frames_refused),
            g(&st.third_party_panics),
            st.slowest.lock().unwrap(),
            st.most_memory.load(Ordering::Relaxed) / 1024,
        );
        failures.extend(run.findings.into_inner().unwrap());
    }
    if !failures.is_empty() {
        let lines: Vec<String> = failures
            .iter()
            .map(|(l, f, d)| format!("{l}: {}: {} ({} bytes)", f.kind, f.detail, d.len()))
            .collect();
        panic!(
            "{} findings (inputs in {}):\n{}",
            failures.len(),
            findings_dir().display(),
            lines.join("\n")
        );
    }
}

/// The CI subset: a fixed seed, each family bounded in time (and in count).
#[test]
fn fuzz_ci_subset() {
    match env_usize("DUALBRACKET_FUZZ_INPUTS") {
        Some(n) => {
            let files = env_usize("DUALBRACKET_FUZZ_FILE_INPUTS").unwrap_or(n / 10);
            fuzz(n, files, None, None);
        }
        None => fuzz(40_000, 6_000, Some(30.0), Some(15.0)),
    }
}

/// The inputs kept from earlier runs (each a bug once): the same checks as the run's.
#[test]
fn regressions_replay() {
    install_quiet_hook();
    // DUALBRACKET_FUZZ_REPLAY=DIR replays another folder (a run's findings, say).
    let dir = std::env::var_os("DUALBRACKET_FUZZ_REPLAY")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/regressions"));
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|e| e.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.sort();
    let scratch = tempfile::tempdir().unwrap();
    let stats = Stats::default();
    let mut checked = 0;
    for p in &files {
        let data = std::fs::read(p).unwrap();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let r = match p.extension().and_then(|e| e.to_str()) {
            // A JPEG regression named `*-rows.jpg` is a first-rows decode; a finding's name
            // starts with its kind, and a file seed's label (`jpeg-exif-...`) says EXIF.
            Some("jpg") if name.starts_with("exif-") || name.contains("jpeg-exif-") => {
                check_file(scratch.path(), FileKind::JpegExif, &data, &stats)
            }
            Some("jpg") => {
                let whole = !name.ends_with("-rows.jpg");
                (0..4u64).try_for_each(|v| check_jpeg(&data, whole, v | (20 << 8), &stats))
            }
            Some("png") => check_file(scratch.path(), FileKind::Png, &data, &stats),
            Some("tif") => check_file(scratch.path(), FileKind::Tiff, &data, &stats),
            Some("exif") => check_raw_exif(&data),
            _ => continue,
        };
        if let Err(f) = r {
            panic!("{name}: {}: {}", f.kind, f.detail);
        }
        checked += 1;
    }
    eprintln!("{checked} regression inputs replayed");
}
