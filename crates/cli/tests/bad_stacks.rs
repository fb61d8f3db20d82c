//! A corpus of bad stacks through the built binary: every case must exit non-zero with an
//! error that names the offending file or folder, never panic, and leave no output behind.

mod common;

use std::path::Path;

use common::*;
use dualbracket_core::RgbImage;
use dualbracket_io::write::{write_bytes, write_png_rgb8};

fn frame(dir: &Path, name: &str, w: usize, h: usize, seed: u8) {
    let data = (0..w * h * 3)
        .map(|i| ((i * 37 + seed as usize * 11) % 251) as u8)
        .collect();
    write_png_rgb8(&dir.join(name), &RgbImage::from_vec(w, h, data)).unwrap();
}

fn manifest(dir: &Path, text: &str) {
    write_bytes(&dir.join("bracket.json"), text.as_bytes()).unwrap();
}

/// Builds a case; returns (folder, the text its error must contain).
type Case = (&'static str, fn(&Path) -> &'static str);

const CASES: &[Case] = &[
    ("empty folder", |_| "case"),
    ("one frame", |d| {
        frame(d, "a.png", 16, 12, 1);
        "case"
    }),
    ("text named .jpg", |d| {
        frame(d, "a.png", 16, 12, 1);
        write_bytes(&d.join("b.jpg"), b"this is not a jpeg at all").unwrap();
        "b.jpg"
    }),
    ("truncated PNG", |d| {
        frame(d, "a.png", 16, 12, 1);
        frame(d, "b.png", 16, 12, 2);
        let bytes = std::fs::read(d.join("b.png")).unwrap();
        write_bytes(&d.join("b.png"), &bytes[..bytes.len() / 2]).unwrap();
        "b.png"
    }),
    ("truncated JPEG", |d| {
        frame(d, "a.png", 16, 12, 1);
        let img = RgbImage::from_vec(16, 12, (0..16 * 12 * 3).map(|i| (i % 255) as u8).collect());
        dualbracket_io::write::write_jpeg_rgb8(&d.join("b.jpg"), &img, 90).unwrap();
        let bytes = std::fs::read(d.join("b.jpg")).unwrap();
        write_bytes(&d.join("b.jpg"), &bytes[..bytes.len() * 2 / 3]).unwrap();
        "b.jpg"
    }),
    ("corrupt TIFF", |d| {
        frame(d, "a.png", 16, 12, 1);
        write_bytes(&d.join("b.tif"), b"II*\0\x08\0\0\0\xff\xff garbage").unwrap();
        "b.tif"
    }),
    ("mixed sizes", |d| {
        frame(d, "a.png", 16, 12, 1);
        frame(d, "b.png", 20, 12, 2);
        "b.png"
    }),
    ("manifest not JSON", |d| {
        frame(d, "a.png", 16, 12, 1);
        manifest(d, "{ frames: [ nope");
        "bracket.json"
    }),
    ("manifest wrong types", |d| {
        frame(d, "a.png", 16, 12, 1);
        manifest(
            d,
            r#"{"frames":[{"file":"a.png","focus_index":"zero","aperture_index":0}]}"#,
        );
        "bracket.json"
    }),
    ("negative f-number", |d| {
        frame(d, "a.png", 16, 12, 1);
        frame(d, "b.png", 16, 12, 2);
        manifest(
            d,
            r#"{"frames":[{"file":"a.png","focus_index":0,"aperture_index":0,"f_number":-4},
                          {"file":"b.png","focus_index":1,"aperture_index":0,"f_number":-4}]}"#,
        );
        "bracket.json"
    }),
    ("missing cell", |d| {
        for (i, n) in ["a.png", "b.png", "c.png"].iter().enumerate() {
            frame(d, n, 16, 12, i as u8);
        }
        manifest(
            d,
            r#"{"frames":[{"file":"a.png","focus_index":0,"aperture_index":0},
                          {"file":"b.png","focus_index":0,"aperture_index":1},
                          {"file":"c.png","focus_index":1,"aperture_index":0}]}"#,
        );
        "missing (focus 1, aperture 1)"
    }),
    ("duplicate cell", |d| {
        frame(d, "a.png", 16, 12, 1);
        frame(d, "b.png", 16, 12, 2);
        manifest(
            d,
            r#"{"frames":[{"file":"a.png","focus_index":0,"aperture_index":0},
                          {"file":"b.png","focus_index":0,"aperture_index":0}]}"#,
        );
        "b.png"
    }),
    ("path leaving the folder", |d| {
        frame(d, "a.png", 16, 12, 1);
        manifest(
            d,
            r#"{"frames":[{"file":"a.png","focus_index":0,"aperture_index":0},
                          {"file":"../b.png","focus_index":1,"aperture_index":0}]}"#,
        );
        "../b.png"
    }),
    ("absolute path", |d| {
        frame(d, "a.png", 16, 12, 1);
        manifest(
            d,
            r#"{"frames":[{"file":"a.png","focus_index":0,"aperture_index":0},
                          {"file":"/etc/passwd","focus_index":1,"aperture_index":0}]}"#,
        );
        "/etc/passwd"
    }),
    ("missing frame file", |d| {
        frame(d, "a.png", 16, 12, 1);
        manifest(
            d,
            r#"{"frames":[{"file":"a.png","focus_index":0,"aperture_index":0},
                          {"file":"gone.png","focus_index":1,"aperture_index":0}]}"#,
        );
        "gone.png"
    }),
];

