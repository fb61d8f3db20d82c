//! A plain focus stack (one aperture): its steps fed to the curve tracker a few at a time, in
//! one pass over the tracker's state, and their colours gathered once their source stands.

use rayon::prelude::*;

use crate::align::{reference_row, Resampler};
use crate::all_in_focus::{gather_colour, HeldColour};
use crate::buffers;
use crate::focus_measure::SampleGrid;
use crate::image::{Plane, RgbImage};
use crate::peak::CurveTracker;

use super::dual::FIT_HALF;

/// One step of a plain focus stack (one aperture), as [`plain_steps_pass`] feeds it.
pub(super) struct PlainStep {
    pub(super) k: usize,
    /// The frame's focus measure, in its own geometry.
    pub(super) measure: Plane,
    pub(super) colour: Option<RgbImage>,
    /// Into the reference geometry (None: used as it is): the colour's, at every pixel.
    pub(super) sampler: Option<Resampler>,
    /// The measure's, on the measure's grid (None: the colour's, or used as it is).
    pub(super) grid_sampler: Option<Resampler>,
    /// The aperture's weight.
    pub(super) weight: f32,
}

/// One pass of a plain focus stack's `steps` (consecutive, in order) over the rows of the
/// curve tracker: per row, each step's measure row in the reference geometry feeds the
/// tracker while the row's state is in cache. A pixel's source frame is the step of its
/// curve's peak, the tracker's `best_k` (with one aperture the frame index k·m + a is k; a
/// curve that never rises above −∞ or NaN keeps step 0, as every pixel starts). Its colour
/// is gathered later ([`gather_colour`]), once the source has stood for a while. The same
/// state as feeding the steps one pass each.
pub(super) fn plain_steps_pass(steps: &[PlainStep], tracker: &mut CurveTracker<FIT_HALF>) {
    let w = tracker.width;
    #[derive(Default)]
    struct Scratch {
        warped: Vec<f32>,
        warp: Vec<f32>,
        values: Vec<f32>,
        peaked: Vec<bool>,
    }
    tracker
        .par_rows()
        .enumerate()
        .for_each_init(Scratch::default, |s, (y, mut curve)| {
            let Scratch {
                warped,
                warp,
                values,
                peaked,
            } = s;
            for st in steps {
                let sampler = st.grid_sampler.as_ref().or(st.sampler.as_ref());
                let row = reference_row(&st.measure, sampler, y, warped, warp);
                // The weight is 1 for the widest aperture (the thesis's 1/a), and 1 · v is v
                // to the bit: the row as it is.
                let row = if st.weight == 1.0 {
                    row
                } else {
                    values.clear();
                    values.extend(row.iter().map(|&v| st.weight * v));
                    &values[..]
                };
                peaked.resize(w, false);
                curve.step_row(row, peaked);
            }
        });
    for _ in steps {
        tracker.finish_step();
    }
}

/// Steps of a plain focus stack whose colour is held after their pass before it is
/// gathered: a pixel whose curve peaks anew within them takes the later step's colour
/// without gathering the earlier one. Each held step costs a frame's colour (72 MB at 24 MP);
/// 4 rather than 2 gathers fewer colours that a later peak overwrites, and 8 are no better
/// (docs/performance.md#colour-gather).
pub(super) const HELD_STEPS: usize = 4;

/// Steps of a plain focus stack fed to the tracker in one pass over its state.
pub(super) const STEPS_PER_PASS: usize = 4;

/// Feeds a plain focus stack's steps: [`STEPS_PER_PASS`] a pass (see [`plain_steps_pass`]), their colours
/// held for [`HELD_STEPS`] and then gathered ([`gather_colour`]).
pub(super) struct PlainFeed {
    /// The first steps of a pass, waiting for the rest.
    pending: Vec<PlainStep>,
    held: std::collections::VecDeque<HeldColour>,
}

impl PlainFeed {
    pub(super) fn new() -> Self {
        PlainFeed {
            pending: Vec::with_capacity(STEPS_PER_PASS),
            held: std::collections::VecDeque::with_capacity(HELD_STEPS + STEPS_PER_PASS),
        }
    }

