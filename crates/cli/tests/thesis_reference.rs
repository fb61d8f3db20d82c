//! The thesis baseline must be exact: on a lossless light-field stack (HCI "antinous" by
//! shift-and-add, 10 focus slices × 4 apertures), `initial_index.tiff` from `--method thesis`
//! must agree with this independent, straightforward implementation of docs/design.md#thesis
//! §3.1–3.4 (luminance, focus measure, peak, fusion; whole focus volume in memory, f64,
//! explicit loops, PNGs read with the png crate) to within 0.05 focus steps on ≥ 99% of the
//! pixels more than 3 px from the border.

mod common;

use common::*;

fn read_png_rgb(path: &std::path::Path) -> (usize, usize, Vec<f64>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    let ch = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        other => panic!("{other:?}"),
    };
    let (w, h) = (info.width as usize, info.height as usize);
    let y = (0..w * h)
        .map(|i| {
            let p = &buf[i * ch..i * ch + 3];
            (0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64) / 255.0
        })
        .collect();
    (w, h, y)
}

fn refl(i: isize, n: usize) -> usize {
    if i < 0 {
        (-i - 1) as usize
    } else if i as usize >= n {
        2 * n - 1 - i as usize
    } else {
        i as usize
    }
}

/// Steps 2: gray-level variance (sum of squared deviations) 3×3, then a 3×3 mean.
fn focus_measure(y: &[f64], w: usize, h: usize) -> Vec<f64> {
    let mut glv = vec![0.0; w * h];
    for r in 0..h {
        for c in 0..w {
            let mut vals = [0.0; 9];
            let mut n = 0;
            for dr in -1..=1 {
                for dc in -1..=1 {
                    vals[n] = y[refl(r as isize + dr, h) * w + refl(c as isize + dc, w)];
                    n += 1;
                }
            }
            let mu = vals.iter().sum::<f64>() / 9.0;
            glv[r * w + c] = vals.iter().map(|v| (v - mu).powi(2)).sum();
        }
    }
    let mut out = vec![0.0; w * h];
    for r in 0..h {
        for c in 0..w {
            let mut s = 0.0;
            for dr in -1..=1 {
                for dc in -1..=1 {
                    s += glv[refl(r as isize + dr, h) * w + refl(c as isize + dc, w)];
                }
            }
            out[r * w + c] = s / 9.0;
        }
    }
    out
}

#[test]
fn thesis_initial_map_matches_an_independent_implementation() {
    let Some(data) = shared_data() else {
        eprintln!("skipped: ../shared/data is absent");
        return;
    };
    let lf = data.join("hci-antinous-lightfield");
    let tmp = tempfile::tempdir().unwrap();
    let stack = tmp.path().join("stack");
    let out = tmp.path().join("out");
    run_ok(&[
        "lightfield",
        s(&lf),
        "--out",
        s(&stack),
        "--slices",
        "10",
        "--radii",
        "all,3,2,1",
    ]);
    run_ok(&["depth", s(&stack), "--out", s(&out), "--method", "thesis"]);
    let (w, h, ours) = read_f32_tiff(&out.join("initial_index.tiff"));

    let (n, m) = (10usize, 4usize);
    // Step 1: luma, normalised to frame (0, 0).
    let mut mean_ref = 0.0;
    // Steps 2–3 with the whole volume held: F[a][k][pixel].
    let mut volume = vec![vec![Vec::new(); n]; m];
    for k in 0..n {
        for a in 0..m {
            let (fw, fh, mut y) = read_png_rgb(&stack.join(format!("f{k:02}_a{a:02}.png")));
            assert_eq!((fw, fh), (w, h));
            let mean = y.iter().sum::<f64>() / y.len() as f64;
            if k == 0 && a == 0 {
                mean_ref = mean;
            }
            let x = mean_ref / mean;
            y.iter_mut().for_each(|v| *v *= x);
            volume[a][k] = focus_measure(&y, w, h);
        }
    }
    let weights: Vec<f64> = (1..=m).map(|a| 1.0 / a as f64).collect();
    let wsum: f64 = weights.iter().sum();
    let (mut agree, mut total) = (0usize, 0usize);
    let mut worst = 0.0f64;
    for r in 3..h - 3 {
        for c in 3..w - 3 {
            let i = r * w + c;
            let mut fused = 0.0;
            for a in 0..m {
                let f: Vec<f64> = (0..n).map(|k| volume[a][k][i]).collect();
                let mut ks = 0;
                for k in 1..n {
                    if f[k] > f[ks] {
                        ks = k;
                    }
                }
                let mut mu = ks as f64;
                if ks > 0 && ks < n - 1 {
                    let (lm, l0, lp) = (
                        (f[ks - 1] + 1e-12).ln(),
                        (f[ks] + 1e-12).ln(),
                        (f[ks + 1] + 1e-12).ln(),
                    );
                    let den = lm - 2.0 * l0 + lp;
                    if den.abs() >= 1e-9 {
                        mu += (lm - lp) / (2.0 * den);
                    }
                }
                fused += weights[a] * mu;
            }
            fused /= wsum;
            let d = (fused - ours[i] as f64).abs();
            worst = worst.max(d);
            agree += (d <= 0.05) as usize;
            total += 1;
        }
    }
    let share = agree as f64 / total as f64;
    eprintln!(
        "thesis reference: {:.4}% of {total} interior pixels within 0.05 steps (worst {worst:.3})",
        100.0 * share
    );
    assert!(share >= 0.99, "only {:.3}% agree", 100.0 * share);
}
