//! The whole pipeline on an in-memory synthetic dual bracketing whose in-focus step is known
//! per region (a Gaussian-blurred noise texture, blur growing with |k − k₀| and with the
//! aperture), independent of the simulator crate (a `TestStack`, the tests' shared source).

use dualbracket_core::testing::{grey, planes_only, TestStack};
use dualbracket_core::{estimate_depth, DepthParams, DualParams, NoProgress, Plane};
use std::sync::atomic::Ordering;

/// The scene: a noise texture in focus at step K_LEFT on the left half and K_RIGHT on the
/// right, blurred by |k − k₀| and the aperture.
struct Scene {
    w: usize,
    h: usize,
    texture: Vec<f32>,
    /// A rectangle (x0, y0, x1, y1) of the texture in focus at its own step instead, with a
    /// 3 px margin: a patch in front of the regions.
    patch: Option<(usize, usize, usize, usize, f32)>,
}

const K_LEFT: f32 = 2.3;
const K_RIGHT: f32 = 6.6;

fn blur(src: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    if sigma < 0.05 {
        return src.to_vec();
    }
    let r = (3.0 * sigma).ceil() as isize;
    let k: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let ks: f32 = k.iter().sum();
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    let mut tmp = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            tmp[y * w + x] = (-r..=r)
                .map(|d| k[(d + r) as usize] * src[y * w + clamp(x as isize + d, w)])
                .sum::<f32>()
                / ks;
        }
    }
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = (-r..=r)
                .map(|d| k[(d + r) as usize] * tmp[clamp(y as isize + d, h) * w + x])
                .sum::<f32>()
                / ks;
        }
    }
    out
}

impl Scene {
    /// Frame (k, a)'s luma.
    fn luma(&self, k: usize, a: usize) -> Vec<f32> {
        let scale = 0.9 / (1.0 + a as f32);
        let left = blur(
            &self.texture,
            self.w,
            self.h,
            scale * (k as f32 - K_LEFT).abs(),
        );
        let right = blur(
            &self.texture,
            self.w,
            self.h,
            scale * (k as f32 - K_RIGHT).abs(),
        );
        // Exposure differs per frame: the normalisation must undo it.
        let gain = 1.0 + 0.05 * ((k * 7 + a * 3) % 5) as f32 / 4.0;
        let patch = self.patch.map(|(x0, y0, x1, y1, kp)| {
            let blurred = blur(&self.texture, self.w, self.h, scale * (k as f32 - kp).abs());
            (
                x0.saturating_sub(3),
                y0.saturating_sub(3),
                x1 + 3,
                y1 + 3,
                blurred,
            )
        });
        (0..self.w * self.h)
            .map(|i| {
                let (x, y) = (i % self.w, i / self.w);
                gain * match &patch {
                    Some((x0, y0, x1, y1, p))
                        if (*x0..*x1).contains(&x) && (*y0..*y1).contains(&y) =>
                    {
                        p[i]
                    }
                    _ if x < self.w / 2 => left[i],
                    _ => right[i],
                }
            })
            .collect()
    }
}

/// The scene as a stack of `n` focus steps × `m` apertures, grey.
fn stack(scene: Scene, n: usize, m: usize) -> TestStack<impl Fn(usize, usize) -> Vec<f32> + Sync> {
    let (w, h) = (scene.w, scene.h);
    TestStack::new(w, h, n, m, move |k, a| scene.luma(k, a)).with_colour(grey)
}

fn source(n: usize, m: usize) -> TestStack<impl Fn(usize, usize) -> Vec<f32> + Sync> {
    stack(scene(), n, m)
}

fn scene() -> Scene {
    let (w, h) = (64, 40);
    let mut s = 99u64;
    let texture = (0..w * h)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            0.2 + 0.6 * ((s >> 40) as f32 / (1u64 << 24) as f32)
        })
        .collect();
    Scene {
        w,
        h,
        texture,
        patch: None,
    }
}

#[test]
fn recovers_the_in_focus_step_of_each_region() {
    for params in [DepthParams::thesis(), DepthParams::default()] {
        recovers_regions(&params);
    }
}