    /// Feeds `step`; `last`: the stack's last step, after which every colour is gathered.
    pub(super) fn push(
        &mut self,
        step: PlainStep,
        last: bool,
        tracker: &mut CurveTracker<FIT_HALF>,
        aif: &mut RgbImage,
        grid: SampleGrid,
    ) {
        if self.pending.len() + 1 < STEPS_PER_PASS && !last {
            self.pending.push(step);
            return;
        }
        let mut steps = std::mem::take(&mut self.pending);
        steps.push(step);
        plain_steps_pass(&steps, tracker);
        for st in steps {
            buffers::give_f32(st.measure.data);
            self.held.push_back(HeldColour {
                k: st.k,
                colour: st.colour,
                lumas: Vec::new(),
                sampler: st.sampler,
            });
        }
        let keep = if last { 0 } else { HELD_STEPS };
        while self.held.len() > keep {
            let h = self.held.pop_front().expect("a held step");
            gather_colour(&h, aif, None, &tracker.best_k, 1, grid);
            h.give_back();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::Similarity;
    use crate::test_rng::Lcg;

    /// The plain feed (steps in pairs, colours gathered HELD_STEPS later) leaves the same
    /// tracker, colours and source frames as a plain per-pixel reference that feeds one step
    /// at a time and samples a pixel's colour at each new peak, with and without a warp, for
    /// step counts that leave a pair short, NaN and −∞ measures included; on the full grid
    /// and on coarser ones (a pixel's source is its block's point's, its colour its own).
    #[test]
    fn the_plain_feed_equals_one_step_at_a_time() {
        let (w, h) = (23, 17);
        for (n, stride) in [
            (1, 1),
            (2, 1),
            (4, 1),
            (5, 1),
            (7, 1),
            (9, 1),
            (5, 2),
            (9, 3),
        ] {
            let grid = SampleGrid::new(w, h, stride);
            let (gw, gh) = (grid.cols(), grid.rows());
            let mut rng = Lcg(5 + n as u64);
            let make = |rng: &mut Lcg| -> Vec<PlainStep> {
                (0..n)
                    .map(|k| {
                        let measure = (0..gw * gh)
                            .map(|_| match (rng.next() * 30.0) as u32 {
                                0 => f32::NAN,
                                1 => f32::NEG_INFINITY,
                                _ => (rng.next() * 5.0).floor(),
                            })
                            .collect();
                        let colour = (0..3 * w * h).map(|_| (rng.next() * 255.0) as u8).collect();
                        let s = Similarity {
                            scale: 1.0 + 0.01 * k as f64,
                            tx: 0.3 * k as f64,
                            ty: -0.2,
                        };
                        let warped = k % 3 != 1;
                        PlainStep {
                            k,
                            measure: Plane::from_vec(gw, gh, measure),
                            colour: Some(RgbImage::from_vec(w, h, colour)),
                            sampler: warped.then(|| Resampler::new(w, h, &s)),
                            grid_sampler: (warped && stride > 1)
                                .then(|| Resampler::new(gw, gh, &s.on_grid(&grid))),
                            weight: 0.5 + k as f32,
                        }
                    })
                    .collect()
            };
            let steps = make(&mut rng);
            // The reference: per step, the measure warped point by point, the per-point
            // tracker update, and at each new peak (and everywhere at step 0) the source
            // and the bilinear colour of the pixels of the point's block.
            let mut t1 = CurveTracker::<FIT_HALF>::new(gw, gh);
            let mut a1 = RgbImage::new(w, h);
            let mut s1 = vec![u32::MAX; w * h];
            for st in &steps {
                let measure_sampler = st.grid_sampler.as_ref().or(st.sampler.as_ref());
                let warped: Vec<f32> = (0..gw * gh)
                    .map(|i| {
                        let v = match measure_sampler {
                            Some(sm) => sm.sample(&st.measure, i % gw, i / gw),
                            None => st.measure.data[i],
                        };
                        st.weight * v
                    })
                    .collect();
                let mut peaked = vec![st.k == 0; gw * gh];
                t1.update(&Plane::from_vec(gw, gh, warped), |i| peaked[i] = true);
                let rgb = st.colour.as_ref().unwrap();
                for i in (0..w * h).filter(|&i| peaked[grid.index(i % w, i / w)]) {
                    s1[i] = st.k as u32;
                    let (x, y) = (i % w, i / w);
                    let c = match &st.sampler {
                        Some(sm) => sm.sample_rgb(rgb, x, y),
                        None => rgb.data[3 * i..3 * i + 3].try_into().unwrap(),
                    };
                    a1.data[3 * i..3 * i + 3].copy_from_slice(&c);
                }
            }
            let mut t2 = CurveTracker::<FIT_HALF>::new(gw, gh);
            let mut a2 = RgbImage::new(w, h);
            let mut feed = PlainFeed::new();
            for st in make(&mut Lcg(5 + n as u64)) {
                let last = st.k + 1 == n;
                feed.push(st, last, &mut t2, &mut a2, grid);
            }
            assert!(feed.pending.is_empty() && feed.held.is_empty());
            let bits = |v: &[f32]| {
                v.iter()
                    .map(|&x| crate::simd::value_bits(x))
                    .collect::<Vec<_>>()
            };
            let flat = |v: &[[f32; FIT_HALF]]| bits(&v.concat());
            let what = format!("{n} steps, stride {stride}");
            assert_eq!((t1.steps_seen, t2.steps_seen), (n, n));
            assert_eq!(t1.best_k, t2.best_k);
            assert_eq!(bits(&t1.best), bits(&t2.best));
            assert_eq!(bits(&t1.sum), bits(&t2.sum));
            assert_eq!(flat(&t1.before), flat(&t2.before));
            assert_eq!(flat(&t1.after), flat(&t2.after));
            assert_eq!(flat(&t1.recent), flat(&t2.recent));
            // The source frames are the curves' peaks, each pixel its block's.
            let mut s2 = vec![0u32; w * h];
            grid.expand_into(&t2.best_k, &mut s2);
            assert_eq!(s1, s2, "{what}: source frames");
            assert_eq!(a1.data, a2.data, "{what}: colours");
            // Every pixel has a source, the step of its peak wherever the curve has one
            // above −∞.
            assert!(s1.iter().all(|&k| (k as usize) < n));
            for i in 0..w * h {
                let g = grid.index(i % w, i / w);
                if t1.best[g] > f32::NEG_INFINITY {
                    assert_eq!(s1[i], t1.best_k[g], "{what}: pixel {i}");
                }
            }
        }
    }
}
