//! The joint thin-lens fit (core's `joint_fit`) on rendered pixels: the focus ×
//! aperture surface of a textured plane at a known depth, and of a flat patch beside an edge.

use dualbracket_core::luminance::luma_from_rgb8;
use dualbracket_core::optics;
use dualbracket_core::testing::{joint_fit, kappa_from_f_numbers, track_row, PeakSamples};
use dualbracket_core::{focus_measure, Luma, Operator, Plane};

use crate::rng::Rng;
use crate::{EffectsConfig, PreparedScene, Sample, SimConfig};

const SIZE: usize = 48;
const STEPS: usize = 34;
/// The pipeline's Tenengrad window at 720 × 480 (auto_radius).
const RADIUS: usize = 3;

fn config(f_numbers: &[f64]) -> SimConfig {
    let mut c = SimConfig {
        effects: EffectsConfig::ideal(),
        ..SimConfig::cropped(SIZE, SIZE, STEPS, f_numbers.len())
    };
    c.bracket.f_numbers = f_numbers.to_vec();
    c
}

/// Smooth random grey (bilinear over a 3-px lattice), as photographs are.
fn texture(seed: u64) -> impl Fn(isize, isize) -> f32 {
    let mut rng = Rng::new(seed);
    let n = 64usize;
    let lattice: Vec<f32> = (0..n * n).map(|_| rng.uniform() as f32).collect();
    move |x, y| {
        let (fx, fy) = ((x + 200) as f32 / 3.0, (y + 200) as f32 / 3.0);
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
        let at = |i: usize, j: usize| lattice[(j % n) * n + i % n];
        let top = at(x0, y0) * (1.0 - tx) + at(x0 + 1, y0) * tx;
        let bottom = at(x0, y0 + 1) * (1.0 - tx) + at(x0 + 1, y0 + 1) * tx;
        0.2 + 0.6 * (top * (1.0 - ty) + bottom * ty)
    }
}

/// Pixel (x, y)'s focus curve per aperture: Tenengrad of every rendered frame.
fn surface(prepared: &PreparedScene, x: usize, y: usize) -> Vec<Vec<f32>> {
    let (n, m) = (prepared.n_focus(), prepared.n_apertures());
    (0..m)
        .map(|a| {
            (0..n)
                .map(|k| {
                    let rgb = prepared.render_frame(k, a);
                    let luma = Plane::from_vec(rgb.width, rgb.height, luma_from_rgb8(&rgb.data));
                    let f = focus_measure(&Luma::Plane(luma), Operator::Tenengrad, RADIUS);
                    f.data[y * f.width + x]
                })
                .collect()
        })
        .collect()
}

/// The state the pipeline streams per aperture (peak, its step, the samples beside it), fed
/// step by step as the frames arrive, as the fit reads it.
fn streamed(curves: &[Vec<f32>], kappa: &[f32]) -> Vec<PeakSamples> {
    curves
        .iter()
        .zip(kappa)
        .map(|(c, &kappa)| {
            let (mut best, mut best_k, mut win) = (f32::NEG_INFINITY, [0u16], [[f32::NAN; 3]]);
            for (k, &v) in c.iter().enumerate() {
                if v > best {
                    (best, best_k[0]) = (v, k as u16);
                }
                track_row(k as u16, &[v], &best_k, &mut win);
            }
            PeakSamples {
                k: best_k[0] as f32,
                before: win[0][0],
                peak: best,
                after: win[0][1],
                kappa,
            }
        })
        .collect()
}