fn recovers_regions(params: &DepthParams) {
    let src = source(10, 3);
    let r = estimate_depth(&src, params, &NoProgress).unwrap();
    for (name, map) in [
        ("initial", &r.initial),
        ("inpainted", &r.inpainted),
        ("final", &r.focus_index),
    ] {
        assert!(map.data.iter().all(|v| v.is_finite()), "{name}: NaN");
        // Region interiors, away from the blur's spill across the middle edge.
        for y in 6..34 {
            for x in (4..20).chain(44..60) {
                let truth = if x < 32 { K_LEFT } else { K_RIGHT };
                let e = (map.at(x, y) - truth).abs();
                assert!(
                    e < 0.6,
                    "{:?} {name} at ({x},{y}): {} vs {truth}",
                    params.method,
                    map.at(x, y)
                );
            }
        }
    }
    // Each frame is read once for depth; the thesis reads the colour of the needed focus
    // steps again for its all-in-focus image, the dual method gathers it in the same pass
    // (and registers each focus step in that pass too, from its narrowest aperture).
    let loads = src.loads.load(Ordering::Relaxed);
    if params.method == dualbracket_core::Method::Dual {
        assert_eq!(loads, 30);
        let a = r.alignment.as_ref().unwrap();
        // Nothing moved: the registration's displacement at the image corners stays below the
        // warping threshold (region-dependent blur changes bias it by a fraction of a pixel),
        // so the frames are left as they are.
        let px = r.alignment_px.unwrap();
        assert!(px < dualbracket_core::MIN_ALIGN_PX, "{px} px: {a:?}");
        assert!(r.rof_report.converged);
        return;
    }
    let mut needed: Vec<usize> = r
        .focus_index
        .data
        .iter()
        .map(|&d| dualbracket_core::testing::source_step(d, 10))
        .collect();
    needed.sort();
    needed.dedup();
    assert!(needed.len() < 10);
    assert_eq!(loads, 30 + 3 * needed.len(), "{loads} loads");
    assert_eq!(r.depth_m, None);
    assert!(r.rof_report.converged);
}

#[test]
fn a_plain_focus_stack_works() {
    let src = source(10, 1);
    // The thesis has no aperture spread to measure with one aperture: everything is credible.
    let r = estimate_depth(&src, &DepthParams::thesis(), &NoProgress).unwrap();
    assert!(r.credibility.data.iter().all(|&c| c == 0.0));
    assert!(r.unreliable.iter().all(|&u| !u));
    let e = (r.focus_index.at(10, 20) - K_LEFT).abs();
    assert!(e < 0.6, "{}", r.focus_index.at(10, 20));
    // The dual method's credibility needs no spread: the textured regions are credible.
    let r = estimate_depth(&src, &DepthParams::default(), &NoProgress).unwrap();
    let credible = r.unreliable.iter().filter(|&&u| !u).count() as f64 / r.unreliable.len() as f64;
    assert!(credible > 0.8, "{credible}");
    assert!(
        (r.focus_index.at(10, 20) - K_LEFT).abs() < 0.6
            && (r.focus_index.at(50, 20) - K_RIGHT).abs() < 0.6
    );
}

/// A source that hands its frames' luma over as 8-bit codes gives the results it gives with
/// luma planes, bit for bit: plain and dual stacks, with and without alignment.
#[test]
fn codes_and_planes_give_the_same_results() {
    for (m, align) in [(1usize, true), (1, false), (3, true)] {
        let src = source(10, m).quantised();
        let params = DepthParams {
            dual: DualParams {
                align,
                ..DualParams::default()
            },
            ..DepthParams::default()
        };
        let coded = estimate_depth(&src, &params, &NoProgress).unwrap();
        let planes = estimate_depth(&planes_only(&src), &params, &NoProgress).unwrap();
        let what = format!("{m} apertures, align {align}");
        // The values that differ in bits, counted (a whole map is too long to print).
        let differ = |a: &Plane, b: &Plane| {
            (a.data.iter().zip(&b.data))
                .filter(|(x, y)| x.to_bits() != y.to_bits())
                .count()
        };
        assert_eq!(differ(&coded.initial, &planes.initial), 0, "{what}");
        assert_eq!(differ(&coded.credibility, &planes.credibility), 0, "{what}");
        assert_eq!(differ(&coded.focus_index, &planes.focus_index), 0, "{what}");
        assert!(
            coded.all_in_focus.data == planes.all_in_focus.data,
            "{what}"
        );
        assert!(coded.source_frame == planes.source_frame, "{what}");
        assert_eq!(coded.exposure_factors, planes.exposure_factors, "{what}");
        assert!(coded.unreliable == planes.unreliable, "{what}");
    }
}

