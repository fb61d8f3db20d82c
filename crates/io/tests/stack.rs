//! Stack::open on stacks made in temporary folders: valid manifests, every kind of invalid
//! manifest and folder (each must give the right IoError variant naming the file), and
//! the no-manifest fallback including a Canon-style dual bracketing read from EXIF.

use std::path::Path;

use dualbracket_core::{FrameSource, LoadRequest, RgbImage};
use dualbracket_io::write::{write_jpeg_rgb8, write_png_gray8, write_png_rgb8};
use dualbracket_io::{read_exif, IoError, Stack, StackOrigin};

fn img(w: usize, h: usize, seed: u8) -> RgbImage {
    let mut i = RgbImage::new(w, h);
    for (k, v) in i.data.iter_mut().enumerate() {
        *v = (k as u8).wrapping_mul(31).wrapping_add(seed);
    }
    i
}

fn frames_dir(dir: &Path, n: usize, m: usize) {
    for k in 0..n {
        for a in 0..m {
            write_png_rgb8(
                &dir.join(format!("f{k:02}_a{a:02}.png")),
                &img(8, 6, (k * m + a) as u8),
            )
            .unwrap();
        }
    }
}

fn manifest_for(n: usize, m: usize, extra: &str) -> String {
    let mut frames = Vec::new();
    for k in 0..n {
        for a in 0..m {
            frames.push(format!(
                r#"{{"file":"f{k:02}_a{a:02}.png","focus_index":{k},"aperture_index":{a},"focus_distance_m":{},"f_number":{}{extra}}}"#,
                0.3 + 0.1 * k as f64,
                [2.8, 5.6, 11.0][a]
            ));
        }
    }
    format!(
        r#"{{"focal_length_mm":18.0,"camera":"600D","frames":[{}]}}"#,
        frames.join(",")
    )
}

fn err_of(dir: &Path) -> IoError {
    match Stack::open(dir) {
        Ok(s) => panic!(
            "expected an error, got a {}×{} stack",
            s.n_focus, s.n_apertures
        ),
        Err(e) => e,
    }
}

fn assert_msg(e: &IoError, parts: &[&str]) {
    let m = e.to_string();
    for p in parts {
        assert!(m.contains(p), "{p:?} not in {m:?}");
    }
}

