//! The pipeline's parameters, and every default in one place: [`DepthParams::default`] is the
//! default (dual) method, [`DepthParams::thesis`] the thesis's. The command line and the
//! Python package start from these and change only what their user asks for.

use crate::focus_measure::{FocusMeasureParams, Operator, SampleGrid};
use crate::fusion::ApertureWeights;
use crate::inpaint::{EdgeAwareParams, InpaintParams};
use crate::refine::MedianParams;
use crate::textureless::EdgeParams;
use crate::tv::RofParams;
pub use crate::tv::UNRELIABLE_WEIGHT;

/// Which depth method to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Method {
    /// The thesis method exactly (docs/design.md#thesis).
    Thesis,
    /// Beyond the thesis (docs/design.md#dual): one focus curve per pixel combining all
    /// apertures, a scalable focus operator and window, a windowed weighted Gaussian fit, a
    /// credibility from the apertures' peaks weighed by what each sees, and the all-in-focus
    /// image gathered in the same pass (luma of the aperture with the largest measure, chroma
    /// of the step's narrowest aperture); then textureless regions re-measured along their
    /// outline, the edge-aware median, the confidence-weighted edge-aware fill and the
    /// pixel-weighted TV.
    #[default]
    Dual,
}

impl Method {
    /// `thesis`, or `dual` (also `default`).
    pub fn from_name(name: &str) -> Option<Method> {
        match name {
            "thesis" => Some(Method::Thesis),
            "dual" | "default" => Some(Method::Dual),
            _ => None,
        }
    }

    /// The name [`Method::from_name`] reads.
    pub fn name(self) -> &'static str {
        match self {
            Method::Thesis => "thesis",
            Method::Dual => "dual",
        }
    }
}

/// Every parameter of the pipeline: those both methods read, and the default method's own
/// in [`DualParams`] (the thesis method ignores them).
#[derive(Clone, Debug, PartialEq)]
pub struct DepthParams {
    /// Which method runs; the parameters below that one method alone reads say so.
    pub method: Method,
    /// Luminance normalisation (docs/design.md#luminance): scale each frame's luma to the
    /// reference frame's mean.
    pub normalise_luminance: bool,
    /// The thesis method's focus measure (docs/design.md#thesis-focus-measure): the
    /// gray-level-variance and mean-filter windows.
    pub focus: FocusMeasureParams,
    /// The aperture weights W_a: of the thesis's fusion (docs/design.md#thesis-fusion) and of
    /// the default method's combined curve (#combined-curve).
    pub weights: ApertureWeights,
    /// The threshold T, in focus steps of the method's credibility: a pixel above it is
    /// unreliable (docs/design.md#thesis-credibility, #threshold).
    pub credibility_threshold: f32,
    /// The TV's fidelity trade-off β: λ = 1/(2 β Σ W_a) for the thesis
    /// (docs/design.md#thesis-tv), λ = 1/(2 β) with per-pixel weights for the default method
    /// (#weighted-tv); see [`DepthParams::rof`].
    pub beta: f32,
    /// Chambolle's time step τ (the thesis's TV solver; the weighted solver sets its own).
    pub tv_tau: f32,
    /// When the TV stops, focus steps: Chambolle's normalised duality gap below it, or the
    /// weighted solver's largest change over the last 10 iterations.
    pub tv_tolerance: f32,
    /// The TV's iteration cap.
    pub tv_max_iterations: usize,
    /// λ itself, in place of the one β gives.
    pub lambda: Option<f32>,
    /// The Laplace fill's solver (docs/design.md#thesis-inpainting): the thesis's fill, and
    /// the default method's with [`DualParams::edge_aware_fill`] off.
    pub inpaint: InpaintParams,
    /// Frames measured but not yet consumed, at most (bounded memory: this many focus-measure
    /// planes in flight). Large frames have fewer (see [`super::IN_FLIGHT_BYTES`]).
    pub frames_in_flight: usize,
    /// At most this many sample pixels keep their whole focus × aperture surface (for the
    /// report); 0 keeps none.
    pub inspect_samples: usize,
    /// Refine the peak by a Gaussian fit (thesis: the 3-point rule; dual: the weighted
    /// window); off, the depth is the argmax k* (thesis chapter 4's "fit off" experiment).
    pub gaussian_fit: bool,
    /// The default method's own parameters.
    pub dual: DualParams,
}