/// The textureless-edge pass gives the same maps bit for bit whether the focus pass kept the
/// widest apertures' responses or the pass decodes those frames again (a zero budget), and
/// only the latter loads frames twice.
#[test]
fn edge_responses_kept_or_read_again_agree() {
    for m in [3usize, 1] {
        let mut scene = scene();
        // A bright flat patch in front, its outline in focus at step 7.5: no texture inside
        // it in any frame nor in the all-in-focus guide.
        let (x0, y0, x1, y1) = (6, 10, 26, 30);
        for y in y0..y1 {
            for x in x0..x1 {
                scene.texture[y * scene.w + x] = 0.95;
            }
        }
        scene.patch = Some((x0, y0, x1, y1, 7.5));
        let src = stack(scene, 10, m);
        // The squared Laplacian and a strict threshold, so that this small patch is
        // unreliable at every aperture count (with the default Tenengrad the wide apertures'
        // curves inside it, fed by its blurred outline, agree well enough to pass): what is
        // tested here is that both ways of measuring the band agree, so there must be one.
        let base = DepthParams {
            credibility_threshold: 0.5,
            dual: DualParams {
                operator: dualbracket_core::Operator::ModifiedLaplacian,
                ..DualParams::default()
            },
            ..DepthParams::default()
        };
        let kept = estimate_depth(&src, &base, &NoProgress).unwrap();
        let loads_kept = src.loads.swap(0, Ordering::Relaxed);
        let again = DepthParams {
            dual: DualParams {
                edge_response_budget: 0,
                ..base.clone().dual
            },
            ..base.clone()
        };
        let read = estimate_depth(&src, &again, &NoProgress).unwrap();
        let loads_read = src.loads.swap(0, Ordering::Relaxed);
        let (ek, er) = (kept.edges.expect("a band"), read.edges.expect("a band"));
        assert!(ek.band > 0 && ek.frames > 0, "{m} apertures: {ek:?}");
        // With three apertures the patch's outline is measured (its own edge kept, the
        // background's dropped); with one its curves are too flat and the band stays as it was.
        assert!(m == 1 || ek.measured > 0 && ek.dropped > 0, "{ek:?}");
        assert_eq!(
            (ek.band, ek.measured, ek.dropped, ek.frames),
            (er.band, er.measured, er.dropped, er.frames)
        );
        assert_eq!(loads_kept, 10 * m, "each frame once");
        assert_eq!(loads_read, 10 * m + ek.frames, "the widest frames again");
        let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&kept.initial), bits(&read.initial), "{m} apertures");
        assert_eq!(bits(&kept.inpainted), bits(&read.inpainted));
        assert_eq!(bits(&kept.focus_index), bits(&read.focus_index));
        assert_eq!(kept.unreliable, read.unreliable);
    }
}

#[test]
fn peak_state_does_not_grow_with_the_number_of_frames() {
    // The memory design: per-aperture state is a fixed number of bytes per pixel.
    use dualbracket_core::testing::PeakTracker;
    let t = PeakTracker::new(64, 40);
    let bytes = t.best.len() * 4
        + t.best_k.len() * 4
        + t.before.len() * 4
        + t.after.len() * 4
        + t.last.len() * 4;
    assert_eq!(bytes, PeakTracker::BYTES_PER_PIXEL * 64 * 40);
    let mut a = PeakTracker::new(8, 8);
    let cap0 = a.best.capacity()
        + a.before.capacity()
        + a.after.capacity()
        + a.last.capacity()
        + a.best_k.capacity();
    for k in 0..200 {
        a.update(&Plane::new(8, 8, k as f32), |_| {});
    }
    let cap1 = a.best.capacity()
        + a.before.capacity()
        + a.after.capacity()
        + a.last.capacity()
        + a.best_k.capacity();
    assert_eq!(cap0, cap1);
}

