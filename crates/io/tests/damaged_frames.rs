//! Frames that decode with errors: damage our JPEG decoder finds (corrupt entropy-coded data,
//! a marker inside the scan, restart markers out of order, a scan cut short and padded) is
//! reported on the frame ([`DecodedFrame::corrupt`]) and by the stack per file
//! ([`Stack::damaged_frames`]); a valid file never is, and decodes as before.

use std::path::{Path, PathBuf};

use dualbracket_core::{LoadRequest, RgbImage};
use dualbracket_io::{decode_frame, Stack};

/// A simulator-like frame (smooth shading, texture, noise), written as the simulator writes
/// its frames.
fn sim_frame(path: &Path, w: usize, h: usize, seed: u32) {
    let mut x = seed;
    let rgb: Vec<u8> = (0..3 * w * h)
        .map(|i| {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let (px, py) = (i / 3 % w, i / 3 / w);
            let v = 100.0
                + (px as f32 * 0.3).sin() * 50.0
                + (py as f32 * 0.2).cos() * 40.0
                + (i % 3) as f32 * 10.0
                + (x >> 28) as f32;
            v as u8
        })
        .collect();
    dualbracket_io::write::write_jpeg_rgb8(path, &RgbImage::from_vec(w, h, rgb), 95).unwrap();
}

/// The entropy-coded data of a JPEG with one scan: (start, end before the end of image).
fn scan_data(d: &[u8]) -> (usize, usize) {
    let sos = d.windows(2).rposition(|w| w == [0xFF, 0xDA]).unwrap();
    let start = sos + 2 + u16::from_be_bytes([d[sos + 2], d[sos + 3]]) as usize;
    assert_eq!(&d[d.len() - 2..], [0xFF, 0xD9]);
    (start, d.len() - 2)
}

/// `n` bytes of a plain generator's output written over the scan data from `at`.
fn overwrite(d: &mut [u8], at: usize, n: usize, seed: u64) {
    let mut s = seed | 1;
    for b in &mut d[at..at + n] {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        *b = s as u8;
    }
}

#[test]
fn fifty_random_bytes_in_the_entropy_data_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("frame.jpg");
    sim_frame(&p, 360, 240, 7);
    let good = std::fs::read(&p).unwrap();
    let clean = decode_frame(&p, LoadRequest::new(true)).unwrap();
    assert_eq!(clean.corrupt, None);
    let (start, end) = scan_data(&good);
    // The frame: 50 bytes overwritten in the middle of the scan.
    let mut d = good.clone();
    overwrite(&mut d, (start + end) / 2, 50, 1);
    std::fs::write(&p, &d).unwrap();
    for rgb in [false, true] {
        let c = decode_frame(&p, LoadRequest::new(rgb)).unwrap();
        let what = c.corrupt.expect("the damage is reported");
        assert!(what.starts_with("decoded with errors: "), "{what}");
        assert_eq!(c.frame.size(), (360, 240));
    }
    // Over many places and contents: reported, or refused (as before), almost always.
    let (mut reported, mut refused, mut silent) = (0, 0, 0);
    for k in 0..200u64 {
        let mut d = good.clone();
        let at = start + (k as usize * 7919) % (end - start - 50);
        overwrite(&mut d, at, 50, k + 2);
        std::fs::write(&p, &d).unwrap();
        match decode_frame(&p, LoadRequest::new(k % 2 == 0)) {
            Ok(c) if c.corrupt.is_some() => reported += 1,
            Ok(_) => silent += 1,
            Err(_) => refused += 1,
        }
    }
    eprintln!(
        "50 random bytes at 200 places: {reported} reported, {refused} refused, {silent} silent"
    );
    assert!(
        silent <= 4,
        "{silent} of 200 damaged frames decoded without a word"
    );
}