#[test]
fn valid_manifest() {
    let tmp = tempfile::tempdir().unwrap();
    frames_dir(tmp.path(), 3, 2);
    std::fs::write(
        tmp.path().join("bracket.json"),
        manifest_for(3, 2, r#","lens":"EF-S""#),
    )
    .unwrap();
    let s = Stack::open(tmp.path()).unwrap();
    assert_eq!(s.origin, StackOrigin::Manifest);
    assert_eq!((s.n_focus(), s.n_apertures(), s.size()), (3, 2, (8, 6)));
    assert_eq!(s.focal_length_mm, Some(18.0));
    let d = s.focus_distances_m().unwrap();
    assert!((d[2] - 0.5).abs() < 1e-12);
    assert_eq!(s.f_numbers(), Some(vec![2.8, 5.6]));
    assert_eq!(s.frame(2, 1).unwrap().entry.file, "f02_a01.png");
    let f = s.load(2, 1, LoadRequest::new(true)).unwrap();
    assert_eq!(f.rgb.unwrap(), img(8, 6, 5));
    assert!(s.load(3, 0, LoadRequest::new(false)).is_err());
    assert!(s.assumptions.is_empty(), "{:?}", s.assumptions);
}

#[test]
fn manifest_errors() {
    let cases: Vec<(&str, String, fn(&IoError) -> bool, Vec<&str>)> = vec![
        (
            "not json",
            "this is not json".into(),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["bracket.json", "line 1", "column"],
        ),
        (
            "wrong type",
            r#"{"frames":[{"file":"f00_a00.png","focus_index":"zero","aperture_index":0}]}"#.into(),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["bracket.json", "line 1"],
        ),
        (
            "negative index",
            r#"{"frames":[{"file":"f00_a00.png","focus_index":-1,"aperture_index":0}]}"#.into(),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["bracket.json"],
        ),
        (
            "missing field",
            r#"{"frames":[{"file":"f00_a00.png","aperture_index":0}]}"#.into(),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["focus_index"],
        ),
        (
            "negative distance",
            manifest_for(2, 1, "").replace("\"focus_distance_m\":0.3", "\"focus_distance_m\":-0.3"),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["f00_a00.png", "focus_distance_m"],
        ),
        (
            "zero f-number",
            manifest_for(2, 1, "").replace("\"f_number\":2.8", "\"f_number\":0"),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["f_number"],
        ),
        (
            "overflowing number",
            manifest_for(2, 1, "").replace("0.3", "1e999"),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["bracket.json"],
        ),
        (
            "dotdot",
            manifest_for(2, 1, "").replace("\"f00_a00.png\"", "\"../f00_a00.png\""),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["../f00_a00.png", ".."],
        ),
        (
            "absolute",
            manifest_for(2, 1, "").replace("\"f00_a00.png\"", "\"/etc/passwd\""),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["/etc/passwd", "absolute"],
        ),
        (
            "missing file",
            manifest_for(2, 1, "").replace("\"f01_a00.png\"", "\"nope.png\""),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["nope.png", "does not exist"],
        ),
        (
            "duplicate cell",
            manifest_for(2, 2, "").replace(
                "\"focus_index\":1,\"aperture_index\":1",
                "\"focus_index\":1,\"aperture_index\":0",
            ),
            |e| matches!(e, IoError::Stack { .. }),
            vec![
                "duplicate",
                "focus 1, aperture 0",
                "f01_a00.png",
                "f01_a01.png",
            ],
        ),
        (
            "missing cell",
            manifest_for(2, 2, "").replace(
                "\"focus_index\":0,\"aperture_index\":1",
                "\"focus_index\":2,\"aperture_index\":1",
            ),
            |e| matches!(e, IoError::Stack { .. }),
            vec!["missing", "(focus 0, aperture 1)"],
        ),
        (
            "one focus step",
            manifest_for(1, 2, ""),
            |e| matches!(e, IoError::Stack { .. }),
            vec!["at least 2"],
        ),
        (
            "empty frames",
            r#"{"frames":[]}"#.into(),
            |e| matches!(e, IoError::Stack { .. }),
            vec!["no frames"],
        ),
        (
            "disagreeing distances",
            manifest_for(2, 2, "").replacen(
                "\"focus_distance_m\":0.3",
                "\"focus_distance_m\":0.9",
                1,
            ),
            |e| matches!(e, IoError::Manifest { .. }),
            vec!["focus step 0", "f00_a00.png"],
        ),
    ];
    for (name, text, kind, parts) in cases {
        let tmp = tempfile::tempdir().unwrap();
        frames_dir(tmp.path(), 3, 2);
        std::fs::write(tmp.path().join("bracket.json"), &text).unwrap();
        let e = err_of(tmp.path());
        assert!(kind(&e), "{name}: wrong variant {e:?}");
        assert_msg(&e, &parts);
    }
}

#[cfg(unix)]
#[test]
fn symlink_out_of_folder_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let outside = tmp.path().join("outside.png");
    write_png_rgb8(&outside, &img(8, 6, 0)).unwrap();
    let dir = tmp.path().join("stack");
    std::fs::create_dir(&dir).unwrap();
    frames_dir(&dir, 2, 1);
    std::fs::remove_file(dir.join("f01_a00.png")).unwrap();
    std::os::unix::fs::symlink(&outside, dir.join("f01_a00.png")).unwrap();
    std::fs::write(dir.join("bracket.json"), manifest_for(2, 1, "")).unwrap();
    let e = err_of(&dir);
    assert!(matches!(e, IoError::Manifest { .. }));
    assert_msg(&e, &["f01_a00.png", "outside"]);
    // The fallback ignores such a link too (and then has one frame only).
    std::fs::remove_file(dir.join("bracket.json")).unwrap();
    let e = err_of(&dir);
    assert_msg(&e, &["only one frame"]);
}

