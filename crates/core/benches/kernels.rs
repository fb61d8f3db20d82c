//! Per-kernel timings on one 720 × 480 frame (a 600D movie-mode frame, the bench's base
//! case): `cargo bench -p dualbracket-core`. The inputs are synthetic: a textured luma, a
//! noisy two-level depth map with 5 % of its pixels to fill, and a two-colour guide; the
//! median also runs on a smooth two-plane scene, closer to a measured map.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dualbracket_core::testing::{
    box_mean, edge_aware_fill, fold_aperture_row, laplace_inpaint, rof_chambolle, rof_weighted,
    warp, weighted_median, CurveTracker, Resampler, StepRegistration,
};
use dualbracket_core::{
    downscale, focus_measure, AlignParams, EdgeAwareParams, InpaintParams, Luma, MedianParams,
    Operator, Plane, RgbImage, RofParams, Similarity,
};

const W: usize = 720;
const H: usize = 480;

/// A reproducible value in [0, 1) per index.
fn noise(i: usize, seed: u64) -> f32 {
    let mut x = (i as u64 ^ seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)).wrapping_add(1);
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51_afd7_ed55_8ccd);
    x ^= x >> 33;
    (x >> 40) as f32 / (1u64 << 24) as f32
}

fn luma() -> Plane {
    Plane::from_vec(W, H, (0..W * H).map(|i| 0.3 + 0.4 * noise(i, 1)).collect())
}

/// Depth 5 on the left half, 20 on the right, plus noise; the guide follows the halves.
fn depth_and_guide() -> (Plane, RgbImage, Vec<bool>) {
    let depth = (0..W * H)
        .map(|i| if i % W < W / 2 { 5.0 } else { 20.0 } + noise(i, 2) - 0.5)
        .collect();
    let mut guide = RgbImage::new(W, H);
    for i in 0..W * H {
        let base = if i % W < W / 2 { 60.0 } else { 180.0 };
        for c in 0..3 {
            guide.data[3 * i + c] = (base + 20.0 * noise(3 * i + c, 3)) as u8;
        }
    }
    let unreliable = (0..W * H).map(|i| noise(i, 4) < 0.05).collect();
    (Plane::from_vec(W, H, depth), guide, unreliable)
}

/// Two slanted planes (depth 4..12 on the left third, 18..26 beyond it) with ±0.05 noise,
/// and a guide shading smoothly within each plane.
fn smooth_scene() -> (Plane, RgbImage) {
    let edge = W / 3;
    let depth = (0..W * H)
        .map(|i| {
            let (x, y) = ((i % W) as f32, (i / W) as f32);
            let base = if i % W < edge {
                4.0 + 8.0 * y / H as f32
            } else {
                18.0 + 8.0 * x / W as f32
            };
            base + 0.1 * (noise(i, 5) - 0.5)
        })
        .collect();
    let mut guide = RgbImage::new(W, H);
    for i in 0..W * H {
        let (x, y) = ((i % W) as f32, (i / W) as f32);
        let (base, slope) = if i % W < edge {
            (50.0, 0.05)
        } else {
            (170.0, -0.04)
        };
        for c in 0..3 {
            let v = base + slope * (x + y) + 10.0 * c as f32 + 3.0 * noise(3 * i + c, 6);
            guide.data[3 * i + c] = v.clamp(0.0, 255.0) as u8;
        }
    }
    (Plane::from_vec(W, H, depth), guide)
}

