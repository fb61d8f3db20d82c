//! The frames streamed once: the reference frame first, the rest measured in parallel and
//! consumed strictly in focus order, each frame's luma normalised to the reference's mean.

use crate::image::Frame;
use crate::luminance::normalisation_factor;
use crate::source::{FrameSource, LoadRequest};

use super::{check_size, DepthParams, PipelineError, Progress};

/// Streams every frame once in focus-major order ([`frame_order`]): the reference frame
/// (0, 0) first (its mean luma normalises the others), then the rest measured in parallel by
/// `map` and handed to `consume` strictly in order ([`crate::stream::for_each_ordered`]),
/// with at most `frames_in_flight` frames measured but not yet consumed ([`in_flight`]).
/// With `coded`, frames are loaded with their luma as codes where the source has them
/// ([`Luma::Codes`](crate::image::Luma::Codes)). `map` gets each frame's luma scaled
/// ([`Luma::scale`](crate::image::Luma::scale)) and the factor it was scaled by. Returns the
/// per-frame normalisation factors.
#[allow(clippy::too_many_arguments)]
pub(crate) fn stream_frames<T: Send>(
    source: &dyn FrameSource,
    params: &DepthParams,
    coded: bool,
    want_rgb: &(dyn Fn(usize, usize) -> bool + Sync),
    narrowest_first: bool,
    progress: &dyn Progress,
    map: impl Fn(usize, usize, Frame, f32) -> T + Sync,
    mut consume: impl FnMut(usize, usize, T) + Send,
) -> Result<Vec<f32>, PipelineError> {
    let size = source.size();
    let (n, m) = (source.n_focus(), source.n_apertures());
    let mut factors = vec![1f32; n * m];
    let normalise = |mut fr: Frame, reference_mean: Option<f64>| -> (Frame, f32, f64) {
        // The decoder's sum where it kept one (the plane is scaled next: it would be stale).
        let mean = fr.luma_mean.take().unwrap_or_else(|| fr.luma.mean());
        let factor = match (params.normalise_luminance, reference_mean) {
            (true, Some(r)) => normalisation_factor(r, mean),
            _ => 1.0,
        };
        // A plane is scaled in place; codes take the factor as their scale, applied as
        // their consumer converts them.
        fr.luma.scale(factor);
        (fr, factor, mean)
    };
    let load = |k: usize, a: usize| {
        source
            .load(k, a, LoadRequest::new(want_rgb(k, a)).coded(coded))
            .map_err(PipelineError::Source)
    };
    let order = frame_order(n, m, narrowest_first);
    let order = &order[1..];
    // The reference frame is measured while the next frame decodes (its decoding does not
    // need the reference's mean, only its normalisation does): else one core idles for a
    // frame's decoding at the start (docs/performance.md#streaming).
    let (first, next) = rayon::join(
        || -> Result<_, PipelineError> {
            let first = load(0, 0)?;
            check_size(&first, 0, 0, size)?;
            let (first, _, reference_mean) = normalise(first, None);
            Ok((map(0, 0, first, 1.0), reference_mean))
        },
        || order.first().map(|&(k, a)| load(k, a)),
    );
    let (first, reference_mean) = first?;
    consume(0, 0, first);
    progress.advance(1);
    let next = std::sync::Mutex::new(next);
    crate::stream::for_each_ordered(
        order.len(),
        in_flight(params.frames_in_flight, size),
        |i| {
            let (k, a) = order[i];
            let prefetched = if i == 0 {
                next.lock().unwrap_or_else(|e| e.into_inner()).take()
            } else {
                None
            };
            let fr = match prefetched {
                Some(fr) => fr?,
                None => load(k, a)?,
            };
            check_size(&fr, k, a, size)?;
            let (fr, factor, _) = normalise(fr, Some(reference_mean));
            Ok((map(k, a, fr, factor), factor))
        },
        |i, (value, factor)| {
            let (k, a) = order[i];
            factors[k * m + a] = factor;
            consume(k, a, value);
            progress.advance(1);
            Ok(())
        },
    )?;
    Ok(factors)
}

/// What the frames measured but not yet consumed may hold in all (a frame: its focus
/// measure and its colour, 7 bytes a pixel), unless that is fewer frames than threads.
pub const IN_FLIGHT_BYTES: usize = 256 << 20;

/// Frames of `size` measured but not yet consumed, at most: `frames_in_flight`, fewer where
/// they would hold more than [`IN_FLIGHT_BYTES`], and not fewer than the threads (each
/// decodes one). At 24 MP that is one a thread, which lowers both the peak memory and the
/// CPU time (docs/performance.md#24mp).
fn in_flight(frames_in_flight: usize, (w, h): (usize, usize)) -> usize {
    let frame_bytes = (w * h).saturating_mul(7).max(1);
    let threads = rayon::current_num_threads().max(1);
    frames_in_flight.min((IN_FLIGHT_BYTES / frame_bytes).max(threads))
}

/// The order frames are streamed in: focus-major, (0, 0) first; with `narrowest_first`
/// every later step starts with its narrowest aperture (m − 1), so that step's registration
/// is known before its other apertures arrive.
pub(crate) fn frame_order(n: usize, m: usize, narrowest_first: bool) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|k| {
            let apertures: Vec<usize> = if narrowest_first && k > 0 && m > 1 {
                std::iter::once(m - 1).chain(0..m - 1).collect()
            } else {
                (0..m).collect()
            };
            apertures.into_iter().map(move |a| (k, a))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_frames_have_fewer_in_flight_but_one_a_thread() {
        let threads = rayon::current_num_threads().max(1);
        // 720×480 and 1440×960 frames: as asked.
        assert_eq!(in_flight(8, (720, 480)), 8);
        assert_eq!(in_flight(4, (1440, 960)), 4);
        // 24 MP: 168 MB a frame, more than the budget: one a thread (never more than asked).
        assert_eq!(in_flight(4, (6000, 4000)), threads.min(4));
        assert_eq!(in_flight(1, (6000, 4000)), 1);
        // In between, what fits the budget.
        let fits = IN_FLIGHT_BYTES / (2000 * 1000 * 7);
        assert_eq!(in_flight(100, (2000, 1000)), fits.max(threads));
    }
}