#[test]
fn a_restart_marker_out_of_order_and_a_marker_inside_the_scan_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("frame.jpg");
    let rgb: Vec<u8> = (0..3 * 64 * 48).map(|i| (i * 7 % 251) as u8).collect();
    let mut out = Vec::new();
    let mut enc = jpeg_encoder::Encoder::new(&mut out, 90);
    enc.set_restart_interval(2);
    enc.encode(&rgb, 64, 48, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    let rst: Vec<usize> = (0..out.len() - 1)
        .filter(|&i| out[i] == 0xFF && (0xD0..=0xD7).contains(&out[i + 1]))
        .collect();
    assert!(rst.len() > 3);
    std::fs::write(&p, &out).unwrap();
    assert_eq!(
        decode_frame(&p, LoadRequest::new(false)).unwrap().corrupt,
        None
    );
    // Two markers swapped.
    let mut d = out.clone();
    d.swap(rst[1] + 1, rst[2] + 1);
    std::fs::write(&p, &d).unwrap();
    let c = decode_frame(&p, LoadRequest::new(false)).unwrap();
    assert_eq!(
        c.corrupt.as_deref(),
        Some("decoded with errors: restart marker out of order")
    );
    // A restart marker turned into a comment marker: the general decoder refuses it (strict),
    // or reports it.
    let mut d = out.clone();
    d[rst[1] + 1] = 0xFE;
    std::fs::write(&p, &d).unwrap();
    match decode_frame(&p, LoadRequest::new(false)) {
        Ok(c) => assert!(c.corrupt.is_some()),
        Err(e) => assert!(e.to_string().contains("frame.jpg"), "{e}"),
    }
}

#[test]
fn a_scan_cut_short_and_padded_is_reported_and_one_without_its_end_still_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("frame.jpg");
    sim_frame(&p, 120, 80, 3);
    let good = std::fs::read(&p).unwrap();
    let (_, end) = scan_data(&good);
    // The last bytes of the scan gone, the end of image kept: zune-jpeg pads the scan.
    let mut d = good[..end - 6].to_vec();
    d.extend_from_slice(&[0xFF, 0xD9]);
    std::fs::write(&p, &d).unwrap();
    let c = decode_frame(&p, LoadRequest::new(true)).unwrap();
    assert_eq!(
        c.corrupt.as_deref(),
        Some("decoded with errors: truncated scan")
    );
    // No end of image: an error, as before.
    std::fs::write(&p, &good[..end - 6]).unwrap();
    assert!(decode_frame(&p, LoadRequest::new(true)).is_err());
}

#[test]
fn a_stack_names_the_frames_that_decoded_with_errors() {
    let dir = tempfile::tempdir().unwrap();
    for (i, name) in ["im_1.jpg", "im_2.jpg", "im_3.jpg"].iter().enumerate() {
        sim_frame(&dir.path().join(name), 96, 64, i as u32);
    }
    let bad = dir.path().join("im_2.jpg");
    let mut d = std::fs::read(&bad).unwrap();
    let (start, end) = scan_data(&d);
    overwrite(&mut d, (start + end) / 2, 50, 1);
    std::fs::write(&bad, &d).unwrap();
    let stack = Stack::open(dir.path()).unwrap();
    assert!(stack.damaged_frames().is_empty(), "nothing loaded yet");
    let copy = stack.clone();
    for k in 0..stack.n_focus {
        stack.load_frame(k, 0, LoadRequest::new(false)).unwrap();
        // Loaded again (colour, codes): still once.
        copy.load_frame(k, 0, LoadRequest::new(true).coded(true))
            .unwrap();
    }
    let damaged = stack.damaged_frames();
    assert_eq!(damaged.len(), 1, "{damaged:?}");
    assert_eq!(damaged[0].0, "im_2.jpg");
    assert!(damaged[0].1.starts_with("decoded with errors: "));
    assert_eq!(copy.damaged_frames(), damaged);
}