fn kernels(c: &mut Criterion) {
    let y = luma();
    let frame_luma = Luma::Plane(y.clone());
    let radius = dualbracket_core::auto_radius(W, H);
    c.bench_function("focus measure LAPM r3 720x480", |b| {
        // The output goes back to the pool as in the pipeline, so that the figure is the
        // kernel's, not the page faults of a fresh plane per call.
        b.iter(|| {
            let f = focus_measure(black_box(&frame_luma), Operator::ModifiedLaplacian, radius);
            dualbracket_core::buffers::give_f32(f.data)
        })
    });
    let (_, guide, _) = depth_and_guide();
    let all_rows = vec![true; H];
    c.bench_function("colour response 720x480", |b| {
        b.iter(|| {
            dualbracket_core::testing::colour_response(black_box(&guide), H, 1.1, 1, &all_rows)
        })
    });
    c.bench_function("box mean r3 720x480", |b| {
        b.iter(|| dualbracket_core::buffers::give_f32(box_mean(black_box(&y), radius).data))
    });
    // The running-sum path of wide windows (24 MP frames use r = 25), on a 3000×2000 tile
    // of the luma repeated.
    let big = Plane::from_vec(
        3000,
        2000,
        (0..3000 * 2000)
            .map(|i| y.data[(i / 3000 % H) * W + i % 3000 % W])
            .collect(),
    );
    c.bench_function("box mean r25 3000x2000", |b| {
        b.iter(|| dualbracket_core::buffers::give_f32(box_mean(black_box(&big), 25).data))
    });
    let s = Similarity {
        scale: 1.004,
        tx: 0.7,
        ty: -0.3,
    };
    c.bench_function("warp (similarity) 720x480", |b| {
        b.iter(|| warp(black_box(&y), &s))
    });
    // The focus pass's warp of a measure into the reference geometry, row by row into
    // reused buffers (the last step of the demo's breathing shrinks the frame by ~7 %).
    let shrink = Similarity {
        scale: 0.93,
        tx: 0.0,
        ty: 0.0,
    };
    for (name, sim) in [("0.93", shrink), ("1.004", s)] {
        let sampler = Resampler::new(W, H, &sim);
        let (mut row, mut scratch) = (vec![0f32; W], Vec::new());
        c.bench_function(
            &format!("measure rows warped (scale {name}) 720x480"),
            |b| {
                b.iter(|| {
                    for yy in 0..H {
                        sampler.row(black_box(&y), yy, &mut scratch, &mut row);
                    }
                    row[0]
                })
            },
        );
    }
    // One focus step's registration as the pipeline runs it: the narrowest aperture's luma at
    // half size (360 x 240), against step 0 and the previous step.
    let small = downscale(&frame_luma, 1);
    let moved = downscale(&Luma::Plane(warp(&y, &s)), 1);
    c.bench_function("step registration 360x240", |b| {
        b.iter(|| {
            let mut reg = StepRegistration::new(None, AlignParams::default());
            reg.push(small.clone());
            reg.push(black_box(moved.clone()))
        })
    });
    let f = focus_measure(&frame_luma, Operator::ModifiedLaplacian, radius);
    // One aperture's measure folded into the step state, row by row on one thread.
    let (mut comb, mut ap_best, mut ap_k) =
        (vec![0f32; W * H], vec![0f32; W * H], vec![0u16; W * H]);
    let (mut step_best, mut step_a) = (vec![0f32; W * H], vec![0u16; W * H]);
    c.bench_function("aperture fold 720x480", |b| {
        b.iter(|| {
            for (y, row) in f.data.chunks(W).enumerate() {
                let r = y * W..(y + 1) * W;
                fold_aperture_row(
                    black_box(row),
                    0.5,
                    3,
                    1,
                    &mut comb[r.clone()],
                    &mut ap_best[r.clone()],
                    &mut ap_k[r.clone()],
                    &mut step_best[r.clone()],
                    &mut step_a[r],
                );
            }
        })
    });
    let mut tracker = CurveTracker::<2>::new(W, H);
    c.bench_function("curve tracker update 720x480", |b| {
        b.iter(|| tracker.update_parallel(black_box(&f)))
    });

    let (depth, guide, unreliable) = depth_and_guide();
    let reliable: Vec<bool> = unreliable.iter().map(|&u| !u).collect();
    c.bench_function("edge-aware median 720x480", |b| {
        b.iter(|| {
            weighted_median(
                black_box(&depth),
                &reliable,
                &guide,
                &MedianParams::for_focus_radius(radius),
            )
        })
    });
    // A depth map like a measured one: two slanted planes meeting at an occluding edge,
    // with a little noise, under a guide whose colour varies smoothly within each surface.
    // (Sorting and selection costs depend on the values: on pure noise they differ.)
    let (scene_depth, scene_guide) = smooth_scene();
    c.bench_function("edge-aware median 720x480 (smooth scene)", |b| {
        b.iter(|| {
            weighted_median(
                black_box(&scene_depth),
                &reliable,
                &scene_guide,
                &MedianParams::for_focus_radius(radius),
            )
        })
    });
    let confidence: Vec<f32> = unreliable
        .iter()
        .map(|&u| if u { 0.0 } else { 1.0 })
        .collect();
    c.bench_function("edge-aware fill 5% 720x480", |b| {
        b.iter(|| {
            edge_aware_fill(
                black_box(&depth),
                &confidence,
                &guide,
                &EdgeAwareParams::default(),
            )
        })
    });
    c.bench_function("Laplace inpaint 5% 720x480", |b| {
        b.iter(|| laplace_inpaint(black_box(&depth), &unreliable, &InpaintParams::default()))
    });
    let rof = RofParams {
        lambda: 0.5,
        tau: 0.25,
        tolerance: 1e-3,
        max_iterations: 1000,
    };
    c.bench_function("ROF Chambolle 720x480", |b| {
        b.iter(|| rof_chambolle(black_box(&depth), &rof))
    });
    let weights: Vec<f32> = (0..W * H).map(|i| 0.25 + 3.75 * noise(i, 5)).collect();
    c.bench_function("ROF weighted Chambolle-Pock 720x480", |b| {
        b.iter(|| rof_weighted(black_box(&depth), &weights, &rof))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(std::time::Duration::from_secs(3));
    targets = kernels
}
criterion_main!(benches);