#[test]
fn mixed_sizes_and_bad_frames() {
    let tmp = tempfile::tempdir().unwrap();
    frames_dir(tmp.path(), 2, 1);
    write_png_rgb8(&tmp.path().join("f01_a00.png"), &img(9, 6, 0)).unwrap();
    std::fs::write(tmp.path().join("bracket.json"), manifest_for(2, 1, "")).unwrap();
    let e = err_of(tmp.path());
    assert!(matches!(e, IoError::Stack { .. }));
    assert_msg(&e, &["mixed sizes", "f00_a00.png", "f01_a00.png", "9×6"]);
    // Without the manifest, the same.
    std::fs::remove_file(tmp.path().join("bracket.json")).unwrap();
    assert_msg(&err_of(tmp.path()), &["mixed sizes", "f01_a00.png"]);
    // A text file posing as a frame.
    std::fs::write(tmp.path().join("f01_a00.png"), "hello").unwrap();
    let e = err_of(tmp.path());
    assert!(matches!(e, IoError::Decode { .. }));
    assert_msg(&e, &["f01_a00.png"]);
}

#[test]
fn empty_and_single_frame_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let e = err_of(tmp.path());
    assert!(matches!(e, IoError::Stack { .. }));
    assert_msg(&e, &["no image files"]);
    std::fs::write(tmp.path().join("readme.txt"), "x").unwrap();
    std::fs::write(tmp.path().join(".hidden.png"), "x").unwrap();
    write_png_gray8(&tmp.path().join("gt_mask.png"), 2, 2, &[0; 4]).unwrap();
    assert_msg(&err_of(tmp.path()), &["no image files"]);
    write_png_gray8(&tmp.path().join("only.png"), 2, 2, &[0; 4]).unwrap();
    let e = err_of(tmp.path());
    assert!(matches!(e, IoError::Stack { .. }));
    assert_msg(&e, &["only.png", "at least 2"]);
    assert!(matches!(
        Stack::open(&tmp.path().join("nope")),
        Err(IoError::Io { .. })
    ));
}

#[test]
fn fallback_natural_order_and_metres_in_names() {
    let tmp = tempfile::tempdir().unwrap();
    for (i, d) in [(10, "2.5"), (2, "0.5"), (1, "0.25")] {
        write_png_gray8(
            &tmp.path().join(format!("shot_{i}_{d}.png")),
            3,
            2,
            &[i as u8; 6],
        )
        .unwrap();
    }
    let s = Stack::open(tmp.path()).unwrap();
    let files: Vec<&str> = (0..3)
        .map(|k| s.frame(k, 0).unwrap().entry.file.as_str())
        .collect();
    assert_eq!(
        files,
        vec!["shot_1_0.25.png", "shot_2_0.5.png", "shot_10_2.5.png"]
    );
    assert_eq!(s.focus_distances_m, Some(vec![0.25, 0.5, 2.5]));
    assert!(s.assumptions.iter().any(|a| a.contains("file names")));
}

#[test]
fn fallback_sidecar_in_metres_reverses_far_to_near() {
    let tmp = tempfile::tempdir().unwrap();
    for i in 0..3 {
        write_png_gray8(&tmp.path().join(format!("{i:02}.png")), 3, 2, &[i as u8; 6]).unwrap();
    }
    std::fs::write(tmp.path().join("focus_distance.txt"), "3.0\n1.0\n0.5\n").unwrap();
    let s = Stack::open(tmp.path()).unwrap();
    assert_eq!(s.focus_distances_m, Some(vec![0.5, 1.0, 3.0]));
    assert_eq!(s.frame(0, 0).unwrap().entry.file, "02.png");
    assert!(s.assumptions.iter().any(|a| a.contains("reversed")));
    // A malformed sidecar is reported, naming it.
    std::fs::write(tmp.path().join("focus_distance.txt"), "3.0\nabc\n").unwrap();
    assert_msg(&err_of(tmp.path()), &["focus_distance.txt", "line 2"]);
}