#[test]
fn the_joint_fit_recovers_a_rendered_planes_depth_at_every_aperture_count() {
    for f_numbers in [vec![3.5], vec![3.5, 8.0, 22.0], crate::canon_f_numbers(10)] {
        let kappa = kappa_from_f_numbers(Some(&f_numbers), f_numbers.len()).unwrap();
        for (seed, index) in [(1u64, 9.4f64), (2, 17.0), (3, 24.7)] {
            let c = config(&f_numbers);
            let focus = c.focus_distances_m();
            let z = optics::index_to_distance_m(index, &focus);
            let tex = texture(seed);
            let prepared = PreparedScene::with_pixels(&c, |x, y| {
                let v = tex(x, y);
                Sample {
                    rgb: [v; 3],
                    depth_m: z,
                    low_texture: false,
                }
            })
            .unwrap();
            let truth = optics::distance_to_index(z, &prepared.focus_distances_m);
            let curves = surface(&prepared, SIZE / 2, SIZE / 2);
            let fit = joint_fit(&streamed(&curves, &kappa)).expect("a peak");
            assert!(
                (fit.depth as f64 - truth).abs() < 0.15,
                "{} apertures, depth {truth:.2}: fit {fit:?}",
                f_numbers.len()
            );
            // The thin-lens bound holds on the plane's own texture.
            let bests = curves
                .iter()
                .map(|c| c.iter().cloned().fold(0f32, f32::max));
            assert!(amplitude_violation(bests) < 0.05, "{f_numbers:?} {index}");
        }
    }
}

#[test]
fn a_flat_patch_beside_an_edge_breaks_the_thin_lens_bound() {
    // A bright half and a dark half, both plain, at focus step 6; a pixel 5 px into the dark
    // half sees hardly any texture of its own, and the edge's blur, which reaches it as the
    // focus moves to the far end of the bracket, far more at f/3.5 than at f/22.
    let f_numbers = crate::canon_f_numbers(10);
    let c = config(&f_numbers);
    let z = optics::index_to_distance_m(6.0, &c.focus_distances_m());
    // The dark half carries a faint texture of its own (so that its measure is not 0).
    let tex = texture(4);
    let prepared = PreparedScene::with_pixels(&c, |x, y| Sample {
        rgb: [if x < SIZE as isize / 2 - 5 {
            0.8
        } else {
            0.1 + 0.005 * tex(x, y)
        }; 3],
        depth_m: z,
        low_texture: true,
    })
    .unwrap();
    let curves = surface(&prepared, SIZE / 2, SIZE / 2);
    let peak_k = |c: &Vec<f32>| (0..c.len()).max_by(|&a, &b| c[a].total_cmp(&c[b])).unwrap();
    // The widest aperture's curve peaks well away from the edge's depth...
    assert!(peak_k(&curves[0]) >= 12, "{:?}", curves[0]);
    // ... and above the narrowest's.
    let bests = curves
        .iter()
        .map(|c| c.iter().cloned().fold(0f32, f32::max));
    let v = amplitude_violation(bests);
    assert!(v > 0.3, "violation {v}");
}

/// The thin-lens bound on the apertures' peaks (core's `joint_fit` module docs), as a
/// violation in ln F over every pair of apertures (the pipeline's `bound_mask` reads the
/// widest and the narrowest only):
/// max over a < a′ (a wider, by index: 0 = widest) of ln best_a − ln best_a′, at least 0.
/// 0 for a pixel whose every aperture peaks no higher than the narrower ones.
fn amplitude_violation(bests: impl Iterator<Item = f32>) -> f32 {
    // Walk from the narrowest: the smallest peak among the narrower apertures so far.
    let bests: Vec<f32> = bests.collect();
    let mut narrower_min = f32::INFINITY;
    let mut worst = 0f32;
    for &b in bests.iter().rev() {
        if b.is_finite() && b > 0.0 {
            if narrower_min.is_finite() {
                worst = worst.max((b / narrower_min).ln());
            }
            narrower_min = narrower_min.min(b);
        }
    }
    worst
}

#[test]
fn the_peaks_of_narrower_apertures_bound_the_wider() {
    // Thin lens: every narrower aperture peaks at least as high.
    assert_eq!(amplitude_violation([1.0f32, 1.1, 1.2].into_iter()), 0.0);
    assert_eq!(amplitude_violation([1.0f32, 1.0, 1.0].into_iter()), 0.0);
    // A wide aperture 50 % above the narrowest: ln 1.5.
    let v = amplitude_violation([1.5f32, 1.2, 1.0].into_iter());
    assert!((v - 1.5f32.ln()).abs() < 1e-6, "{v}");
    // Only the narrower ones count: the narrowest above a wider one is fine.
    assert_eq!(amplitude_violation([1.0f32, 2.0].into_iter()), 0.0);
    assert_eq!(amplitude_violation([f32::NAN, 1.0].into_iter()), 0.0);
}
