//! Shift-and-add refocusing: on a synthetic light field with known disparity (the slice at
//! that disparity must reproduce the centre view), and on the HCI "antinous" scene (sign
//! convention, whole conversion, and re-opening the result as a Stack).

use std::path::PathBuf;

use dualbracket_core::{LoadRequest, RgbImage};
use dualbracket_io::lightfield::{refocus_views, view_file_name};
use dualbracket_io::write::write_png_rgb8;
use dualbracket_io::{
    decode_frame, lightfield_to_stack, read_pfm, read_tiff_f32, LightFieldOptions, Stack,
    StackOrigin,
};

fn texture(y: f64, x: f64) -> [f64; 3] {
    let a = 128.0 + 60.0 * (0.31 * x + 0.23 * y).sin() + 40.0 * (0.17 * x - 0.41 * y).cos();
    let b = 128.0 + 80.0 * (0.27 * x - 0.19 * y).sin();
    let c = 128.0 + 70.0 * (0.13 * x + 0.37 * y).cos();
    [a, b, c]
}

/// A fronto-parallel textured plane at disparity `d`: the scene point at centre-view
/// position p appears in view (r, c) at p − ((r − 4)·d, (c − 4)·d) (HCI's convention, so
/// shifting view (r, c) by +((r − 4)·d, (c − 4)·d) realigns it).
fn synthetic_views(w: usize, h: usize, d: f64) -> Vec<RgbImage> {
    let mut views = Vec::new();
    for v in 0..81 {
        let (r, c) = ((v / 9) as f64 - 4.0, (v % 9) as f64 - 4.0);
        let mut img = RgbImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let t = texture(y as f64 + r * d, x as f64 + c * d);
                for ch in 0..3 {
                    img.data[3 * (y * w + x) + ch] = t[ch].round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        views.push(img);
    }
    views
}

/// Mean absolute difference over the interior (a `margin`-pixel border excluded).
fn interior_mad(a: &RgbImage, b: &RgbImage, margin: usize) -> f64 {
    let (w, h) = (a.width, a.height);
    let mut s = 0.0;
    let mut n = 0usize;
    for y in margin..h - margin {
        for x in margin..w - margin {
            for ch in 0..3 {
                let i = 3 * (y * w + x) + ch;
                s += (a.data[i] as f64 - b.data[i] as f64).abs();
                n += 1;
            }
        }
    }
    s / n as f64
}

#[test]
fn slice_at_true_disparity_equals_centre_view() {
    let (w, h) = (48, 40);
    for &d in &[1.0, -1.0, 0.5] {
        let views = synthetic_views(w, h, d);
        let centre = &views[40];
        let radii = [f64::INFINITY, 3.0, 1.0];
        let at_d = refocus_views(&views, 9, d, &radii);
        let margin = (4.0 * d.abs()).ceil() as usize + 1;
        for (a, img) in at_d.iter().enumerate() {
            let e = interior_mad(img, centre, margin);
            // Integer shifts are exact up to 8-bit rounding; half-pixel shifts interpolate a
            // smooth texture.
            let tol = if d.fract() == 0.0 { 0.6 } else { 2.5 };
            assert!(e < tol, "d = {d}, aperture {a}: MAD {e}");
        }
        // A wrong disparity blurs the wide aperture (and more than the narrow one).
        let off = refocus_views(&views, 9, d + 1.0, &radii);
        let e_wide = interior_mad(&off[0], centre, 10);
        let e_narrow = interior_mad(&off[2], centre, 10);
        assert!(e_wide > 5.0, "d = {d}: wrong-slice MAD {e_wide}");
        assert!(e_narrow < e_wide, "{e_narrow} vs {e_wide}");
    }
}

#[test]
fn synthetic_light_field_to_stack() {
    let tmp = tempfile::tempdir().unwrap();
    let lf = tmp.path().join("lf");
    let out = tmp.path().join("stack");
    std::fs::create_dir_all(&lf).unwrap();
    let (w, h) = (32, 24);
    let views = synthetic_views(w, h, 1.0);
    for (v, img) in views.iter().enumerate() {
        write_png_rgb8(&lf.join(view_file_name(v / 9, v % 9, 9)), img).unwrap();
    }
    let opts = LightFieldOptions {
        n_slices: 5,
        disparity_range: Some((-1.0, 1.0)),
        ..Default::default()
    };
    let sum = lightfield_to_stack(&lf, &out, &opts).unwrap();
    assert_eq!(sum.slice_disparity, vec![1.0, 0.5, 0.0, -0.5, -1.0]);
    assert_eq!(sum.views_per_aperture, vec![81, 29, 13, 5]);
    assert!(!sum.has_ground_truth);
    let s = Stack::open(&out).unwrap();
    assert_eq!(s.origin, StackOrigin::Manifest);
    assert_eq!((s.n_focus, s.n_apertures, s.width, s.height), (5, 4, w, h));
    let gt = s.ground_truth.clone().unwrap();
    assert_eq!(gt.slice_disparity.unwrap().len(), 5);
    // Slice 0 is at disparity 1: sharp, equal to the centre view.
    let f0 = s
        .load_frame(0, 0, LoadRequest::new(true))
        .unwrap()
        .rgb
        .unwrap();
    assert!(interior_mad(&f0, &views[40], 5) < 0.6);
    let sharp = decode_frame(&s.resolve("gt_sharp.png").unwrap(), LoadRequest::new(true))
        .unwrap()
        .frame;
    assert_eq!(sharp.rgb.unwrap(), views[40]);
}

#[test]
fn bad_options_and_missing_views() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("o");
    let e = lightfield_to_stack(tmp.path(), &out, &LightFieldOptions::default()).unwrap_err();
    assert!(e.to_string().contains("input_Cam000.png"), "{e}");
    let bad = LightFieldOptions {
        aperture_radii: vec![1.0, 2.0],
        ..Default::default()
    };
    assert!(lightfield_to_stack(tmp.path(), &out, &bad).is_err());
    let bad = LightFieldOptions {
        n_slices: 1,
        ..Default::default()
    };
    assert!(lightfield_to_stack(tmp.path(), &out, &bad).is_err());
}

