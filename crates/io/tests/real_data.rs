//! Stack::open on the third-party stacks in /work/shared/data (read-only: nothing is
//! written there). Skips with a note when the folder is absent.

use std::path::PathBuf;

use dualbracket_core::{FrameSource, LoadRequest};
use dualbracket_io::{read_exif, read_pfm, Stack, StackOrigin};

fn data_dir(name: &str) -> Option<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data")
        .join(name);
    if d.is_dir() {
        Some(d)
    } else {
        eprintln!("note: {} absent, test skipped", d.display());
        None
    }
}

fn open(name: &str, n: usize, w: usize, h: usize) -> Option<Stack> {
    let dir = data_dir(name)?;
    let s = Stack::open(&dir).unwrap_or_else(|e| panic!("{name}: {e}"));
    for a in &s.assumptions {
        eprintln!("{name}: {a}");
    }
    assert_eq!(s.origin, StackOrigin::Fallback);
    assert_eq!((s.n_focus, s.n_apertures), (n, 1), "{name}");
    assert_eq!(s.size(), (w, h), "{name}");
    assert_eq!(s.frames.len(), n);
    Some(s)
}

#[test]
fn focus_stack_pcb() {
    let Some(s) = open("focus-stack-pcb", 10, 2048, 1536) else {
        return;
    };
    // No focus distances: the order comes from the focus breathing. The image grows from the
    // first file to the last (near focus magnifies), so the stack was shot far → near and is
    // reversed; focus-stack's own depth map of it agrees (the switch's button is the nearest).
    assert!(s
        .assumptions
        .iter()
        .any(|a| a.contains("image grows") && a.contains("reversed")));
    assert_eq!(s.frame(0, 0).unwrap().entry.file, "pcb_009.JPG");
    assert_eq!(s.frame(9, 0).unwrap().entry.file, "pcb_000.JPG");
    let f = s.load(3, 0, LoadRequest::new(false)).unwrap();
    assert_eq!((f.luma.plane().width, f.luma.plane().height), (2048, 1536));
    assert!(f.rgb.is_none());
    let m = f.luma.mean();
    assert!(m > 0.02 && m < 0.98, "mean luma {m}");
}

#[test]
fn phone_balls_sidecar_not_taken_as_metres() {
    let Some(s) = open("phone-balls-unaligned", 10, 1280, 720) else {
        return;
    };
    assert_eq!(s.focus_distances_m, None);
    assert!(s
        .assumptions
        .iter()
        .any(|a| a.contains("focus_distance.txt") && a.contains("not plausible")));
    // Its values fall in file order (shot far → near): the order is reversed, so that focus
    // step 0 is the nearest, and the note says so.
    assert!(s
        .assumptions
        .iter()
        .any(|a| a.contains("far → near") && a.contains("reversed")));
    assert_eq!(s.frame(0, 0).unwrap().entry.file, "09.jpg");
    assert_eq!(s.frame(9, 0).unwrap().entry.file, "00.jpg");
    let f = s.load(9, 0, LoadRequest::new(true)).unwrap();
    let rgb = f.rgb.unwrap();
    assert_eq!((rgb.width, rgb.height), (1280, 720));
}

#[test]
fn pixel5_metres_from_names() {
    let Some(s) = open("pixel5-metric", 5, 4080, 3072) else {
        return;
    };
    let d = s.focus_distances_m.clone().unwrap();
    assert_eq!(d, vec![0.35, 0.50, 0.90, 1.33, 2.21]);
    assert_eq!(s.frame(0, 0).unwrap().entry.file, "image_1_0.35.jpg");
    // EXIF of a Google Pixel: exposure data and focal length are present.
    let e = read_exif(&s.frame(0, 0).unwrap().path).expect("Pixel EXIF");
    eprintln!("pixel5 EXIF: {e:?}");
    assert!(e.f_number.is_some() && e.focal_length_mm.is_some());
    assert!(s.focal_length_mm.is_some());
}

#[test]
fn vdff_sim256_ignores_result_image() {
    let Some(s) = open("vdff-sim256", 30, 256, 256) else {
        return;
    };
    // A simulation without focus breathing: the file order is kept, and the note says why.
    assert_eq!(s.frame(0, 0).unwrap().entry.file, "im_01.png");
    assert_eq!(s.frame(29, 0).unwrap().entry.file, "im_30.png");
    assert!(s
        .assumptions
        .iter()
        .any(|a| a.contains("no focus breathing")));
    assert!(s
        .assumptions
        .iter()
        .any(|a| a.contains("vdff_result_sim.png")));
    let f = s.load(0, 0, LoadRequest::new(false)).unwrap();
    assert_eq!(f.luma.plane().len(), 256 * 256);
}

#[test]
fn pcb_exif() {
    let Some(dir) = data_dir("focus-stack-pcb") else {
        return;
    };
    let e = read_exif(&dir.join("pcb_000.JPG"));
    eprintln!("pcb EXIF: {e:?}");
    assert!(e.is_some());
}

#[test]
fn hci_gt_pfm() {
    let Some(dir) = data_dir("hci-antinous-lightfield") else {
        return;
    };
    let g = read_pfm(&dir.join("gt_disp_lowres.pfm")).unwrap();
    assert_eq!((g.width, g.height), (512, 512));
    let (lo, hi) = g
        .data
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    eprintln!("antinous GT disparity {lo} .. {hi}");
    assert!(lo > -3.5 && lo < -2.5 && hi > 2.3 && hi < 3.0);
}
