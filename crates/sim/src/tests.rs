//! Tests against known answers: the thin-lens PSF, focus selection, seams, occlusion,
//! breathing, determinism and the files of a written stack.

use std::path::PathBuf;

use dualbracket_core::{optics, LoadRequest};

use crate::camera::{EffectsConfig, SimConfig};
use crate::render::{
    render_region, render_region_reference, DiscKernel, PreparedScene, Rect, Source,
};
use crate::rng::Rng;
use crate::scene::{Geometry, Material, Sample, SceneKind, Shape};
use crate::stack::{write_stack, MANIFEST};

/// A sensor crop at the 600D's pixel pitch, optics only.
fn ideal(width: usize, height: usize, n_focus: usize, n_apertures: usize) -> SimConfig {
    SimConfig {
        effects: EffectsConfig::ideal(),
        ..SimConfig::cropped(width, height, n_focus, n_apertures)
    }
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dualbracket-sim-{}-{}", name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
#[ignore]
fn default_stack_timing() {
    let dir = temp_dir("default");
    let s = write_stack(&dir, &SimConfig::default(), None).unwrap();
    eprintln!(
        "default stack: {} frames in {:.2} s",
        s.frames.len(),
        s.seconds
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn point_scene(config: &SimConfig, z: f64, px: isize, py: isize) -> PreparedScene {
    PreparedScene::with_pixels(config, |x, y| Sample {
        rgb: if (x, y) == (px, py) {
            [1.0; 3]
        } else {
            [0.0; 3]
        },
        depth_m: z,
        low_texture: false,
    })
    .unwrap()
}

/// Radial second moment of the luma of `img` about its centroid, and the total.
fn second_moment(img: &crate::render::LinearImage) -> (f64, f64) {
    let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for y in 0..img.height {
        for x in 0..img.width {
            let v = img.luma(x, y) as f64;
            s += v;
            sx += v * x as f64;
            sy += v * y as f64;
        }
    }
    let (cx, cy) = (sx / s, sy / s);
    let mut m2 = 0.0;
    for y in 0..img.height {
        for x in 0..img.width {
            let v = img.luma(x, y) as f64;
            m2 += v * ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2));
        }
    }
    (m2 / s, s)
}

/// Second moment of the discrete disc ⊛ tent kernel, computed independently of
/// [`DiscKernel`]: Σ_i i² tent(i − p) = p² + φ(p) with φ(t) = frac(t)(1 − frac(t)), so
/// E[r²] = D²/8 + 2·E_disc[φ(p_x)] (midpoint rule over θ with p_x = r sin θ).
fn exact_kernel_moment(d: f64) -> f64 {
    let r = 0.5 * d;
    let n = 200_000;
    let mut e = 0.0;
    for k in 0..n {
        let t = -std::f64::consts::FRAC_PI_2 + (k as f64 + 0.5) * std::f64::consts::PI / n as f64;
        let x = r * t.sin();
        let f = x - x.floor();
        // Marginal density of p_x: 2√(r² − x²)/(π r²) dx = (2/π) cos² θ dθ.
        e += f * (1.0 - f) * t.cos().powi(2);
    }
    d * d / 8.0 + 2.0 * e * (2.0 / std::f64::consts::PI) * std::f64::consts::PI / n as f64
}

fn kernel_moment(k: &DiscKernel) -> (f64, f64) {
    let (w, h, dense) = k.dense();
    let (mut s, mut m2) = (0.0, 0.0);
    for y in 0..h {
        for x in 0..w {
            let v = dense[y * w + x] as f64;
            let (dx, dy) = (x as f64 - k.reach_x as f64, y as f64 - k.reach_y as f64);
            s += v;
            m2 += v * (dx * dx + dy * dy);
        }
    }
    (m2 / s, s)
}

#[test]
fn kernel_second_moment_is_disc_plus_tent() {
    let mut table = Vec::new();
    for step in 0..=60 {
        let d = step as f64 * 0.25;
        let k = DiscKernel::new(d);
        let (m2, total) = kernel_moment(&k);
        assert!((total - 1.0).abs() < 1e-5, "D {d}: sum {total}");
        let exact = exact_kernel_moment(d);
        assert!(
            (m2 - exact).abs() < 1e-4 * exact.max(0.1),
            "D {d}: E[r²] {m2:.6} but disc ⊛ tent has {exact:.6}"
        );
        if d <= 2.0 {
            // Every p_x lies in (−1, 1): E[r²] = 4D/(3π) exactly, linear from the delta.
            let lin = 4.0 * d / (3.0 * std::f64::consts::PI);
            assert!(
                (m2 - lin).abs() < 1e-4 * lin.max(0.1),
                "D {d}: {m2} vs {lin}"
            );
        } else {
            // Disc variance D²/16 and tent 1/6 per axis (φ averages 1/6 once D ≳ 2).
            let want = d * d / 8.0 + 1.0 / 3.0;
            assert!(
                (m2 - want).abs() < 0.02 * want,
                "D {d}: E[r²] {m2:.4} want {want:.4}"
            );
        }
        if step % 4 == 0 || step == 5 || step == 9 {
            table.push(format!(
                "D {d:>5.2}: {m2:.4} (D²/8 + 1/3 = {:.4})",
                d * d / 8.0 + 1.0 / 3.0
            ));
        }
    }
    eprintln!("{}", table.join("\n"));
}

#[test]
fn kernel_weights_match_brute_force_integration() {
    // w(i, j) = ∫ disc(p) tent(i − p_x) tent(j − p_y) dp / area on a fine sub-sample grid.
    for &d in &[0.4, 1.0, 1.7, 2.9, 4.3, 7.5] {
        let k = DiscKernel::new(d);
        let r = 0.5 * d;
        let n = 1200;
        let reach = (r + 1.0).ceil() as isize;
        let side = (2 * reach + 1) as usize;
        let mut w = vec![0.0f64; side * side];
        let mut inside = 0.0;
        for a in 0..n {
            for b in 0..n {
                let px = -r + (a as f64 + 0.5) * d / n as f64;
                let py = -r + (b as f64 + 0.5) * d / n as f64;
                if px * px + py * py > r * r {
                    continue;
                }
                inside += 1.0;
                for j in -reach..=reach {
                    let ty = (1.0 - (j as f64 - py).abs()).max(0.0);
                    if ty == 0.0 {
                        continue;
                    }
                    for i in -reach..=reach {
                        let tx = (1.0 - (i as f64 - px).abs()).max(0.0);
                        w[((j + reach) as usize) * side + (i + reach) as usize] += tx * ty;
                    }
                }
            }
        }
        let mut worst = 0.0f64;
        for j in -reach..=reach {
            for i in -reach..=reach {
                let want = w[((j + reach) as usize) * side + (i + reach) as usize] / inside;
                worst = worst.max((k.weight(i, j) as f64 - want).abs());
            }
        }
        assert!(worst < 2e-4, "D {d}: max weight error {worst}");
    }
}

#[test]
fn kernel_is_continuous_and_monotone_in_the_diameter() {
    // From the delta the weights move smoothly: no jumps as rows or taps appear, the
    // centre falls and the (1, 0) neighbour rises monotonically, ∝ D at first.
    let dd = 0.01;
    let mut prev = DiscKernel::new(0.0);
    let mut steepest = 0.0f64;
    for step in 1..=1500 {
        let d = step as f64 * dd;
        let k = DiscKernel::new(d);
        let reach = k.reach_x.max(k.reach_y);
        let mut change = 0.0f32;
        for j in -reach..=reach {
            for i in -reach..=reach {
                change = change.max((k.weight(i, j) - prev.weight(i, j)).abs());
            }
        }
        // The steepest weight is the centre's at D = 0: 1 − 4D/(3π) + O(D²).
        assert!(
            change as f64 <= 0.43 * dd,
            "D {d}: weights jumped by {change}"
        );
        steepest = steepest.max(change as f64 / dd);
        if d <= 3.0 {
            assert!(k.weight(0, 0) < prev.weight(0, 0), "D {d}: centre rose");
        }
        if d <= 1.5 {
            assert!(k.weight(1, 0) > prev.weight(1, 0), "D {d}: neighbour fell");
        }
        prev = k;
    }
    let w10 = DiscKernel::new(0.02).weight(1, 0) as f64;
    let want = 0.02 / (3.0 * std::f64::consts::PI);
    assert!(
        (w10 - want).abs() < 0.02 * want,
        "w(1, 0) = {w10}, want ≈ D/(3π) = {want}"
    );
    eprintln!("steepest weight change {steepest:.3} per px of D");
}

#[test]
fn point_spread_matches_thin_lens_diameter() {
    // A single bright pixel on a fronto-parallel plane at 0.3 m; the focus sweeps past it.
    let config = ideal(64, 64, 8, 2);
    let z = 0.3;
    let p = point_scene(&config, z, 32, 32);
    let mut checked = 0;
    for k in 0..8 {
        for a in 0..2 {
            let d = optics::blur_diameter_px(
                0.018,
                p.f_numbers[a],
                z,
                p.focus_distances_m[k],
                config.camera.sensor_width_m(),
                64,
            );
            let img = p.render_frame_linear(k, a);
            let (m2, total) = second_moment(&img);
            assert!((total - 1.0).abs() < 1e-3, "energy {total}");
            // The layer's diameter differs from the plane's by at most LAYER_STEP_PX / 2.
            let want = exact_kernel_moment(d);
            let slope = if d < 2.0 { 0.43 } else { d / 4.0 };
            assert!(
                (m2 - want).abs() < 0.05 * slope + 1e-3 * want,
                "k {k} a {a}: D {d:.3}: E[r²] {m2:.4} want {want:.4}"
            );
            if d >= 2.0 {
                let want = d * d / 8.0 + 1.0 / 3.0;
                assert!(
                    (m2 - want).abs() < 0.03 * want,
                    "k {k} a {a}: D {d:.3}: E[r²] {m2:.4} want {want:.4}"
                );
                checked += 1;
            } else if d < 0.5 {
                assert!(img.luma(32, 32) > 0.75, "D {d:.3} is not a near-delta");
            }
            // Support: the lit pixels of the centre row span about D + 2 (the tent).
            let lit = (0..64).filter(|&x| img.luma(x, 32) > 1e-6).count() as f64;
            assert!(
                lit >= d && lit <= d + 3.0,
                "k {k} a {a}: {lit} px lit for D {d:.2}"
            );
        }
    }
    assert!(checked >= 4, "only {checked} frames with D ≥ 2");
}

#[test]
fn disc_kernel_limits() {
    let zero = DiscKernel::new(0.0);
    assert_eq!(zero.dense(), (1, 1, vec![1.0]));
    let small = DiscKernel::new(0.3);
    let (w, h, dense) = small.dense();
    assert_eq!((w, h), (3, 3));
    assert!((dense.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    assert!(dense[4] > 0.85 && dense[4] < 0.9, "{}", dense[4]);
    let big = DiscKernel::new(12.7);
    let (w, h, dense) = big.dense();
    assert_eq!((w, h), (15, 15));
    assert!((dense.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    // The interior is flat (a pillbox), the rim tapers over about two pixels.
    let c = 7;
    let centre = dense[c * w + c];
    assert!((dense[c * w + c - 4] - centre).abs() < 1e-7);
    assert!(dense[c * w] > 0.0 && dense[c * w] < 0.5 * centre);
    assert!(dense[c * w + 1] > dense[c * w] && dense[c * w + 1] < centre);
    assert_eq!(dense[0], 0.0);
    // Per row: a run and a few edge taps, not O(D) taps.
    let taps_per_row = big.taps.len() as f64 / big.rows.len() as f64;
    assert!(taps_per_row <= 4.0, "{taps_per_row} taps per row");
    for r in &big.rows {
        for &(dx, _) in &big.taps[r.t0..r.t1] {
            assert!(dx > r.n);
        }
    }
}

fn random_source(
    rng: &mut Rng,
    w: usize,
    h: usize,
    layer_of: impl Fn(usize, usize, &mut Rng) -> u16,
) -> (Vec<[f32; 3]>, Vec<u16>) {
    let mut rgb = Vec::new();
    let mut layer = Vec::new();
    for y in 0..h {
        for x in 0..w {
            rgb.push([
                rng.uniform() as f32,
                rng.uniform() as f32,
                rng.uniform() as f32,
            ]);
            layer.push(layer_of(x, y, rng));
        }
    }
    (rgb, layer)
}

#[test]
fn tiled_compositor_matches_reference() {
    let mut rng = Rng::new(42);
    for case in 0..6 {
        let (w, h) = (47, 39);
        let (rgb, layer) = if case % 2 == 0 {
            // Scattered layers, including ones far apart (normalised path) and adjacent.
            random_source(&mut rng, w, h, |_, _, r| {
                [0u16, 3, 4, 25][(r.uniform() * 4.0) as usize]
            })
        } else {
            // Two depths split by a slanted edge, and a near blob.
            random_source(&mut rng, w, h, |x, y, _| {
                if (x as f64 - 20.0).powi(2) + (y as f64 - 20.0).powi(2) < 30.0 {
                    25
                } else if x + y / 3 < 22 {
                    0
                } else {
                    4
                }
            })
        };
        let n_layers = 26;
        let kernels: Vec<DiscKernel> = (0..n_layers)
            .map(|_| DiscKernel::new(rng.range(0.0, 9.0)))
            .collect();
        let src = Source {
            ext_width: w,
            ext_height: h,
            rgb: &rgb,
            layer: &layer,
            n_layers,
            continuity: 10,
        };
        let region = Rect {
            x0: 3,
            y0: 2,
            w: 40,
            h: 35,
        };
        let fast = render_region(&src, &kernels, region, 8);
        let slow = render_region_reference(&src, &kernels, region);
        let err = fast
            .iter()
            .zip(&slow)
            .flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs()))
            .fold(0.0f32, f32::max);
        assert!(err < 2e-4, "case {case}: max |fast − reference| = {err}");
        // And one tile covering everything gives the same picture.
        let whole = render_region(&src, &kernels, region, 64);
        let err2 = fast
            .iter()
            .zip(&whole)
            .flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs()))
            .fold(0.0f32, f32::max);
        assert!(err2 < 2e-4, "case {case}: tiles vs one tile {err2}");
    }
}

/// The thesis focus measure summed over the frame: gray-level variance in a 3×3 window,
/// then a 3×3 mean (interior pixels only, so no border rule is needed).
fn gray_level_variance(img: &crate::render::LinearImage) -> f64 {
    let (w, h) = (img.width, img.height);
    let mut f = vec![0.0f64; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let v: Vec<f64> = (0..9)
                .map(|i| img.luma(x + i % 3 - 1, y + i / 3 - 1) as f64)
                .collect();
            let m = v.iter().sum::<f64>() / 9.0;
            f[y * w + x] = v.iter().map(|a| (a - m).powi(2)).sum();
        }
    }
    let mut total = 0.0;
    for y in 4..h - 4 {
        for x in 4..w - 4 {
            for i in 0..9 {
                total += f[(y + i / 3 - 1) * w + x + i % 3 - 1] / 9.0;
            }
        }
    }
    total
}