fn hci_dir() -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/hci-antinous-lightfield");
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("note: {} absent, test skipped", d.display());
        None
    }
}

#[test]
fn hci_refocus_sign() {
    let Some(dir) = hci_dir() else { return };
    let views: Vec<RgbImage> = (0..81)
        .map(|v| {
            decode_frame(
                &dir.join(view_file_name(v / 9, v % 9, 9)),
                LoadRequest::new(true),
            )
            .unwrap()
            .frame
            .rgb
            .unwrap()
        })
        .collect();
    let gt = read_pfm(&dir.join("gt_disp_lowres.pfm")).unwrap();
    let centre = &views[40];
    for &d in &[-2.0f64, 1.5] {
        let plus = refocus_views(&views, 9, d, &[f64::INFINITY]);
        let minus = refocus_views(&views, 9, -d, &[f64::INFINITY]);
        let (mut ep, mut em, mut n) = (0.0, 0.0, 0usize);
        for y in 20..492 {
            for x in 20..492 {
                if (gt.at(x, y) as f64 - d).abs() < 0.1 {
                    for ch in 0..3 {
                        let i = 3 * (y * 512 + x) + ch;
                        ep += (plus[0].data[i] as f64 - centre.data[i] as f64).abs();
                        em += (minus[0].data[i] as f64 - centre.data[i] as f64).abs();
                    }
                    n += 1;
                }
            }
        }
        assert!(n > 500, "too few GT pixels near {d}: {n}");
        let (ep, em) = (ep / (3 * n) as f64, em / (3 * n) as f64);
        eprintln!("d = {d}: MAD vs centre {ep:.2} (this sign) vs {em:.2} (opposite), {n} px");
        assert!(ep < 0.6 * em, "refocus sign looks wrong: {ep} vs {em}");
    }
}

#[test]
fn hci_to_stack_and_back() {
    let Some(dir) = hci_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let sum = lightfield_to_stack(&dir, tmp.path(), &LightFieldOptions::default()).unwrap();
    assert!(sum.has_ground_truth);
    let sd = &sum.slice_disparity;
    assert_eq!(sd.len(), 10);
    assert!(sd[0] > 2.6 && sd[9] < -3.1, "{sd:?}");
    let s = Stack::open(tmp.path()).unwrap();
    assert_eq!(
        (s.n_focus, s.n_apertures, s.width, s.height),
        (10, 4, 512, 512)
    );
    let gt = s.ground_truth.clone().unwrap();
    let fi = read_tiff_f32(&s.resolve(gt.focus_index.as_deref().unwrap()).unwrap()).unwrap();
    let disp = read_tiff_f32(&s.resolve(gt.disparity.as_deref().unwrap()).unwrap()).unwrap();
    let (lo, hi) = fi
        .data
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    assert!(lo > -1e-3 && hi < 9.0 + 1e-3, "{lo} .. {hi}");
    // Largest disparity (nearest) ↔ index 0.
    let i_max = (0..disp.len())
        .max_by(|&a, &b| disp.data[a].total_cmp(&disp.data[b]))
        .unwrap();
    assert!(fi.data[i_max].abs() < 1e-3);
}