// --- A Canon-like EXIF block, built by hand (little-endian TIFF) -----------------------

struct Entry {
    tag: u16,
    typ: u16,
    count: u32,
    data: Vec<u8>,
}

fn rational(n: u32, d: u32) -> Vec<u8> {
    [n.to_le_bytes(), d.to_le_bytes()].concat()
}

/// TIFF with IFD0 {Make, ExifIFD} and an EXIF IFD with exposure fields and a Canon maker
/// note whose ShotInfo says FocusDistanceUpper/Lower = `cm`.
fn canon_exif(f_number_x10: u32, cm: u16) -> Vec<u8> {
    let make = b"Canon\0".to_vec();
    let n0 = 2usize;
    let n1 = 7usize;
    let ifd0 = 8usize;
    let exif_ifd = ifd0 + 2 + 12 * n0 + 4;
    let data0 = exif_ifd + 2 + 12 * n1 + 4;
    let mut blobs: Vec<u8> = Vec::new();
    let place = |b: &[u8], blobs: &mut Vec<u8>| -> u32 {
        let at = data0 + blobs.len();
        blobs.extend_from_slice(b);
        if blobs.len() % 2 == 1 {
            blobs.push(0);
        }
        at as u32
    };
    let make_at = place(&make, &mut blobs);
    let mut shot = vec![0u16; 34];
    shot[0] = 68;
    shot[19] = cm;
    shot[20] = cm;
    let shot_bytes: Vec<u8> = shot.iter().flat_map(|v| v.to_le_bytes()).collect();
    let shot_at = place(&shot_bytes, &mut blobs);
    // Maker note IFD: one entry, ShotInfo (SHORT × 34) at shot_at.
    let mut note = Vec::new();
    note.extend_from_slice(&1u16.to_le_bytes());
    note.extend_from_slice(&4u16.to_le_bytes());
    note.extend_from_slice(&3u16.to_le_bytes());
    note.extend_from_slice(&34u32.to_le_bytes());
    note.extend_from_slice(&shot_at.to_le_bytes());
    note.extend_from_slice(&0u32.to_le_bytes());
    let e1 = vec![
        Entry {
            tag: 0x829A,
            typ: 5,
            count: 1,
            data: rational(1, 100),
        },
        Entry {
            tag: 0x829D,
            typ: 5,
            count: 1,
            data: rational(f_number_x10, 10),
        },
        Entry {
            tag: 0x8827,
            typ: 3,
            count: 1,
            data: 200u16.to_le_bytes().to_vec(),
        },
        Entry {
            tag: 0x9003,
            typ: 2,
            count: 20,
            data: b"2024:01:02 03:04:05\0".to_vec(),
        },
        Entry {
            tag: 0x9206,
            typ: 5,
            count: 1,
            data: rational(7, 1),
        },
        Entry {
            tag: 0x920A,
            typ: 5,
            count: 1,
            data: rational(18, 1),
        },
        Entry {
            tag: 0x927C,
            typ: 7,
            count: note.len() as u32,
            data: note,
        },
    ];
    assert_eq!(e1.len(), n1);
    let mut out = vec![b'I', b'I', 42, 0];
    out.extend_from_slice(&(ifd0 as u32).to_le_bytes());
    // IFD0
    out.extend_from_slice(&(n0 as u16).to_le_bytes());
    for (tag, typ, count, val) in [
        (0x010Fu16, 2u16, make.len() as u32, make_at),
        (0x8769, 4, 1, exif_ifd as u32),
    ] {
        out.extend_from_slice(&tag.to_le_bytes());
        out.extend_from_slice(&typ.to_le_bytes());
        out.extend_from_slice(&count.to_le_bytes());
        out.extend_from_slice(&val.to_le_bytes());
    }
    out.extend_from_slice(&0u32.to_le_bytes());
    // EXIF IFD: values > 4 bytes go to blobs.
    let mut entries = Vec::new();
    for e in &e1 {
        let val = if e.data.len() <= 4 {
            let mut v = e.data.clone();
            v.resize(4, 0);
            v
        } else {
            place(&e.data, &mut blobs).to_le_bytes().to_vec()
        };
        entries.push((e.tag, e.typ, e.count, val));
    }
    out.extend_from_slice(&(n1 as u16).to_le_bytes());
    for (tag, typ, count, val) in entries {
        out.extend_from_slice(&tag.to_le_bytes());
        out.extend_from_slice(&typ.to_le_bytes());
        out.extend_from_slice(&count.to_le_bytes());
        out.extend_from_slice(&val);
    }
    out.extend_from_slice(&0u32.to_le_bytes());
    assert_eq!(out.len(), data0);
    out.extend_from_slice(&blobs);
    out
}

