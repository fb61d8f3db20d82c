//! The default method's one pass over the frames. Each frame is measured on the pool's
//! threads ([`FrameMeasure::measure`]) and handed, in focus order, to [`DualPass::consume`]:
//! per focus step the aperture-weighted curve and, per pixel, the luma of the aperture with
//! the largest measure; at the step's last aperture the curve feeds the tracker. Each focus
//! step's narrowest aperture comes first (after the reference frame) and is registered to step
//! 0 at a reduced resolution; its similarity then resamples the measures and lumas of every
//! aperture of the step, and its own colour. [`DualPass::finish`] composes the all-in-focus
//! image and hands over the per-pixel state the fit reads.

use std::time::Instant;

use rayon::prelude::*;

use crate::align::{
    downscale, lens_model_scales, levels_for, reference_row, AlignParams, Resampler, Similarity,
    StepRegistration,
};
use crate::all_in_focus::{compose_row, gather_colour, grey_to_rgb, HeldColour};
use crate::buffers;
use crate::credibility::{breathing_fused_weights, breathing_of};
use crate::focus_measure::{focus_measure_on_grid, magnification_exponent, SampleGrid};
use crate::fusion::{add_row, fold_aperture_row, ApertureWeights};
use crate::image::{Frame, Luma, Plane, RgbImage};
use crate::inspect::FocusSamples;
use crate::joint_fit::{ApertureWindows, WindowRows};
use crate::peak::{CurveRow, CurveTracker};
use crate::source::FrameSource;
use crate::textureless::wide_apertures;

use super::super::edges::{edge_response, StepResponses};
use super::super::plain::{PlainFeed, PlainStep, HELD_STEPS};
use super::super::{DepthParams, WindowScale};
use super::{ALIGN_MAX_WIDTH, FIT_HALF, MIN_ALIGN_PX};

/// Frames from this size (4 MP: a tracker of 144 MB, mapped rather than taken from the heap)
/// build the pass's state on a thread of their own.
const BACKGROUND_MIN_PIXELS: usize = 4_000_000;

/// What the pass takes of a frame, made on the pool's threads.
pub(super) struct Measured {
    /// The focus measure on the sample grid, in the frame's own geometry.
    measure: Plane,
    /// The normalised luma (all apertures but the narrowest).
    luma: Option<Luma>,
    /// The colour (the narrowest aperture).
    colour: Option<RgbImage>,
    /// The frame reduced for registration (the narrowest aperture, when aligning).
    small: Option<Plane>,
    /// Its colour response for the textureless regions' edges (the widest apertures, when
    /// made in the pass).
    response: Option<Plane>,
}

/// The frame-independent settings of the measure, shared by the threads.
pub(super) struct FrameMeasure<'a> {
    params: &'a DepthParams,
    grid: SampleGrid,
    radius: usize,
    size: (usize, usize),
    m: usize,
    /// Registration's pyramid levels (None: not aligning).
    levels: Option<usize>,
    /// The apertures whose colour responses the textureless pass reads, and whether they are
    /// made here.
    edge_wide: Vec<usize>,
    fused_edges: bool,
    /// Every row of the working grid (the responses are made on it), and its factor.
    all_rows: Vec<bool>,
    factor: usize,
}