#[test]
fn every_bad_stack_fails_cleanly_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let mut report = Vec::new();
    for (i, (name, build)) in CASES.iter().enumerate() {
        let dir = tmp.path().join(format!("case{i:02}"));
        std::fs::create_dir_all(&dir).unwrap();
        let must_name = build(&dir);
        let out = tmp.path().join(format!("out{i:02}"));
        let res = run(&["depth", s(&dir), "--out", s(&out)]);
        let err = String::from_utf8_lossy(&res.stderr).to_string();
        assert!(!res.status.success(), "{name}: succeeded");
        assert_eq!(
            res.status.code(),
            Some(1),
            "{name}: exit {:?}\n{err}",
            res.status.code()
        );
        assert!(!err.contains("panicked"), "{name}: panicked\n{err}");
        let named = if must_name == "case" {
            err.contains(&format!("case{i:02}"))
        } else {
            err.contains(must_name)
        };
        assert!(
            named,
            "{name}: the error does not name {must_name:?}:\n{err}"
        );
        // Nothing half-written: no output folder content from a failed run.
        let leftovers = std::fs::read_dir(&out).map(|d| d.count()).unwrap_or(0);
        assert_eq!(
            leftovers, 0,
            "{name}: {leftovers} files left in the output folder"
        );
        report.push(format!(
            "{name}: exit 1, {}",
            err.lines().next().unwrap_or("")
        ));
    }
    eprintln!(
        "{} bad stacks, each refused:\n{}",
        CASES.len(),
        report.join("\n")
    );
}

/// The files in `dir` (name and bytes), sorted by name.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            let name = e.file_name().to_string_lossy().to_string();
            let bytes = if e.path().is_file() {
                std::fs::read(e.path()).unwrap()
            } else {
                Vec::new()
            };
            (name, bytes)
        })
        .collect();
    v.sort();
    v
}

/// A run's files are staged and moved to their names only once all are written: a forced
/// run that fails part-way (here in the focus pass, its staging folder made) leaves the
/// folder's earlier results byte for byte as they were, and no run, failed or not, leaves its
/// staging folder behind.
#[test]
fn a_failed_forced_run_keeps_the_earlier_results() {
    let tmp = tempfile::tempdir().unwrap();
    let stack = tmp.path().join("stack");
    simulate_small("desk", &stack, (96, 64), (6, 2));
    let out = tmp.path().join("out");
    run_ok(&["depth", s(&stack), "--out", s(&out), "--no-sheet"]);
    let before = files(&out);
    assert!(before.iter().any(|(n, _)| n == "all_in_focus.png"));
    assert!(
        !before.iter().any(|(n, _)| n.starts_with('.')),
        "a staging folder or temporary file is left: {:?}",
        before.iter().map(|(n, _)| n).collect::<Vec<_>>()
    );
    // The last frame cut short: the run fails in the focus pass, after the first frames.
    let mut frames: Vec<_> = std::fs::read_dir(&stack)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    frames.sort();
    let last = frames.last().unwrap();
    let bytes = std::fs::read(last).unwrap();
    write_bytes(last, &bytes[..bytes.len() / 2]).unwrap();
    let res = run(&[
        "depth",
        s(&stack),
        "--out",
        s(&out),
        "--no-sheet",
        "--force",
    ]);
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(1), "{err}");
    let name = last.file_name().unwrap().to_string_lossy();
    assert!(
        err.contains(name.as_ref()),
        "the error does not name {name}: {err}"
    );
    assert!(files(&out) == before, "the earlier results changed");
}
