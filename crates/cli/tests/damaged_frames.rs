//! A frame that decodes with errors (here: 50 random bytes written over the middle of its
//! entropy-coded data) through the built binary: `depth` names it on stderr, counts it in the
//! summary and on the report page, and goes on; `depth --strict` refuses the stack, naming
//! the file, and leaves the output folder (and an earlier run's results) as they were. A
//! valid stack gives no warning, and the same outputs with `--strict`.

mod common;

use std::path::Path;

use common::*;
use dualbracket_core::LoadRequest;

/// The entropy-coded data of a JPEG with one scan: (start, end before the end of image).
fn scan_data(d: &[u8]) -> (usize, usize) {
    let sos = d.windows(2).rposition(|w| w == [0xFF, 0xDA]).unwrap();
    let start = sos + 2 + u16::from_be_bytes([d[sos + 2], d[sos + 3]]) as usize;
    (start, d.len() - 2)
}

/// 50 bytes of a plain generator's output over the middle of `path`'s scan data; the first
/// seed whose damage our decoder finds (nearly all do), so that the test does not hang on
/// the rare damage no decoder can see.
fn damage(path: &Path) {
    let good = std::fs::read(path).unwrap();
    let (start, end) = scan_data(&good);
    for seed in 1..100u64 {
        let mut d = good.clone();
        let mut x = seed;
        for b in &mut d[(start + end) / 2..][..50] {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *b = x as u8;
        }
        std::fs::write(path, &d).unwrap();
        if dualbracket_io::decode_frame(path, LoadRequest::new(true))
            .is_ok_and(|c| c.corrupt.is_some())
        {
            return;
        }
    }
    panic!("no damage found");
}

/// The files in `dir` (name and bytes), sorted.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .map(|d| {
            d.map(|e| {
                let e = e.unwrap();
                let bytes = std::fs::read(e.path()).unwrap_or_default();
                (e.file_name().to_string_lossy().into_owned(), bytes)
            })
            .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn a_frame_that_decodes_with_errors_is_named_and_strict_refuses_it() {
    let tmp = tempfile::tempdir().unwrap();
    let stack = tmp.path().join("stack");
    simulate_small("desk", &stack, (160, 120), (5, 2));
    // A frame of the middle focus step.
    let manifest = std::fs::read_to_string(stack.join("bracket.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    let name = v["frames"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["focus_index"] == 2 && f["aperture_index"] == 1)
        .unwrap()["file"]
        .as_str()
        .unwrap()
        .to_string();
    assert!(name.ends_with(".jpg"), "{name}");
    damage(&stack.join(&name));

    // Named, counted, and the run goes on.
    let out = tmp.path().join("out");
    let res = run_ok(&["depth", s(&stack), "--out", s(&out)]);
    let err = String::from_utf8_lossy(&res.stderr);
    let warning = err
        .lines()
        .find(|l| l.starts_with("warning: "))
        .unwrap_or_else(|| panic!("no warning:\n{err}"));
    assert!(warning.contains(&name), "{warning}");
    assert!(warning.contains("decoded with errors"), "{warning}");
    assert_eq!(err.matches("warning: ").count(), 1, "{err}");
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    let line = format!("1 frame decoded with errors: {name}");
    assert!(report.contains(&line), "report.html lacks {line:?}");
    assert!(out.join("focus_index.tiff").is_file());
    let earlier = files(&out);

    // --strict: refused, naming the file; nothing written.
    let strict_out = tmp.path().join("strict");
    let res = run(&["depth", s(&stack), "--out", s(&strict_out), "--strict"]);
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(1), "{err}");
    assert!(err.contains(&name) && err.contains("--strict"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(files(&strict_out).is_empty(), "{:?}", files(&strict_out));
    // Over an earlier run's results (--force): they stay as they were.
    let res = run(&["depth", s(&stack), "--out", s(&out), "--strict", "--force"]);
    assert_eq!(res.status.code(), Some(1));
    assert!(files(&out) == earlier, "the earlier results changed");
}

#[test]
fn a_valid_stack_gives_no_warning_and_the_same_outputs_with_strict() {
    let tmp = tempfile::tempdir().unwrap();
    let stack = tmp.path().join("stack");
    simulate_small("steps", &stack, (128, 96), (4, 2));
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let res = run_ok(&["depth", s(&stack), "--out", s(&a), "--no-sheet"]);
    assert!(!String::from_utf8_lossy(&res.stderr).contains("warning:"));
    let res = run_ok(&["depth", s(&stack), "--out", s(&b), "--no-sheet", "--strict"]);
    assert!(!String::from_utf8_lossy(&res.stderr).contains("warning:"));
    for name in ["focus_index.tiff", "confidence.tiff", "all_in_focus.png"] {
        assert!(
            std::fs::read(a.join(name)).unwrap() == std::fs::read(b.join(name)).unwrap(),
            "{name} differs"
        );
    }
}

/// The real stacks' frames are valid: `--strict` passes on the smallest JPEG one.
#[test]
fn a_real_jpeg_stack_passes_strict() {
    let Some(data) = shared_data() else {
        eprintln!("skipped: ../shared/data is absent");
        return;
    };
    let stack = data.join("phone-balls-unaligned");
    if !stack.is_dir() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let res = run_ok(&[
        "depth",
        s(&stack),
        "--out",
        s(&out),
        "--strict",
        "--no-sheet",
    ]);
    assert!(!String::from_utf8_lossy(&res.stderr).contains("warning:"));
}