impl FrameMeasure<'_> {
    fn narrowest(&self, a: usize) -> bool {
        a + 1 == self.m
    }

    /// Whether frame (·, a) is to be decoded in colour.
    pub(super) fn wants_rgb(&self, a: usize) -> bool {
        self.narrowest(a) || self.edge_wide.contains(&a)
    }

    /// Measures frame (·, `a`), its luma at exposure factor `gain`.
    pub(super) fn measure(&self, a: usize, mut fr: Frame, gain: f32) -> Measured {
        let (w, h) = self.size;
        let narrowest = self.narrowest(a);
        let edge = self.fused_edges && self.edge_wide.contains(&a);
        // A frame's luma goes to its measure, its registration (a step's narrowest
        // aperture) and the pixels whose source it becomes, which read it from the codes
        // (no plane of it, 96 MB a frame at 24 MP); a frame without colour whose grey is
        // its step's colour or its edge response has its plane.
        let from_codes =
            matches!(fr.luma, Luma::Codes(_)) && (fr.rgb.is_some() || !(narrowest || edge));
        if !from_codes {
            fr.luma.make_plane();
        }
        let response = edge.then(|| edge_response(&mut fr, h, gain, self.factor, &self.all_rows));
        // Measure in the frame's own geometry; the consumer resamples the (smooth,
        // box-filtered) measure into the reference geometry row by row: resampling the
        // image itself would low-pass it by an amount that varies across the frame and
        // bias the measure. The colour is sampled only where a pixel needs it.
        let operator = self.params.dual.operator;
        let registered = self.levels.filter(|_| narrowest);
        let measure = focus_measure_on_grid(&fr.luma, operator, self.radius, self.grid);
        let small = registered.map(|levels| downscale(&fr.luma, levels));
        // The narrowest aperture carries its colour (its luma follows from it), the
        // others their luma: one plane per frame in flight.
        let (luma, colour) = if narrowest {
            // A source without colour: its grey, at the frame's own exposure like any
            // colour (the exposure factor is applied when the image is composed).
            let rgb = fr.rgb.take().unwrap_or_else(|| {
                let raw = fr
                    .luma
                    .make_plane()
                    .data
                    .iter()
                    .map(|&v| v / gain)
                    .collect();
                grey_to_rgb(&Plane::from_vec(w, h, raw))
            });
            fr.luma.give_back();
            (None, Some(rgb))
        } else {
            if let Some(rgb) = fr.rgb.take() {
                buffers::give_u8(rgb.data);
            }
            (Some(fr.luma), None)
        };
        Measured {
            measure,
            luma,
            colour,
            small,
            response,
        }
    }
}

/// The registration of the focus steps against breathing, as the pass goes.
struct Registration {
    steps: StepRegistration,
    /// Per focus step, its similarity to step 0.
    alignment: Vec<Similarity>,
    /// Per focus step, the similarity its frames were warped by (None: used as they are).
    step_warps: Vec<Option<Similarity>>,
    /// The largest corner displacement so far, px.
    largest_px: f64,
    /// Time spent registering.
    seconds: f64,
    /// The frame's half-diagonal, px, and the pyramid's scale to full resolution.
    corner: f64,
    scale_up: f64,
    /// The current step's resampler (None: its frames are used as they are), and its
    /// measure's on a coarser grid.
    sampler: Option<Resampler>,
    grid_sampler: Option<Resampler>,
}

impl Registration {
    /// Registers the step whose narrowest frame, reduced, is `small`.
    fn push(&mut self, small: Plane, (w, h): (usize, usize), grid: &SampleGrid) {
        let t = Instant::now();
        let s = self.steps.push(small);
        let s = Similarity {
            scale: s.scale,
            tx: s.tx * self.scale_up,
            ty: s.ty * self.scale_up,
        };
        // Resampling low-passes a frame, which itself biases focus measures: a step is only
        // warped when it moves the image corners by at least MIN_ALIGN_PX.
        let px = (s.scale - 1.0).abs() * self.corner + s.tx.hypot(s.ty);
        self.largest_px = self.largest_px.max(px);
        let warped = px >= MIN_ALIGN_PX;
        self.sampler = warped.then(|| Resampler::new(w, h, &s));
        self.grid_sampler = (warped && grid.stride > 1)
            .then(|| Resampler::new(grid.cols(), grid.rows(), &s.on_grid(grid)));
        self.step_warps.push(warped.then_some(s));
        self.alignment.push(s);
        self.seconds += t.elapsed().as_secs_f64();
    }
}

/// The curve tracker and the source frames, built on a thread of their own for large frames
/// (see [`DualPass::new`]) and waited for at their first use.
struct Background<T> {
    handle: Option<std::thread::JoinHandle<T>>,
    value: Option<T>,
}