/// The default (dual) method's parameters beyond the thesis's.
#[derive(Clone, Debug, PartialEq)]
pub struct DualParams {
    /// Focus operator.
    pub operator: Operator,
    /// Focus-measure window radius, px (`None` = [`crate::focus_measure::auto_radius`]);
    /// it sets the scale of the regularisation too ([`WindowScale`]).
    pub radius: Option<usize>,
    /// The focus curves are followed per block of `stride` × `stride` pixels
    /// ([`SampleGrid`]: the block's mean response, windowed over whole blocks; `None` =
    /// [`SampleGrid::for_radius`]: every pixel up to a radius of 15, blocks of 2 × 2 from 16
    /// (12 MP's 19), of 3 × 3 from 24 (24 MP's 25). Each pixel takes its depth, credibility
    /// and source frame from its block; its colour is its own.
    pub measure_stride: Option<usize>,
    /// Register the focus steps against focus breathing.
    pub align: bool,
    /// The edge-aware fill's controls (docs/design.md#fill).
    pub edge_aware: EdgeAwareParams,
    /// The data confidence's gain: κ = gain / (c + 0.05), capped at 1000
    /// (docs/design.md#confidence; `credibility::data_confidence`).
    pub confidence_gain: f32,
    /// The confidence-weighted edge-aware fill; off, the thesis's Laplace fill.
    pub edge_aware_fill: bool,
    /// Frames above this many megapixels are regularised (median, fill, TV) at the largest
    /// working resolution within it, then resampled to full size; 0 = never.
    pub max_regularise_mp: f64,
    /// The measured depth through the edge-aware weighted median (`refine`) before
    /// the fill, against halos at occluding edges.
    pub edge_median: bool,
    /// The TV fidelity weighted per pixel by the data confidence (Chambolle–Pock); off, the
    /// thesis's constant weight (Chambolle's projection).
    pub weighted_rof: bool,
    /// With fewer than three apertures: a pixel whose all-in-focus texture (the windowed
    /// colour modified Laplacian) is below this share of the image's median is unreliable;
    /// 0 = off.
    pub texture_floor: f32,
    /// Measure the edges of textureless regions again, colour-guided, from the widest
    /// apertures (`textureless`), so that they are filled from their own outline
    /// rather than from their neighbours.
    pub region_edges: bool,
    /// The widest apertures' responses `region_edges` reads are made in the focus pass, on
    /// the working grid (full size within `max_regularise_mp`), and kept (one plane per
    /// focus step) when they take at most this many bytes; beyond it those frames are
    /// decoded again after the pass. 0 = always decoded again.
    pub edge_response_budget: usize,
    /// With several apertures: a focus step's frames (its lumas and its colour) are held
    /// after the step, for up to four steps within this many bytes, so that the all-in-focus
    /// colour of a pixel whose curve peaks again meanwhile is gathered once, not at every new
    /// peak. 0 gathers at every step.
    pub held_steps_budget: usize,
    /// With several apertures, the thin-lens bound on each pixel's focus peaks
    /// (docs/design.md#thin-lens-bound, `joint_fit::bound_mask`): a pixel whose
    /// widest aperture peaks well above its narrowest (its measure grows with the blur: a
    /// nearby edge's blur spreading into its window) stays measured data, of the faintest
    /// weight in the fill (`joint_fit::BOUND_WEIGHT`).
    pub thin_lens_bound: bool,
    /// With several apertures, the depth of the measured pixels from the joint thin-lens fit
    /// of every aperture's peak and the samples beside it (docs/design.md#joint-fit, 12 more
    /// bytes a sample point per aperture), within 1.5 steps of the fused curve's; off, the
    /// fused curve's windowed fit alone.
    pub joint_fit_depth: bool,
}

/// The thesis's credibility threshold T (focus steps of aperture spread).
pub const THESIS_THRESHOLD: f32 = 1.0;
/// The dual method's credibility threshold (focus steps of its credibility: the
/// contrast-weighted spread of the apertures' peaks, or the fit width over contrast).
/// 2.75 since the fill's coarse levels were corrected (docs/robustness.md, change 9).
pub const DUAL_THRESHOLD: f32 = 2.75;

/// Default [`DualParams::edge_response_budget`]: 47 MB for 34 steps of 720×480; at 1440×960
/// the responses would cost more in fresh pages than decoding the frames again
/// (docs/performance.md#streaming).
pub const EDGE_RESPONSE_BUDGET: usize = 64 << 20;

/// Default [`DualParams::held_steps_budget`]: at 720 × 480 with ten apertures a step counts
/// 13.5 MB, so one step is held; more held steps gathered no faster and peaked higher
/// (docs/performance.md#colour-gather).
pub const HELD_STEPS_BUDGET: usize = 24 << 20;