#[test]
fn sharpest_frame_is_the_nearest_focus_step() {
    // The default fine bracket: 34 steps, ~0.34 px of blur each at f/3.5. With the
    // disc ⊛ tent PSF the measure has no flat top, so even a plane 0.3 steps from a focus
    // step picks that step, and the curve falls on both sides of it.
    let base = ideal(96, 64, 34, 1);
    let n = base.bracket.n_focus;
    let s = base.focus_distances_m();
    for &t in &[0.0, 5.3, 12.8, 17.2, 20.0, 26.7, 30.35, 33.0] {
        let z = optics::index_to_distance_m(t, &s);
        let config = SimConfig {
            scene: SceneKind::Fronto { depth_m: z },
            ..base.clone()
        };
        let p = PreparedScene::new(&config).unwrap();
        let nearest = (0..n)
            .min_by(|&a, &b| {
                let da = (1.0 / p.focus_distances_m[a] - 1.0 / z).abs();
                let db = (1.0 / p.focus_distances_m[b] - 1.0 / z).abs();
                da.total_cmp(&db)
            })
            .unwrap();
        let ks: Vec<usize> = (nearest.saturating_sub(3)..(nearest + 4).min(n)).collect();
        let f: Vec<f64> = ks
            .iter()
            .map(|&k| gray_level_variance(&p.render_frame_linear(k, 0)))
            .collect();
        let best = ks[(0..ks.len())
            .max_by(|&a, &b| f[a].total_cmp(&f[b]))
            .unwrap()];
        assert_eq!(best, nearest, "t = {t}: steps {ks:?} measures {f:?}");
        // Strictly unimodal around the peak: no ties, no plateau.
        for w in 0..ks.len() - 1 {
            let (a, b) = (f[w], f[w + 1]);
            if ks[w + 1] <= nearest {
                assert!(
                    b > a * 1.001,
                    "t = {t}: flat or falling before the peak {f:?}"
                );
            } else {
                assert!(
                    a > b * 1.001,
                    "t = {t}: flat or rising after the peak {f:?}"
                );
            }
        }
        // And the measure really falls off away from focus.
        let far_k = if nearest < n / 2 { n - 1 } else { 0 };
        let far = gray_level_variance(&p.render_frame_linear(far_k, 0));
        assert!(far < 0.5 * f[ks.iter().position(|&k| k == nearest).unwrap()]);
    }
}