impl<T: Send + 'static> Background<T> {
    fn spawn(build: impl FnOnce() -> T + Send + 'static) -> Self {
        Background {
            handle: Some(std::thread::spawn(build)),
            value: None,
        }
    }

    fn ready(value: T) -> Self {
        Background {
            handle: None,
            value: Some(value),
        }
    }

    fn get(&mut self) -> &mut T {
        if let Some(handle) = self.handle.take() {
            // The build writes its state across the pool's threads: a worker that waits for
            // it runs the pool's work meanwhile rather than leaving its core idle, and blocks
            // only once there is none (or off the pool).
            while !handle.is_finished() && rayon::yield_now() == Some(rayon::Yield::Executed) {}
            // A panic while building is the caller's own.
            let value = handle
                .join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p));
            self.value = Some(value);
        }
        self.value.as_mut().expect("built")
    }

    fn into_inner(mut self) -> T {
        self.get();
        self.value.take().expect("built")
    }
}

/// Per aperture, what the credibility reads of its curve: the running argmax (6 bytes a
/// pixel: its spread across apertures is the thesis's dual-bracketing credibility, cheap
/// enough to keep) and the curve's running sum (its mean level, against which the peak's
/// contrast, how much that aperture sees at the pixel, weighs its argmax).
pub(super) struct AperturePeaks {
    pub(super) best: Vec<Vec<f32>>,
    pub(super) k: Vec<Vec<u16>>,
    pub(super) sum: Vec<Vec<f32>>,
    /// The samples beside each aperture's peak, for the joint thin-lens fit
    /// ([`DualParams::joint_fit_depth`](crate::DualParams::joint_fit_depth) only).
    pub(super) windows: Option<ApertureWindows>,
}

/// The state of the pass between frames.
pub(super) struct DualPass {
    size: (usize, usize),
    n: usize,
    m: usize,
    grid: SampleGrid,
    weights: Vec<f32>,
    /// The magnification exponent of the operator (see [`magnification_exponent`]).
    magnification: i32,
    registration: Option<Registration>,
    /// The curve tracker and (several apertures) the source frames on the grid.
    state: Background<(CurveTracker<FIT_HALF>, Vec<u32>)>,
    /// A plain focus stack's steps between the frames and the tracker.
    plain: PlainFeed,
    /// The current step's aperture-weighted curve, its largest measure and that aperture
    /// (several apertures only: with one, the step's curve is its frame's measure).
    combined: Vec<f32>,
    step_best: Vec<f32>,
    step_a: Vec<u16>,
    /// The current step's lumas and colour, and how many of its frames have been seen.
    step_luma: Vec<Option<Luma>>,
    step_colour: Option<RgbImage>,
    seen_in_step: usize,
    /// Steps whose frames are held until their colour is gathered, and how many may be.
    held_steps: std::collections::VecDeque<HeldColour>,
    steps_held: usize,
    aif: RgbImage,
    /// Per pixel, the luma its colour gets at the end (NaN: its colour's own, the narrowest
    /// aperture's); only with several apertures.
    aif_luma: Option<Vec<f32>>,
    peaks: AperturePeaks,
    samples: FocusSamples,
    edge_sums: Option<StepResponses>,
    edge_responses: Vec<Plane>,
}

/// What the pass leaves for the fit, the credibility and the regularisation.
pub(super) struct PassOutput {
    pub(super) tracker: CurveTracker<FIT_HALF>,
    /// Several apertures, or a coarser grid: each pixel's source frame (full size); else
    /// empty, the tracker's peaks being the source frames.
    pub(super) source_frame: Vec<u32>,
    pub(super) aif: RgbImage,
    pub(super) peaks: AperturePeaks,
    pub(super) samples: FocusSamples,
    /// Per focus step, the similarity to step 0, and the largest corner displacement (px).
    pub(super) alignment: Option<(Vec<Similarity>, f64)>,
    pub(super) align_s: f64,
    /// Per focus step, the similarity its frames were warped by.
    pub(super) step_warps: Vec<Option<Similarity>>,
    /// The summed colour responses per focus step, when made in the pass.
    pub(super) edge_responses: Option<Vec<Plane>>,
    /// The fused curve's aperture weights W_a (see DualPass::new).
    pub(super) weights: Vec<f32>,
}

impl PassOutput {
    /// Each pixel's source frame, k · n_apertures + a.
    pub(super) fn sources(&self) -> &[u32] {
        if self.source_frame.is_empty() {
            &self.tracker.best_k
        } else {
            &self.source_frame
        }
    }
}