impl Default for DualParams {
    fn default() -> Self {
        DualParams {
            operator: Operator::Tenengrad,
            radius: None,
            measure_stride: None,
            align: true,
            edge_aware: EdgeAwareParams::default(),
            confidence_gain: 1.0,
            edge_aware_fill: true,
            weighted_rof: true,
            edge_median: true,
            max_regularise_mp: 1.5,
            region_edges: true,
            edge_response_budget: EDGE_RESPONSE_BUDGET,
            held_steps_budget: HELD_STEPS_BUDGET,
            texture_floor: 0.1,
            thin_lens_bound: true,
            joint_fit_depth: false,
        }
    }
}

impl Default for DepthParams {
    /// The default method with all of its defaults.
    fn default() -> Self {
        DepthParams {
            method: Method::Dual,
            normalise_luminance: true,
            focus: FocusMeasureParams::default(),
            weights: ApertureWeights::Thesis,
            credibility_threshold: DUAL_THRESHOLD,
            beta: 1.0,
            tv_tau: 0.25,
            tv_tolerance: 1e-3,
            tv_max_iterations: 1000,
            lambda: None,
            inpaint: InpaintParams::default(),
            frames_in_flight: 2 * rayon::current_num_threads().max(1),
            inspect_samples: 2500,
            gaussian_fit: true,
            dual: DualParams::default(),
        }
    }
}

impl DepthParams {
    /// The thesis method with all of its own defaults.
    pub fn thesis() -> Self {
        DepthParams {
            method: Method::Thesis,
            credibility_threshold: THESIS_THRESHOLD,
            ..DepthParams::default()
        }
    }

    /// `method` with all of its defaults.
    pub fn for_method(method: Method) -> Self {
        match method {
            Method::Thesis => DepthParams::thesis(),
            Method::Dual => DepthParams::default(),
        }
    }

    /// The ROF parameters for `n_apertures`: the thesis's λ = 1/(2 β Σ W_a); the default
    /// method's λ = 1/(2 β), its fidelity being weighted per pixel by the data confidence
    /// rather than by the sum of the aperture weights ([`crate::tv::RofParams::weighted`]);
    /// `lambda`, when set, either way.
    pub fn rof(&self, n_apertures: usize) -> RofParams {
        let mut p = match self.method {
            Method::Thesis => RofParams::thesis(self.beta, &self.weights.weights(n_apertures)),
            Method::Dual => RofParams::weighted(self.beta),
        };
        if let Some(l) = self.lambda {
            p.lambda = l;
        }
        p.tau = self.tv_tau;
        p.tolerance = self.tv_tolerance;
        p.max_iterations = self.tv_max_iterations;
        p
    }
}

/// What the default method's focus window radius sets besides the focus measure. The window
/// is the scale at which depth is resolved (a depth edge blurs over the window's width), so
/// every later stage that looks at a neighbourhood takes its size from it: the grid the
/// curves are followed on, the edge-aware median's window (it must reach across the halo an
/// occluding edge leaves), the band and colour guide of textureless regions' edges, and the
/// scale of the texture floor. The regularisation runs on a working grid `factor`× smaller
/// for large frames, where the radius is scaled down with it.
#[derive(Clone, Debug)]
pub struct WindowScale {
    /// The focus window radius at full resolution.
    pub radius: usize,
    /// Where the focus curves are followed (the stride grows with the radius).
    pub grid: SampleGrid,
    /// The working grid's factor (1: full resolution; see [`DualParams::max_regularise_mp`]).
    pub factor: usize,
    /// The radius on the working grid.
    pub working_radius: usize,
    /// The edge-aware median's window on the working grid.
    pub median: MedianParams,
    /// Textureless regions' band and guide on the working grid.
    pub edges: EdgeParams,
}

impl WindowScale {
    /// For a `w`×`h` frame under `params` (a radius of at least 1).
    pub fn new(w: usize, h: usize, params: &DualParams) -> Self {
        let radius = params
            .radius
            .unwrap_or_else(|| crate::focus_measure::auto_radius(w, h));
        let grid = match params.measure_stride {
            Some(stride) => SampleGrid::new(w, h, stride),
            None => SampleGrid::for_radius(w, h, radius),
        };
        let factor = super::working::working_factor(w, h, params.max_regularise_mp);
        let working_radius = ((radius as f64 / factor as f64).round() as usize).max(1);
        WindowScale {
            radius,
            grid,
            factor,
            working_radius,
            median: MedianParams::for_focus_radius(working_radius),
            edges: EdgeParams::for_focus_radius(working_radius),
        }
    }
}