#[test]
fn rejects_a_single_focus_step() {
    let src = source(1, 2);
    assert!(estimate_depth(&src, &DepthParams::default(), &NoProgress).is_err());
}

/// What [`EarlyOutputs::ready`] hands over before the run ends is what the result then holds:
/// the all-in-focus image and source frames after the pass, the credibility after the fit,
/// the initial map once final, each once, in that order (plain stacks and dual bracketings);
/// shared, not copied, unless the receiver still holds them when the run ends.
#[test]
fn parts_handed_over_early_are_the_result_s() {
    use dualbracket_core::{estimate_depth_with_outputs, EarlyOutputs, Plane, Ready, RgbImage};
    use std::sync::{Arc, Mutex};
    /// What was handed over: copies of the contents, and (with `hold`) the shared parts
    /// themselves, kept past the run.
    #[derive(Default)]
    struct Keep {
        hold: bool,
        parts: Mutex<Vec<(&'static str, Option<RgbImage>, Vec<u32>, Option<Plane>)>>,
        held: Mutex<(Option<Arc<RgbImage>>, Vec<Arc<Plane>>)>,
        /// Where the shared image's and plane's data lie.
        at: Mutex<Vec<usize>>,
    }
    impl EarlyOutputs for Keep {
        fn ready(&self, part: Ready<'_>) {
            let mut held = self.held.lock().unwrap();
            let mut plane = |name: &'static str, c: Arc<Plane>| {
                self.at.lock().unwrap().push(c.data.as_ptr() as usize);
                let kept = (name, None, Vec::new(), Some((*c).clone()));
                if self.hold {
                    held.1.push(c);
                }
                kept
            };
            let kept = match part {
                Ready::Credibility(c) => plane("credibility", c),
                Ready::Initial(c) => plane("initial", c),
                Ready::AllInFocus {
                    image,
                    source_frame,
                } => {
                    self.at.lock().unwrap().push(image.data.as_ptr() as usize);
                    let kept = (
                        "all in focus",
                        Some((*image).clone()),
                        source_frame.to_vec(),
                        None,
                    );
                    if self.hold {
                        held.0 = Some(image);
                    }
                    kept
                }
                _ => return,
            };
            self.parts.lock().unwrap().push(kept);
        }
    }
    for (n, m) in [(6, 1), (6, 3)] {
        for hold in [false, true] {
            let keep = Keep {
                hold,
                ..Keep::default()
            };
            let (src, params) = (source(n, m), DepthParams::default());
            let r = estimate_depth_with_outputs(&src, &params, &NoProgress, &keep).unwrap();
            let parts = keep.parts.into_inner().unwrap();
            let names: Vec<&str> = parts.iter().map(|p| p.0).collect();
            assert_eq!(names, ["all in focus", "credibility", "initial"], "{n}x{m}");
            let aif = parts[0].1.as_ref().unwrap();
            assert_eq!(aif.data, r.all_in_focus.data, "{n}x{m}: all-in-focus");
            assert_eq!(parts[0].2, r.source_frame, "{n}x{m}: source frames");
            let c = parts[1].3.as_ref().unwrap();
            let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(c), bits(&r.credibility), "{n}x{m}: credibility");
            let f = parts[2].3.as_ref().unwrap();
            assert_eq!(bits(f), bits(&r.initial), "{n}x{m}: initial");
            // Parts still held when the run ends are copied into the result; parts let go
            // are the result's own memory, with no copy.
            let own = [
                r.all_in_focus.data.as_ptr() as usize,
                r.credibility.data.as_ptr() as usize,
                r.initial.data.as_ptr() as usize,
            ];
            let at = keep.at.into_inner().unwrap();
            if hold {
                assert!((0..3).all(|i| at[i] != own[i]), "{n}x{m}: copies");
            } else {
                assert_eq!(at, own, "{n}x{m}: the parts handed over, not copies");
            }
            let (image, planes) = keep.held.into_inner().unwrap();
            assert_eq!(image.is_some(), hold);
            assert_eq!(planes.len(), if hold { 2 } else { 0 });
            if let Some(image) = image {
                assert_eq!(image.data, r.all_in_focus.data);
                assert_eq!(bits(&planes[0]), bits(&r.credibility));
                assert_eq!(bits(&planes[1]), bits(&r.initial));
            }
        }
    }
}