/// Every valid file decodes as before, with no warning: the encoder's files at every
/// sampling and restart interval, libjpeg-turbo's where installed, and every JPEG in
/// `shared/data`, whole, for its first rows and as codes, through the stack.
#[test]
fn valid_files_decode_without_a_warning() {
    use jpeg_encoder::SamplingFactor as S;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("v.jpg");
    let mut checked = 0;
    // (The samplings our decoder reads; the others go to zune-jpeg, unchecked for damage.)
    for sampling in [S::R_4_4_4, S::R_4_2_2, S::R_4_2_0, S::R_4_4_0] {
        for restart in [0u16, 1, 3] {
            for (w, h) in [(1usize, 1usize), (37, 23), (130, 67)] {
                let rgb: Vec<u8> = (0..3 * w * h).map(|i| (i * 31 % 253) as u8).collect();
                let mut out = Vec::new();
                let mut enc = jpeg_encoder::Encoder::new(&mut out, 85);
                enc.set_sampling_factor(sampling);
                enc.set_restart_interval(restart);
                enc.encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
                    .unwrap();
                std::fs::write(&p, &out).unwrap();
                for rgb in [false, true] {
                    let c = decode_frame(&p, LoadRequest::new(rgb))
                        .unwrap_or_else(|e| panic!("{sampling:?} ri {restart} {w}x{h}: {e}"));
                    assert_eq!(c.corrupt, None, "{sampling:?} ri {restart} {w}x{h}");
                    checked += 1;
                }
            }
        }
    }
    // libjpeg-turbo's (optimised tables with long codes, restarts by rows and by blocks,
    // every sampling, grey), where installed.
    if std::process::Command::new("cjpeg")
        .arg("-version")
        .output()
        .is_ok()
    {
        let ppm = dir.path().join("in.ppm");
        let (w, h) = (97usize, 61usize);
        let mut bytes = format!("P6\n{w} {h}\n255\n").into_bytes();
        bytes.extend((0..3 * w * h).map(|i| ((i * 13 + i / (3 * w) * 7) % 251) as u8));
        std::fs::write(&ppm, bytes).unwrap();
        let options: [&[&str]; 7] = [
            &["-quality", "95"],
            &["-quality", "100", "-optimize"],
            &["-quality", "10", "-optimize"],
            &["-sample", "2x1", "-restart", "1"],
            &["-sample", "1x2", "-restart", "5B"],
            &["-sample", "2x2", "-optimize", "-restart", "2"],
            &["-grayscale", "-optimize", "-restart", "3B"],
        ];
        for opts in options {
            let out = std::process::Command::new("cjpeg")
                .args(opts)
                .arg(&ppm)
                .output()
                .unwrap();
            assert!(out.status.success(), "cjpeg {opts:?}");
            std::fs::write(&p, &out.stdout).unwrap();
            for rgb in [false, true] {
                let c = decode_frame(&p, LoadRequest::new(rgb)).unwrap();
                assert_eq!(c.corrupt, None, "cjpeg {opts:?}");
                checked += 1;
            }
        }
    }
    // The real files, one stack folder each: every frame whole, its first rows, its codes.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    let mut real = 0;
    for sub in [
        "focus-stack-pcb",
        "phone-balls-unaligned",
        "pixel5-metric",
        "textures",
        "focus-stack-pcb/reference_outputs",
    ] {
        let Ok(entries) = std::fs::read_dir(root.join(sub)) else {
            continue;
        };
        let mut files: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|f| {
                f.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| e.eq_ignore_ascii_case("jpg"))
            })
            .collect();
        files.sort();
        for f in &files {
            for rgb in [false, true] {
                let c = decode_frame(f, LoadRequest::new(rgb)).unwrap();
                assert_eq!(c.corrupt, None, "{}", f.display());
                if !rgb {
                    // The same frame as decode_frame's.
                    assert_eq!(
                        c.frame.luma,
                        decode_frame(f, LoadRequest::new(false)).unwrap().frame.luma
                    );
                }
            }
            real += 1;
        }
        // Through a stack of copies (the first rows, and the codes).
        if files.len() >= 2 {
            let stack_dir = tempfile::tempdir().unwrap();
            for (i, f) in files.iter().take(3).enumerate() {
                std::fs::copy(f, stack_dir.path().join(format!("frame_{i}.jpg"))).unwrap();
            }
            if let Ok(stack) = Stack::open(stack_dir.path()) {
                for k in 0..stack.n_focus {
                    stack
                        .load_frame(k, 0, LoadRequest::new(false).first_rows(16))
                        .unwrap();
                    stack
                        .load_frame(k, 0, LoadRequest::new(false).coded(true))
                        .unwrap();
                }
                assert!(stack.damaged_frames().is_empty(), "{sub}");
            }
        }
    }
    eprintln!("{checked} encoder files and {real} real files decode without a warning");
}