/// A JPEG with the given TIFF as its APP1 EXIF segment.
fn jpeg_with_exif(path: &Path, image: &RgbImage, tiff: &[u8]) {
    write_jpeg_rgb8(path, image, 90).unwrap();
    let jpg = std::fs::read(path).unwrap();
    let mut out = jpg[..2].to_vec();
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&((2 + 6 + tiff.len()) as u16).to_be_bytes());
    out.extend_from_slice(b"Exif\0\0");
    out.extend_from_slice(tiff);
    out.extend_from_slice(&jpg[2..]);
    std::fs::write(path, out).unwrap();
}

#[test]
fn canon_exif_fields_are_read() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("IMG_0001.JPG");
    jpeg_with_exif(&p, &img(16, 8, 0), &canon_exif(56, 123));
    let e = read_exif(&p).expect("EXIF");
    assert_eq!(e.make.as_deref(), Some("Canon"));
    assert_eq!(e.f_number, Some(5.6));
    assert_eq!(e.exposure_time_s, Some(0.01));
    assert_eq!(e.iso, Some(200.0));
    assert_eq!(e.focal_length_mm, Some(18.0));
    assert_eq!(e.date_time_original.as_deref(), Some("2024:01:02 03:04:05"));
    assert_eq!(e.subject_distance_m, Some(7.0));
    assert_eq!(e.canon_focus_distance_upper_m, Some(1.23));
    assert_eq!(e.canon_focus_distance_lower_m, Some(1.23));
    // The maker note wins over SubjectDistance.
    assert_eq!(e.focus_distance_m(), Some(1.23));
    // And the image still decodes.
    assert_eq!(
        dualbracket_io::decode_frame(&p, LoadRequest::new(false))
            .unwrap()
            .frame
            .luma
            .plane()
            .width,
        16
    );
}

#[test]
fn fallback_dual_bracketing_from_canon_exif() {
    let tmp = tempfile::tempdir().unwrap();
    // Shooting order: for each focus step (near → far) f/11 then f/5.6.
    let steps_cm = [50u16, 80, 120];
    let mut i = 1;
    for (k, &cm) in steps_cm.iter().enumerate() {
        for f10 in [110u32, 56] {
            let p = tmp.path().join(format!("IMG_{i:04}.JPG"));
            jpeg_with_exif(&p, &img(16, 8, (k * 2) as u8), &canon_exif(f10, cm));
            i += 1;
        }
    }
    let s = Stack::open(tmp.path()).unwrap();
    for a in &s.assumptions {
        eprintln!("{a}");
    }
    assert_eq!((s.n_focus, s.n_apertures), (3, 2));
    assert_eq!(s.f_numbers, Some(vec![5.6, 11.0]));
    assert_eq!(s.focus_distances_m, Some(vec![0.5, 0.8, 1.2]));
    // aperture 0 = widest = f/5.6 = the second file of each step.
    assert_eq!(s.frame(0, 0).unwrap().entry.file, "IMG_0002.JPG");
    assert_eq!(s.frame(2, 1).unwrap().entry.file, "IMG_0005.JPG");
    assert_eq!(s.focal_length_mm, Some(18.0));
    assert!(s.assumptions.iter().any(|a| a.contains("Canon maker note")));
    assert!(s.load(1, 1, LoadRequest::new(false)).is_ok());
}
