//! Helpers for the end-to-end tests: run the built binary in a fresh temporary folder.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_dualbracket"))
}

/// Runs `dualbracket ARGS` and returns its output.
pub fn run(args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .arg("--quiet")
        .output()
        .expect("the binary runs")
}

/// Runs and asserts success, printing stderr on failure.
pub fn run_ok(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "dualbracket {:?} failed:\nstdout:\n{}\nstderr:\n{}",
        args,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `../shared/data` beside the repository, if present.
pub fn shared_data() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    p.is_dir().then(|| p.canonicalize().unwrap())
}

/// Reads a 32-bit float TIFF with the tiff crate directly (independent of our reader).
pub fn read_f32_tiff(path: &Path) -> (usize, usize, Vec<f32>) {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(f)).unwrap();
    let (w, h) = dec.dimensions().unwrap();
    match dec.read_image().unwrap() {
        tiff::decoder::DecodingResult::F32(v) => (w as usize, h as usize, v),
        _ => panic!("{}: not f32", path.display()),
    }
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Reads an 8-bit greyscale PNG with the png crate directly.
pub fn read_png8(path: &Path) -> Vec<u8> {
    let f = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(f))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(
        info.color_type,
        png::ColorType::Grayscale,
        "{}",
        path.display()
    );
    assert_eq!(info.bit_depth, png::BitDepth::Eight, "{}", path.display());
    buf.truncate(info.buffer_size());
    buf
}

/// `dualbracket simulate SCENE --out STACK` at `w` × `h` with `n` focus steps × `m` f-numbers
/// (and the simulator's other defaults: breathing, jitter, noise, JPEG).
pub fn simulate_small(scene: &str, stack: &Path, (w, h): (usize, usize), (n, m): (usize, usize)) {
    let (w, h, n, m) = (w.to_string(), h.to_string(), n.to_string(), m.to_string());
    run_ok(&[
        "simulate",
        scene,
        "--out",
        s(stack),
        "--width",
        &w,
        "--height",
        &h,
        "--focus-steps",
        &n,
        "--apertures",
        &m,
    ]);
}