impl DualPass {
    /// The pass over `source`'s frames and the settings their measure needs.
    pub(super) fn new<'p>(
        source: &dyn FrameSource,
        params: &'p DepthParams,
        scale: &WindowScale,
    ) -> (DualPass, FrameMeasure<'p>) {
        let (w, h) = source.size();
        let (n, m) = (source.n_focus(), source.n_apertures());
        let npx = w * h;
        let grid = scale.grid;
        let (gw, gh, gpx) = (grid.cols(), grid.rows(), grid.len());
        let levels = levels_for(w, ALIGN_MAX_WIDTH);
        // The lens model's breathing, where focal length and focus distances are known: the
        // registration's seed, and what the fused curve's weights are set by before the
        // first frame (breathing_fused_weights).
        let lens_scales = match (source.focal_length_m(), source.focus_distances_m()) {
            (Some(f), Some(d)) if d.len() == n && d.iter().all(|&s| s > f) => {
                Some(lens_model_scales(f, &d))
            }
            _ => None,
        };
        let predicted_breathing = lens_scales
            .as_ref()
            .map_or(0.0, |s| breathing_of(s.iter().copied()));
        let weights = match params.weights {
            ApertureWeights::Thesis => breathing_fused_weights(
                &params.weights.weights(m),
                source.f_numbers().as_deref(),
                predicted_breathing,
            ),
            _ => params.weights.weights(m),
        };
        let registration = params.dual.align.then(|| {
            let seed = lens_scales;
            let (cx, cy) = crate::align::centre(w, h);
            Registration {
                steps: StepRegistration::new(seed, AlignParams::default()),
                alignment: Vec::with_capacity(n),
                step_warps: Vec::with_capacity(n),
                largest_px: 0.0,
                seconds: 0.0,
                corner: cx.hypot(cy),
                scale_up: (1usize << levels) as f64,
                sampler: None,
                grid_sampler: None,
            }
        });
        // The curve tracker and the source frames (hundreds of MB at 24 MP with several
        // apertures, written in full) are built on a thread of their own while the first
        // frame is read, and taken at their first use; small ones here (another thread's
        // allocations come from a heap of its own, which the planes of the pass could not
        // reuse). A plain stack's source frames are its tracker's peaks, taken from it
        // after the fit.
        let source_px = if m > 1 { gpx } else { 0 };
        let build = move || {
            (
                CurveTracker::<FIT_HALF>::new(gw, gh),
                buffers::filled(source_px, 0u32),
            )
        };
        let state = if npx >= BACKGROUND_MIN_PIXELS {
            Background::spawn(build)
        } else {
            Background::ready(build())
        };
        // The per-step state exists with several apertures only. The state read before it is
        // written is filled, not calloc'd (see buffers::filled).
        let step_px = if m > 1 { gpx } else { 0 };
        // A step's frames (m − 1 lumas and a colour) are held for up to HELD_STEPS steps
        // within the budget, so that a pixel whose curve peaks again within them is gathered
        // once (see gather_colour). The lumas are counted as planes, though a source with
        // codes holds a quarter of that (Luma::Codes).
        let step_bytes = ((m.max(1) - 1) * 4 + 3) * npx;
        let steps_held = (params.dual.held_steps_budget / step_bytes.max(1)).min(HELD_STEPS);
        // The widest apertures, which the textureless pass measures regions' edges from, are
        // decoded in colour. Their responses are made here, on the working grid, and summed
        // per step (StepResponses) when those sums fit the budget; else that pass decodes
        // those frames once more. Made here, they cost a block mean and a stencil per wide
        // frame whether or not a region turns up; decoded again, a second decoding of every
        // wide frame when one does (docs/performance.md#decoding-twice).
        let edge_wide = if params.dual.region_edges {
            wide_apertures(source.f_numbers().as_deref(), m, &scale.edges)
        } else {
            Vec::new()
        };
        let low_px = w.div_ceil(scale.factor) * h.div_ceil(scale.factor);
        let edge_sums = (!edge_wide.is_empty()
            && n.saturating_mul(low_px * 4) <= params.dual.edge_response_budget)
            .then(|| StepResponses::new(edge_wide.clone()));
        let fused_edges = edge_sums.is_some();
        let pass = DualPass {
            size: (w, h),
            n,
            m,
            grid,
            weights,
            magnification: magnification_exponent(params.dual.operator),
            registration,
            state,
            plain: PlainFeed::new(),
            combined: buffers::filled(step_px, 0f32),
            step_best: buffers::filled(step_px, f32::NEG_INFINITY),
            step_a: buffers::filled(step_px, 0u16),
            step_luma: (0..m).map(|_| None).collect(),
            step_colour: None,
            seen_in_step: 0,
            held_steps: std::collections::VecDeque::with_capacity(steps_held + 1),
            steps_held,
            aif: RgbImage::new(w, h),
            aif_luma: (m > 1).then(|| buffers::filled(npx, f32::NAN)),
            peaks: AperturePeaks {
                best: (0..m)
                    .map(|_| buffers::filled(step_px, f32::NEG_INFINITY))
                    .collect(),
                k: (0..m).map(|_| buffers::filled(step_px, 0)).collect(),
                sum: (0..m).map(|_| buffers::filled(step_px, 0f32)).collect(),
                windows: (m > 1 && params.dual.joint_fit_depth)
                    .then(|| ApertureWindows::new(m, step_px)),
            },
            samples: FocusSamples::new(w, h, n, m, params.inspect_samples),
            edge_sums,
            edge_responses: Vec::new(),
        };
        let measure = FrameMeasure {
            params,
            grid,
            radius: scale.radius,
            size: (w, h),
            m,
            levels: params.dual.align.then_some(levels),
            all_rows: if fused_edges {
                vec![true; h.div_ceil(scale.factor)]
            } else {
                Vec::new()
            },
            factor: scale.factor,
            edge_wide,
            fused_edges,
        };
        (pass, measure)
    }

    /// Whether frames are streamed with each later step's narrowest aperture first.
    pub(super) fn aligning(&self) -> bool {
        self.registration.is_some()
    }

    /// Takes frame (k, a), measured; frames come in focus order.
    pub(super) fn consume(&mut self, k: usize, a: usize, frame: Measured) {
        let Measured {
            mut measure,
            luma,
            colour,
            small,
            response,
        } = frame;
        if let (Some(sums), Some(r)) = (self.edge_sums.as_mut(), response) {
            if let Some(sum) = sums.push(a, r) {
                self.edge_responses.push(sum);
            }
        }
        if let (Some(reg), Some(small)) = (self.registration.as_mut(), small) {
            reg.push(small, self.size, &self.grid);
        }
        // Breathing shrinks a far step's image (scale < 1), which raises its focus measure by
        // scale^−p whatever the focus; undone here, so that weak textures' flat curves do not
        // peak at the far end (see magnification_exponent).
        if let Some(s) = self.registration.as_ref().and_then(|r| r.alignment.last()) {
            let p = self.magnification;
            if p != 0 && s.scale != 1.0 {
                let c = s.scale.powi(p) as f32;
                measure.data.iter_mut().for_each(|v| *v *= c);
            }
        }
        let grid = self.grid;
        let (sampler, grid_sampler) = match &self.registration {
            Some(r) => (r.sampler.as_ref(), r.grid_sampler.as_ref()),
            None => (None, None),
        };
        // The measure's own sampler: the frame's, or its grid's.
        match grid_sampler.or(sampler) {
            Some(sm) => self
                .samples
                .record_by(k, a, |x, y| sm.sample(&measure, grid.cell(x), grid.cell(y))),
            None => self
                .samples
                .record_by(k, a, |x, y| measure.data[grid.index(x, y)]),
        }
        if self.m == 1 {
            self.plain_step(k, measure, colour);
            return;
        }
        self.step_luma[a] = luma;
        if colour.is_some() {
            self.step_colour = colour;
        }
        self.seen_in_step += 1;
        if self.seen_in_step < self.m {
            self.fold(k, a, &measure);
        } else {
            self.seen_in_step = 0;
            self.last_of_step(k, a, &measure);
        }
        buffers::give_f32(measure.data);
    }

    /// A plain focus stack: its steps feed the tracker four at a time, in one pass over the
    /// tracker's state (36 bytes a pixel, read and written once a pass), so that at large
    /// frames that memory traffic is a quarter; their colours are gathered a few steps later,
    /// once per source that stands (PlainFeed).
    fn plain_step(&mut self, k: usize, measure: Plane, colour: Option<RgbImage>) {
        // With one aperture every frame is its step's first and sets its own sampler (when
        // aligning), so the step takes it.
        let (sampler, grid_sampler) = match self.registration.as_mut() {
            Some(r) => (r.sampler.take(), r.grid_sampler.take()),
            None => (None, None),
        };
        let step = PlainStep {
            k,
            measure,
            colour,
            sampler,
            grid_sampler,
            weight: self.weights[0],
        };
        let (tracker, _) = self.state.get();
        self.plain
            .push(step, k + 1 == self.n, tracker, &mut self.aif, self.grid);
    }

    /// Folds aperture `a`'s measure of step `k` into the step's curve (not its last).
    fn fold(&mut self, k: usize, a: usize, f: &Plane) {
        let gw = self.grid.cols();
        let wa = self.weights[a];
        let measure_sampler = self
            .registration
            .as_ref()
            .and_then(|r| r.grid_sampler.as_ref().or(r.sampler.as_ref()));
        let windows = WindowRows::new(self.peaks.windows.as_mut(), a, gw);
        // Row-parallel: every row's state is its own.
        self.combined
            .par_chunks_mut(gw)
            .zip(self.peaks.best[a].par_chunks_mut(gw))
            .zip(self.peaks.k[a].par_chunks_mut(gw))
            .zip(self.step_best.par_chunks_mut(gw))
            .zip(self.step_a.par_chunks_mut(gw))
            .zip(self.peaks.sum[a].par_chunks_mut(gw))
            .enumerate()
            .for_each_init(
                || (Vec::new(), Vec::new()),
                |(warped, scratch), (y, (((((comb, ap_best), ap_k), best), best_a), ap_sum))| {
                    let row = reference_row(f, measure_sampler, y, warped, scratch);
                    fold_aperture_row(
                        row, wa, k as u16, a as u16, comb, ap_best, ap_k, best, best_a,
                    );
                    add_row(ap_sum, row);
                    windows.track(y, k, row, ap_k);
                },
            );
    }

    /// The step's last frame: its fold and the curve's update in one pass over each row (the
    /// step's curve never leaves the cache), which then leaves the row's step state reset;
    /// where the curve peaks anew, the pixel's source frame. The step's frames are then held,
    /// and their colour gathered once the sources have stood for a few steps (gather_colour).
    fn last_of_step(&mut self, k: usize, a: usize, f: &Plane) {
        let (n, m, grid) = (self.n, self.m, self.grid);
        let gw = grid.cols();
        let wa = self.weights[a];
        // Per row in flight: the warped measure row, the warp's scratch, the points that
        // peaked anew.
        type RowScratch = (Vec<f32>, Vec<f32>, Vec<bool>);
        // The step's state rows.
        type StepRows<'r> = (
            (&'r mut [f32], &'r mut [f32], &'r mut [u16]),
            (&'r mut [f32], &'r mut [u16], &'r mut [f32]),
        );
        let (sampler, measure_sampler) = match &self.registration {
            Some(r) => (
                r.sampler.clone(),
                r.grid_sampler.as_ref().or(r.sampler.as_ref()),
            ),
            None => (None, None),
        };
        let windows = WindowRows::new(self.peaks.windows.as_mut(), a, gw);
        let fused = |(warped, scratch, peaked): &mut RowScratch,
                     j: usize,
                     ((comb, ap_best, ap_k), (best, best_a, ap_sum)): StepRows<'_>,
                     mut curve: CurveRow<'_, FIT_HALF>,
                     src_row: &mut [u32]| {
            let row = reference_row(f, measure_sampler, j, warped, scratch);
            fold_aperture_row(
                row, wa, k as u16, a as u16, comb, ap_best, ap_k, best, best_a,
            );
            add_row(ap_sum, row);
            windows.track(j, k, row, ap_k);
            // The curve's update, the whole row at once (branch-free), with the points where
            // it peaks anew flagged.
            peaked.resize(gw, false);
            curve.step_row(comb, peaked);
            for (g, x) in peaked.iter().zip(0..gw) {
                // Where the curve peaks anew, and everywhere at the first step (so that a
                // pixel whose curve never rises above −∞ or NaN still gets a colour: the
                // first step's).
                if *g || k == 0 {
                    src_row[x] = (k * m + best_a[x] as usize) as u32;
                }
            }
            comb.fill(0.0);
            best.fill(f32::NEG_INFINITY);
        };
        let (tracker, source_frame) = self.state.get();
        self.combined
            .par_chunks_mut(gw)
            .zip(self.peaks.best[a].par_chunks_mut(gw))
            .zip(self.peaks.k[a].par_chunks_mut(gw))
            .zip(self.step_best.par_chunks_mut(gw))
            .zip(self.step_a.par_chunks_mut(gw))
            .zip(self.peaks.sum[a].par_chunks_mut(gw))
            .zip(tracker.par_rows())
            .zip(source_frame.par_chunks_mut(gw))
            .enumerate()
            .for_each_init(
                RowScratch::default,
                |s, (y, (((((((c, ab), ak), b), ba), su), cr), sr))| {
                    fused(s, y, ((c, ab, ak), (b, ba, su)), cr, sr)
                },
            );
        tracker.finish_step();
        self.held_steps.push_back(HeldColour {
            k,
            colour: self.step_colour.take(),
            lumas: std::mem::replace(&mut self.step_luma, (0..m).map(|_| None).collect()),
            sampler,
        });
        let keep = if k + 1 == n { 0 } else { self.steps_held };
        let l = self
            .aif_luma
            .as_mut()
            .expect("several apertures keep the lumas");
        while self.held_steps.len() > keep {
            let h = self.held_steps.pop_front().expect("a held step");
            gather_colour(&h, &mut self.aif, Some(l), source_frame, m, grid);
            h.give_back();
        }
    }

    /// Once every frame is in: the all-in-focus image composed (each pixel's chroma, its
    /// step's narrowest aperture scaled by that frame's exposure factor, with its luma), and
    /// the state the fit reads.
    pub(super) fn finish(self, exposure_factors: &[f32]) -> PassOutput {
        let (w, _) = self.size;
        let (n, m, grid) = (self.n, self.m, self.grid);
        let npx = self.aif.width * self.aif.height;
        let (tracker, mut source_frame) = self.state.into_inner();
        // A plain stack's source frames are its curves' peaks (see plain_steps_pass): on the
        // frame's grid taken from the tracker once the fit has read them, else each pixel its
        // block's, now.
        if grid.stride > 1 {
            let on_grid = if m == 1 {
                &tracker.best_k
            } else {
                &source_frame
            };
            let mut full = buffers::filled(npx, 0u32);
            grid.expand_into(on_grid, &mut full);
            source_frame = full;
        }
        let mut out = PassOutput {
            tracker,
            source_frame,
            aif: self.aif,
            peaks: self.peaks,
            samples: self.samples,
            alignment: None,
            align_s: 0.0,
            step_warps: Vec::new(),
            edge_responses: self.edge_sums.is_some().then_some(self.edge_responses),
            weights: self.weights,
        };
        if let Some(r) = self.registration {
            out.alignment = Some((r.alignment, r.largest_px));
            out.align_s = r.seconds;
            out.step_warps = r.step_warps;
        }
        // Per source frame, the exposure factor of its step's narrowest aperture (no division
        // per pixel).
        let chroma_factor: Vec<f32> = (0..n * m)
            .map(|f| exposure_factors[f / m * m + m - 1])
            .collect();
        let aif_luma = self.aif_luma;
        let mut aif = std::mem::replace(&mut out.aif, RgbImage::new(0, 0));
        let sources = out.sources();
        aif.data
            .par_chunks_mut(3 * w)
            .enumerate()
            .for_each(|(y, row)| {
                let lumas = aif_luma.as_ref().map(|l| &l[y * w..(y + 1) * w]);
                compose_row(row, &sources[y * w..(y + 1) * w], &chroma_factor, lumas);
            });
        drop(aif_luma);
        out.aif = aif;
        out
    }
}
