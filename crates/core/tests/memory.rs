//! The memory design, measured: the heap the whole pipeline needs at its peak does not grow
//! with the number of frames. Frames stream through a bounded window and the per-pixel state
//! (curve tracker, per-aperture argmax, the step being folded) has a fixed size, so running
//! 4× the focus steps must not raise the peak beyond what the result itself carries per frame
//! (the report's sampled focus curves, exposure factors, alignment).
//!
//! This binary counts every allocation (its own global allocator), and runs its one test
//! alone, so nothing else allocates meanwhile.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use dualbracket_core::testing::TestStack;
use dualbracket_core::{estimate_depth, DepthParams, DualParams, NoProgress};

/// The system allocator, with the bytes live now and the most live since the last reset.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc(layout);
        if !p.is_null() {
            let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(live, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout);
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// A w×h stack of n focus steps × m apertures: a fixed texture whose contrast peaks at a
/// step that varies across the frame, so every stage (fit, median, fill, TV) has work.
fn sweep(
    (w, h): (usize, usize),
    n: usize,
    m: usize,
) -> TestStack<impl Fn(usize, usize) -> Vec<f32> + Sync> {
    let luma = move |k: usize, a: usize| {
        let nf = n as f32;
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                // The in-focus step: a ramp across the frame, in units of the stack's steps.
                let k0 = nf * (0.1 + 0.8 * x as f32 / w as f32);
                let width = 1.0 + 0.6 * a as f32 + 0.05 * nf;
                let contrast = (-((k as f32 - k0) / width).powi(2)).exp();
                let t = ((x * 7 + y * 13) % 5) as f32 / 4.0 - 0.5;
                0.5 + 0.4 * contrast * t
            })
            .collect()
    };
    TestStack::new(w, h, n, m, luma).with_colour(|v| {
        let b = (v.clamp(0.0, 1.0) * 255.0) as u8;
        [b, b / 2, 255 - b]
    })
}

/// Peak heap bytes above what was live before, over one default (dual) run; `edge_budget`:
/// [`DepthParams::edge_response_budget`].
fn peak_of_run(n: usize, m: usize, edge_budget: usize) -> usize {
    let src = sweep((160, 120), n, m);
    // A fixed window of frames in flight (the default scales with the cores, and a short
    // stack on many cores would not fill it).
    let params = DepthParams {
        frames_in_flight: 4,
        dual: DualParams {
            edge_response_budget: edge_budget,
            ..DualParams::default()
        },
        ..DepthParams::default()
    };
    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let r = estimate_depth(&src, &params, &NoProgress).expect("depth");
    let peak = PEAK.load(Ordering::Relaxed) - before;
    assert_eq!(r.focus_index.data.len(), 160 * 120);
    drop(r);
    peak
}

#[test]
fn peak_heap_does_not_grow_with_the_number_of_frames() {
    let px = 160 * 120;
    // A first run, so that whatever is allocated once per process (the thread pool) is
    // already there.
    peak_of_run(16, 3, 0);
    for m in [1usize, 3] {
        let (short_n, long_n) = (16usize, 64usize);
        // The textureless-edge pass reading the widest frames again: nothing is kept per frame.
        let short = peak_of_run(short_n, m, 0);
        let long = peak_of_run(long_n, m, 0);
        let more_frames = (long_n - short_n) * m;
        // What the result itself carries per frame: the report's sampled focus curves (one
        // f32 per sampled pixel), the exposure factor, alignment and the stream's slot.
        let per_frame = 4 * DepthParams::default().inspect_samples + 256;
        // How many frames are in flight at the peak depends on the scheduling: two frames'
        // planes (luma, colour, measure, registration copy) of slack.
        let scheduling = 2 * 16 * px;
        assert!(
            long <= short + more_frames * per_frame + scheduling,
            "{m} apertures: {short_n} steps peak at {short} B ({} B/px), {long_n} steps at \
             {long} B",
            short / px
        );
        // A design holding one plane per frame would need 4 bytes a pixel and frame more:
        // allow a quarter of that.
        assert!(
            long.saturating_sub(short) < more_frames * px,
            "{m} apertures: {} B more for {more_frames} more frames",
            long.saturating_sub(short)
        );
        // The state is per pixel: a few hundred bytes a pixel (frames in flight included).
        assert!(short < 400 * px, "{m} apertures: {short} B for {px} px");
        // By default the focus pass keeps one response plane per focus step for that pass
        // (4 bytes a pixel and step), within the budget, and nothing else per frame.
        let budget = DepthParams::default().dual.edge_response_budget;
        let short_kept = peak_of_run(short_n, m, budget);
        let long_kept = peak_of_run(long_n, m, budget);
        let kept = (long_n - short_n) * 4 * px;
        assert!(
            long_kept <= short_kept + kept + more_frames * per_frame + scheduling,
            "{m} apertures, responses kept: {short_n} steps peak at {short_kept} B, {long_n} \
             steps at {long_kept} B"
        );
        assert!(
            long_kept >= long + kept / 2,
            "{m} apertures: the responses are kept ({long_kept} B against {long} B)"
        );
    }
}