#[test]
fn constant_slanted_plane_has_no_seams() {
    let colour = [0.6f32, 0.3, 0.8];
    let mut g = Geometry::default();
    // Inverse depth linear in the row: 0.3 m to 3 m, so hundreds of layer boundaries.
    // (Steep, because the crop sees Y/f within ±0.055.)
    g.push(
        Shape::plane([0.0, 27.0, 1.833], 1.0),
        Material::Constant(colour),
    );
    let config = SimConfig {
        effects: EffectsConfig {
            breathing_factor: 1.0,
            ..EffectsConfig::ideal()
        },
        ..SimConfig::cropped(96, 64, 6, 3)
    };
    let p = PreparedScene::with_geometry(&config, &g).unwrap();
    assert!(p.layers.count > 50, "{} layers", p.layers.count);
    for k in 0..6 {
        for a in 0..3 {
            let img = p.render_frame_linear(k, a);
            for c in &img.data {
                for ch in 0..3 {
                    // The compositor's float residue (~1e-4, larger in the margin) through the
                    // windowed-sinc breathing resampler (Σ|w| ≈ 1.5-2 in 2D); 0.13/255.
                    assert!(
                        (c[ch] - colour[ch]).abs() < 5e-4,
                        "frame ({k}, {a}): {c:?} != {colour:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn occluding_square_in_focus_has_a_sharp_edge() {
    let config = ideal(96, 64, 6, 1);
    let focus = config.focus_distances_m();
    let z_near = focus[1];
    let (fg, bg) = (0.9f32, 0.2f32);
    let p = PreparedScene::with_pixels(&config, |x, y| {
        let inside = (32..64).contains(&x) && (16..48).contains(&y);
        Sample {
            rgb: [if inside { fg } else { bg }; 3],
            depth_m: if inside { z_near } else { 3.0 },
            low_texture: false,
        }
    })
    .unwrap();
    let row = |img: &crate::render::LinearImage| -> Vec<f32> {
        (0..96).map(|x| img.luma(x, 32)).collect()
    };
    // Focused on the square: the edge between x = 31 and 32 is a step, and the square does
    // not bleed into the (blurred, uniform) background.
    let near = row(&p.render_frame_linear(1, 0));
    assert!(
        (near[32] - fg).abs() < 0.02 && (near[31] - bg).abs() < 0.02,
        "{:?}",
        &near[26..38]
    );
    for x in 0..31 {
        assert!((near[x] - bg).abs() < 0.01, "halo at x = {x}: {}", near[x]);
    }
    // Focused behind it: the same edge is spread over about the blur diameter.
    let d = optics::blur_diameter_px(
        0.018,
        3.5,
        z_near,
        focus[5],
        config.camera.sensor_width_m(),
        96,
    );
    assert!(d > 4.0, "{d}");
    let far = row(&p.render_frame_linear(5, 0));
    let r = (d / 2.0).floor() as usize;
    // The blurred square spreads over the background up to its blur radius.
    assert!(far[32 - r + 1] > bg + 0.05, "{:?}", &far[20..40]);
    assert!((far[32 - r - 2] - bg).abs() < 0.01, "{:?}", &far[20..40]);
    let near_step = (near[32] - near[31]).abs();
    assert!(near_step > 0.95 * (fg - bg));
}

#[test]
fn breathing_magnification_is_thin_lens() {
    let c = SimConfig::default();
    let s = c.focus_distances_m();
    let m = c.magnifications();
    let v = |u: f64| 1.0 / (1.0 / 0.018 - 1.0 / u);
    for k in 0..s.len() {
        assert!((m[k] - v(s[k]) / v(s[0])).abs() < 1e-12);
    }
    assert_eq!(m[0], 1.0);
    assert!(m[33] < 0.94 && m[33] > 0.92, "{}", m[33]);
    let off = SimConfig {
        effects: EffectsConfig {
            breathing_factor: 0.0,
            ..EffectsConfig::default()
        },
        ..SimConfig::default()
    };
    assert!(off.magnifications().iter().all(|&x| x == 1.0));
    // Half the factor: half the deviation.
    let half = SimConfig {
        effects: EffectsConfig {
            breathing_factor: 0.5,
            ..EffectsConfig::default()
        },
        ..SimConfig::default()
    };
    let mh = half.magnifications();
    assert!((mh[20] - 1.0 - 0.5 * (m[20] - 1.0)).abs() < 1e-12);
}

#[test]
fn breathing_shrinks_the_picture_about_the_centre() {
    // A bright pixel off centre moves towards the centre by the magnification.
    let mut config = SimConfig {
        effects: EffectsConfig::ideal(),
        ..SimConfig::small(96, 64, 1, 1)
    };
    config.effects.breathing_factor = 1.0;
    config.bracket.near_focus_m = 0.2;
    config.bracket.far_focus_m = Some(0.2); // every step focused alike
    config.bracket.n_focus = 1;
    let p = point_scene(&config, 0.2, 80, 10);
    let img = p.render_frame_linear(0, 0);
    assert!(img.luma(80, 10) > 0.99);
    // Now a bracket whose last step breathes: focus 0.2 → 3 m, point at 3 m.
    config.bracket.far_focus_m = Some(3.0);
    config.bracket.n_focus = 2;
    let p = point_scene(&config, 3.0, 80, 10);
    let m = p.magnification[1];
    let img = p.render_frame_linear(1, 0);
    let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for y in 0..64 {
        for x in 0..96 {
            let v = img.luma(x, y) as f64;
            s += v;
            sx += v * (x as f64 + 0.5);
            sy += v * (y as f64 + 0.5);
        }
    }
    let (cx, cy) = (sx / s, sy / s);
    let (wx, wy) = (48.0 + (80.5 - 48.0) * m, 32.0 + (10.5 - 32.0) * m);
    // Bilinear resampling of one pixel leaves a sub-pixel phase error in the centroid.
    assert!(
        (cx - wx).abs() < 0.15 && (cy - wy).abs() < 0.15,
        "({cx}, {cy}) vs ({wx}, {wy})"
    );
    assert!(
        (cx - 80.5).abs() > 1.5 && (cy - 10.5).abs() > 1.0,
        "the point did not move"
    );
}

#[test]
fn same_seed_same_bytes() {
    let config = SimConfig::small(64, 48, 3, 2);
    let a = PreparedScene::new(&config).unwrap();
    let b = PreparedScene::new(&config).unwrap();
    assert_eq!(a.render_frame(1, 1), b.render_frame(1, 1));
    assert_eq!(a.scene.reference_sharp(), b.scene.reference_sharp());
    let c = PreparedScene::new(&SimConfig { seed: 2, ..config }).unwrap();
    assert_ne!(a.render_frame(1, 1), c.render_frame(1, 1));
    assert_ne!(a.scene.reference_sharp(), c.scene.reference_sharp());
}

#[test]
fn noise_and_gain_have_the_configured_size() {
    let mut config = SimConfig::small(96, 64, 2, 1);
    config.effects.breathing_factor = 0.0;
    config.effects.exposure_jitter = 0.0;
    let p = PreparedScene::new(&config).unwrap();
    let lin = p.render_frame_linear(0, 0);
    let img = p.render_frame(0, 0);
    let (mut s2, mut n) = (0.0, 0.0);
    for (i, c) in lin.data.iter().enumerate() {
        for ch in 0..3 {
            let v = c[ch] as f64;
            if v > 0.05 && v < 0.95 {
                let e = img.data[3 * i + ch] as f64 / 255.0 - v;
                // Expected variance: read² + shot²·v + quantisation 1/(12·255²).
                s2 += e * e / (0.005f64.powi(2) + 1e-4 * v + 1.0 / (12.0 * 65025.0));
                n += 1.0;
            }
        }
    }
    let ratio = s2 / n;
    assert!(
        (ratio - 1.0).abs() < 0.1,
        "normalised noise variance {ratio}"
    );
}

fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[1..4], b"PNG");
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    (be(16), be(20))
}

#[test]
fn written_stack_is_complete_and_consistent() {
    for lossless in [false, true] {
        let dir = temp_dir(if lossless { "png" } else { "jpg" });
        let mut config = SimConfig::small(96, 64, 5, 3);
        config.effects.lossless = lossless;
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let progress = |_: usize, total: usize| {
            assert_eq!(total, 15);
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        };
        let summary = write_stack(&dir, &config, Some(&progress)).unwrap();
        assert_eq!(calls.into_inner(), 15);
        let text = std::fs::read_to_string(dir.join(MANIFEST)).unwrap();
        let m = dualbracket_io::Manifest::from_json(&text).unwrap();
        let files: Vec<&String> = m.frames.iter().map(|f| &f.file).collect();
        assert_eq!(files, summary.frames.iter().collect::<Vec<_>>());
        assert_eq!(m.frames.len(), 15);
        assert_eq!(m.focal_length_mm, Some(18.0));
        assert_eq!(m.sensor_width_mm, Some(22.3));
        let focus = config.focus_distances_m();
        for f in &m.frames {
            let bytes = std::fs::read(dir.join(&f.file)).unwrap();
            if lossless {
                assert!(f.file.ends_with(".png"));
                assert_eq!(png_size(&bytes), (96, 64));
            } else {
                assert!(f.file.ends_with(".jpg"));
                assert_eq!(&bytes[..2], &[0xFF, 0xD8]);
            }
            assert_eq!(
                f.file,
                format!(
                    "f{:02}_a{:02}.{}",
                    f.focus_index,
                    f.aperture_index,
                    if lossless { "png" } else { "jpg" }
                )
            );
            assert!((f.focus_distance_m.unwrap() - focus[f.focus_index]).abs() < 1e-12);
            assert_eq!(f.f_number, Some(config.bracket.f_numbers[f.aperture_index]));
            let t = f.exposure_time_s.unwrap();
            assert!((t - (1.0 / 80.0) * (f.f_number.unwrap() / 3.5).powi(2)).abs() < 1e-12);
            assert_eq!(f.iso, Some(100.0));
        }
        let gt = m.ground_truth.as_ref().unwrap();
        let mags = gt.magnification.as_ref().unwrap();
        assert_eq!(mags.len(), 5);
        for (a, b) in mags.iter().zip(config.magnifications()) {
            assert!((a - b).abs() < 1e-12);
        }
        for name in [gt.sharp.as_ref().unwrap(), gt.low_texture.as_ref().unwrap()] {
            assert_eq!(png_size(&std::fs::read(dir.join(name)).unwrap()), (96, 64));
        }
        for name in [
            gt.depth_m.as_ref().unwrap(),
            gt.focus_index.as_ref().unwrap(),
        ] {
            let len = std::fs::metadata(dir.join(name)).unwrap().len();
            assert!(
                len >= 96 * 64 * 4 && len < 96 * 64 * 4 + 4096,
                "{name}: {len} bytes"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn written_jpeg_decodes_back_to_the_render() {
    let dir = temp_dir("decode");
    let config = SimConfig::small(96, 64, 4, 2);
    assert!(!config.effects.lossless);
    write_stack(&dir, &config, None).unwrap();
    let p = PreparedScene::new(&config).unwrap();
    for (k, a) in [(0, 0), (2, 1), (3, 0)] {
        let path = dir.join(crate::stack::frame_file_name(k, a, false));
        let frame = dualbracket_io::decode::decode_frame(&path, LoadRequest::new(true))
            .unwrap()
            .frame;
        let want = p.render_frame(k, a);
        let rgb = frame.rgb.as_ref().expect("asked for RGB");
        assert_eq!((rgb.width, rgb.height), (96, 64));
        assert_eq!(
            (frame.luma.plane().width, frame.luma.plane().height),
            (96, 64)
        );
        let n = want.data.len() as f64;
        let mae = rgb
            .data
            .iter()
            .zip(&want.data)
            .map(|(&x, &y)| (x as f64 - y as f64).abs())
            .sum::<f64>()
            / n;
        // Breathing frames keep their full detail (no resampling blur), so JPEG loses a
        // little more of them.
        assert!(
            mae < 3.5,
            "frame ({k}, {a}): RGB mean abs error {mae:.2}/255"
        );
        let luma_mae = (0..96 * 64)
            .map(|i| {
                let c = &want.data[3 * i..3 * i + 3];
                let y = (0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64) / 255.0;
                (frame.luma.plane().data[i] as f64 - y).abs()
            })
            .sum::<f64>()
            / (96.0 * 64.0);
        assert!(
            luma_mae < 3.0 / 255.0,
            "frame ({k}, {a}): luma error {luma_mae}"
        );
        eprintln!(
            "frame ({k}, {a}): JPEG error RGB {mae:.2}/255, luma {:.2}/255",
            luma_mae * 255.0
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn focus_index_ground_truth_follows_depth() {
    let config = SimConfig {
        scene: SceneKind::Plane,
        ..SimConfig::small(96, 64, 9, 1)
    };
    let p = PreparedScene::new(&config).unwrap();
    let depth = p.scene.reference_depth_m();
    let index = crate::stack::focus_index_map(&p);
    for i in (0..depth.len()).step_by(97) {
        let want = optics::distance_to_index(depth.data[i] as f64, &p.focus_distances_m);
        assert!((index.data[i] as f64 - want).abs() < 1e-5);
        let back = optics::index_to_distance_m(index.data[i] as f64, &p.focus_distances_m);
        assert!((back - depth.data[i] as f64).abs() < 1e-4 * back);
    }
}

#[test]
#[ignore]
fn default_frame_timing_breakdown() {
    let t = std::time::Instant::now();
    let p = PreparedScene::new(&SimConfig::default()).unwrap();
    eprintln!(
        "prepare {:.2} s, {} layers, margin {}",
        t.elapsed().as_secs_f64(),
        p.layers.count,
        p.scene.margin
    );
    let frames = [(0, 0), (10, 0), (20, 0), (33, 0), (5, 5), (33, 9)];
    let t = std::time::Instant::now();
    for &(k, a) in &frames {
        let _ = p.render_frame_linear(k, a);
    }
    let lin = t.elapsed().as_secs_f64() / frames.len() as f64;
    let t = std::time::Instant::now();
    let mut img = None;
    for &(k, a) in &frames {
        img = Some(p.render_frame(k, a));
    }
    let full = t.elapsed().as_secs_f64() / frames.len() as f64;
    let dir = temp_dir("enc");
    std::fs::create_dir_all(&dir).unwrap();
    let t = std::time::Instant::now();
    for _ in 0..6 {
        dualbracket_io::write::write_jpeg_rgb8(&dir.join("x.jpg"), img.as_ref().unwrap(), 95)
            .unwrap();
    }
    let enc = t.elapsed().as_secs_f64() / 6.0;
    eprintln!("per frame: optics {lin:.3} s, with noise {full:.3} s, jpeg write {enc:.3} s");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[ignore]
fn print_kernel_rows() {
    for d in [3.0, 12.7, 25.0] {
        let k = DiscKernel::new(d);
        eprintln!("D {d}: {} rows, {} taps", k.rows.len(), k.taps.len());
        for r in &k.rows {
            eprintln!(
                "  dy {:>3} n {:>2} wc {:.5} taps {:?}",
                r.dy,
                r.n,
                r.wc,
                &k.taps[r.t0..r.t1]
            );
        }
    }
}

/// Writes the default desk's sharp image and a few frames to $TMPDIR/dualbracket-sim-view.
#[test]
#[ignore]
fn dump_scene_images() {
    let dir = std::env::temp_dir().join("dualbracket-sim-view");
    std::fs::create_dir_all(&dir).unwrap();
    for kind in ["desk", "plane", "steps"] {
        let config = SimConfig {
            scene: SceneKind::from_name(kind).unwrap(),
            ..SimConfig::default()
        };
        let p = PreparedScene::new(&config).unwrap();
        dualbracket_io::write::write_png_rgb8(
            &dir.join(format!("{kind}_sharp.png")),
            &p.scene.reference_sharp(),
        )
        .unwrap();
        if kind == "desk" {
            for k in [0, 12, 33] {
                dualbracket_io::write::write_png_rgb8(
                    &dir.join(format!("{kind}_f{k:02}.png")),
                    &p.render_frame(k, 0),
                )
                .unwrap();
            }
        }
    }
}

/// Per pixel of `scene`'s sharp reference image away from depth edges: 3×3 luma standard
/// deviation over the 3×3 mean, with the pixel's depth and low-texture flag.
fn local_contrast(scene: &crate::scene::Scene) -> Vec<(f64, f64, bool)> {
    let sharp = scene.reference_sharp();
    let depth = scene.reference_depth_m();
    let low = scene.reference_low_texture();
    let (w, h) = (sharp.width, sharp.height);
    let luma = |x: usize, y: usize| {
        let i = 3 * (y * w + x);
        let d = &sharp.data;
        0.299 * d[i] as f64 + 0.587 * d[i + 1] as f64 + 0.114 * d[i + 2] as f64
    };
    let mut out = Vec::new();
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let nb: Vec<(usize, usize)> = (0..9).map(|i| (x + i % 3 - 1, y + i / 3 - 1)).collect();
            let z: Vec<f32> = nb.iter().map(|&(a, b)| depth.at(a, b)).collect();
            let (zmin, zmax) = z
                .iter()
                .fold((f32::MAX, 0.0f32), |(a, b), &v| (a.min(v), b.max(v)));
            if zmax > 1.03 * zmin || nb.iter().any(|&(a, b)| low[b * w + a] != low[y * w + x]) {
                continue;
            }
            let v: Vec<f64> = nb.iter().map(|&(a, b)| luma(a, b)).collect();
            let m = v.iter().sum::<f64>() / 9.0;
            let sd = (v.iter().map(|a| (a - m).powi(2)).sum::<f64>() / 9.0).sqrt();
            out.push((
                sd / m.max(1.0),
                depth.at(x, y) as f64,
                low[y * w + x] == 255,
            ));
        }
    }
    out
}

fn quantiles(mut v: Vec<f64>) -> [f64; 3] {
    v.sort_by(f64::total_cmp);
    let q = |f: f64| v[((v.len() - 1) as f64 * f) as usize];
    [q(0.1), q(0.5), q(0.9)]
}

#[test]
fn textures_have_fine_detail_at_every_depth() {
    for kind in ["desk", "plane", "steps"] {
        let config = SimConfig {
            scene: SceneKind::from_name(kind).unwrap(),
            ..SimConfig::default()
        };
        let g = config.scene.geometry(config.seed);
        let scene = crate::scene::Scene::from_geometry(&config.camera, 0, &g);
        let lc = local_contrast(&scene);
        for (lo, hi) in [(0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 10.0)] {
            let v: Vec<f64> = lc
                .iter()
                .filter(|(_, z, l)| !l && *z >= lo && *z < hi)
                .map(|t| t.0)
                .collect();
            if v.len() < 500 {
                continue;
            }
            let q = quantiles(v);
            eprintln!("{kind} z in [{lo}, {hi}): local contrast 10/50/90 % {q:.3?}");
            // 3×3 contrast of 10–20 % of the mean typically, and hardly anywhere flat.
            assert!(
                q[1] > 0.09 && q[1] < 0.22,
                "{kind} z in [{lo}, {hi}): median local contrast {:.3}",
                q[1]
            );
            assert!(
                q[0] > 0.05,
                "{kind} z in [{lo}, {hi}): 10th percentile {:.3}",
                q[0]
            );
        }
        let lowv: Vec<f64> = lc.iter().filter(|t| t.2).map(|t| t.0).collect();
        if kind == "desk" {
            let q = quantiles(lowv);
            eprintln!("{kind} low-texture: {q:.4?}");
            assert!(q[2] < 0.005, "the low-texture box has contrast {q:?}");
        }
    }
}

/// Relative amplitude of the periodic component of the local 3×3 luma variance at the
/// breathing resampling frequency |1/m − 1| (cycles per output px), the larger of the
/// column-mean and row-mean profiles over the central region.
fn breathing_variance_modulation(img: &crate::render::LinearImage, m: f64) -> (f64, f64) {
    let (w, h) = (img.width, img.height);
    let b = 12;
    let mut var = vec![0.0f64; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let (mut s, mut s2) = (0.0, 0.0);
            for dy in 0..3 {
                for dx in 0..3 {
                    let v = img.luma(x + dx - 1, y + dy - 1) as f64;
                    s += v;
                    s2 += v * v;
                }
            }
            var[y * w + x] = s2 / 9.0 - (s / 9.0) * (s / 9.0);
        }
    }
    let f = (1.0 / m - 1.0).abs();
    let amp = |n: usize, prof: &dyn Fn(usize) -> f64| {
        // Whole periods only.
        let periods = ((n - 2 * b) as f64 * f).floor();
        let len = (periods / f).round() as usize;
        let vals: Vec<f64> = (b..b + len).map(prof).collect();
        let mean = vals.iter().sum::<f64>() / len as f64;
        let (mut c, mut s) = (0.0, 0.0);
        for (i, v) in vals.iter().enumerate() {
            let ph = 2.0 * std::f64::consts::PI * f * (b + i) as f64;
            c += (v - mean) * ph.cos();
            s += (v - mean) * ph.sin();
        }
        let a = 2.0 * (c * c + s * s).sqrt() / len as f64 / mean;
        // Max/min of 8-px block means.
        let blocks: Vec<f64> = vals
            .chunks_exact(8)
            .map(|c| c.iter().sum::<f64>() / 8.0)
            .collect();
        let mx = blocks.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mn = blocks.iter().cloned().fold(f64::INFINITY, f64::min);
        (a, mx / mn)
    };
    let col = amp(w, &|x| (b..h - b).map(|y| var[y * w + x]).sum::<f64>());
    let row = amp(h, &|y| (b..w - b).map(|x| var[y * w + x]).sum::<f64>());
    (col.0.max(row.0), col.1.max(row.1))
}

#[test]
fn breathing_adds_no_periodic_resampling_blur() {
    // An in-focus fronto-parallel plane of fine texture, at a focus step that breathes by
    // 1 − m ≈ 0.05: the local variance must not vary with the resampling phase.
    let mut config = ideal(320, 240, 2, 1);
    config.bracket.near_focus_m = 0.2;
    config.bracket.far_focus_m = Some(3.0);
    config.effects.breathing_factor = 1.0;
    let m_full = config.magnifications()[1];
    config.effects.breathing_factor = 0.05 / (1.0 - m_full);
    let z = config.focus_distances_m()[1];
    // Hash noise averaged over 2×2 sub-samples (as the 2×2 supersampled textures are).
    let tex = |x: isize, y: isize| {
        let mut s = 0.0;
        for (sx, sy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let h = crate::rng::hash(&[7, (2 * x + sx) as u64, (2 * y + sy) as u64]);
            s += (h >> 11) as f64 / (1u64 << 53) as f64;
        }
        0.2 + 0.6 * s / 4.0
    };
    let p = PreparedScene::with_pixels(&config, |x, y| {
        let v = tex(x, y) as f32;
        Sample {
            rgb: [v; 3],
            depth_m: z,
            low_texture: false,
        }
    })
    .unwrap();
    let m = p.magnification[1];
    assert!((1.0 - m - 0.05).abs() < 1e-6, "m = {m}");
    let reference = p.render_frame_linear(0, 0);
    let (a0, r0) = breathing_variance_modulation(&reference, m);
    let img = p.render_frame_linear(1, 0);
    let (a1, r1) = breathing_variance_modulation(&img, m);
    eprintln!(
        "3×3 variance modulation at |1/m − 1|: reference {a0:.4} (blocks max/min {r0:.3}), \
         breathing m = {m:.3}: {a1:.4} (blocks max/min {r1:.3})"
    );
    assert!(a1 < 0.1, "periodic variance modulation {a1:.4}");
}
