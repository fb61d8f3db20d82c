//! The contact sheet: one PNG-ready image with a few input frames, the three depth maps of
//! the thesis (initial, inpainted, TV-regularised) on one colour scale with its colour bar,
//! the credibility map, the unreliable mask and the all-in-focus image (and the ground truth
//! when the stack is synthetic), each tile labelled.

use dualbracket_core::{Plane, RgbImage};

use crate::colormap::{colorize, mask_image, turbo};
use crate::font::{draw_text, text_height, text_width};

/// What goes on the sheet.
pub struct SheetInput<'a> {
    pub title: String,
    /// A few input frames with their labels.
    pub frames: Vec<(String, &'a RgbImage)>,
    pub initial: &'a Plane,
    pub inpainted: &'a Plane,
    pub final_index: &'a Plane,
    pub credibility: &'a Plane,
    pub credibility_threshold: f32,
    pub unreliable: &'a [bool],
    pub all_in_focus: &'a RgbImage,
    pub n_focus: usize,
    /// Focus distance of each step, metres, to label the colour bar.
    pub focus_distances_m: Option<&'a [f64]>,
    /// Ground-truth focus index, when known.
    pub ground_truth: Option<&'a Plane>,
}

const PAD: usize = 8;
const LABEL: usize = 2;
const BG: [u8; 3] = [24, 24, 28];
const FG: [u8; 3] = [235, 235, 235];

/// Box-filter downscale (or nearest upscale) to `tw` × `th`, rows across the cores.
pub fn resize(img: &RgbImage, tw: usize, th: usize) -> RgbImage {
    use rayon::prelude::*;
    let mut out = RgbImage::new(tw, th);
    out.data
        .par_chunks_mut(3 * tw.max(1))
        .enumerate()
        .for_each(|(ty, row)| {
            let y0 = ty * img.height / th;
            let y1 = ((ty + 1) * img.height / th).max(y0 + 1).min(img.height);
            for tx in 0..tw {
                let x0 = tx * img.width / tw;
                let x1 = ((tx + 1) * img.width / tw).max(x0 + 1).min(img.width);
                let mut acc = [0u32; 3];
                for y in y0..y1 {
                    for x in x0..x1 {
                        let p = img.pixel(x, y);
                        for c in 0..3 {
                            acc[c] += p[c] as u32;
                        }
                    }
                }
                let n = ((y1 - y0) * (x1 - x0)) as u32;
                for c in 0..3 {
                    row[3 * tx + c] = ((acc[c] + n / 2) / n) as u8;
                }
            }
        });
    out
}

/// The pixel of a `w`-wide axis that output coordinate `t` of a `tw`-wide one shows: the
/// centre of its block.
#[inline]
fn nearest(t: usize, tw: usize, w: usize) -> usize {
    ((2 * t + 1) * w / (2 * tw)).min(w.saturating_sub(1))
}

/// The values of `w`×`h` per-pixel data at a `tw`×`th` grid of pixels (each output pixel its
/// block's centre): a map is sampled down before it is coloured, so that a picture of a
/// 24-megapixel map costs what its size on screen does. Depth maps keep their edges (no
/// blend of two depths across one).
pub fn sample<T: Copy>(data: &[T], (w, h): (usize, usize), (tw, th): (usize, usize)) -> Vec<T> {
    if (tw, th) == (w, h) {
        return data.to_vec();
    }
    let xs: Vec<usize> = (0..tw).map(|t| nearest(t, tw, w)).collect();
    (0..th)
        .flat_map(|ty| {
            let row = &data[nearest(ty, th, h) * w..];
            xs.iter().map(move |&x| row[x])
        })
        .collect()
}

/// [`sample`] of a plane.
pub fn sample_plane(p: &Plane, tw: usize, th: usize) -> Plane {
    Plane::from_vec(tw, th, sample(&p.data, (p.width, p.height), (tw, th)))
}

/// The size of a frame's tile on the sheet: at most 360 px wide (at least 64), the frame's
/// aspect kept. A caller that has the frames' thumbnails at this size gives them as they are.
pub fn tile_size(w: usize, h: usize) -> (usize, usize) {
    let tile_w = w.min(360).max(64);
    (tile_w, (h * tile_w / w.max(1)).max(1))
}

fn blit(dst: &mut RgbImage, src: &RgbImage, x: usize, y: usize) {
    for sy in 0..src.height {
        let dy = y + sy;
        if dy >= dst.height {
            break;
        }
        let w = src.width.min(dst.width.saturating_sub(x));
        let d = 3 * (dy * dst.width + x);
        let s = 3 * sy * src.width;
        dst.data[d..d + 3 * w].copy_from_slice(&src.data[s..s + 3 * w]);
    }
}

fn colour_bar(
    height: usize,
    bar_w: usize,
    lo: f32,
    hi: f32,
    label: &dyn Fn(f32) -> String,
    ticks: usize,
) -> RgbImage {
    let label_w = (0..=ticks)
        .map(|t| text_width(&label(lo + (hi - lo) * t as f32 / ticks as f32), 1))
        .max()
        .unwrap_or(0);
    let mut img = RgbImage::new(bar_w + 6 + label_w, height);
    for p in img.data.chunks_exact_mut(3) {
        p.copy_from_slice(&BG);
    }
    let th = text_height(1);
    let usable = height.saturating_sub(th);
    for y in 0..usable {
        // Near (low index) at the top, as in the depth maps' usual reading.
        let t = y as f32 / usable.max(1) as f32;
        let c = turbo(t);
        for x in 0..bar_w {
            let i = 3 * ((y + th / 2) * img.width + x);
            img.data[i..i + 3].copy_from_slice(&c);
        }
    }
    for t in 0..=ticks {
        let f = t as f32 / ticks as f32;
        let y = (f * usable.saturating_sub(1) as f32) as usize;
        draw_text(&mut img, bar_w + 6, y, &label(lo + (hi - lo) * f), 1, FG);
        for x in bar_w..bar_w + 4 {
            let i = 3 * ((y + th / 2).min(height - 1) * img.width + x);
            img.data[i..i + 3].copy_from_slice(&FG);
        }
    }
    img
}

/// Renders the contact sheet.
pub fn contact_sheet(input: &SheetInput) -> RgbImage {
    let (w, h) = (input.final_index.width, input.final_index.height);
    let (tile_w, tile_h) = tile_size(w, h);
    // Every map is sampled down to its tile before it is coloured.
    let small = |p: &Plane| sample_plane(p, tile_w, tile_h);
    let cols = 4;
    let lab_h = text_height(LABEL) + 6;
    let cell_w = tile_w + PAD;
    let cell_h = tile_h + lab_h + PAD;
    let title_h = text_height(3) + 2 * PAD;
    let rows = 3;
    let width = PAD + cols * cell_w + 220;
    let height = title_h + rows * cell_h + PAD;
    let mut sheet = RgbImage::new(width, height);
    for p in sheet.data.chunks_exact_mut(3) {
        p.copy_from_slice(&BG);
    }
    draw_text(&mut sheet, PAD, PAD, &input.title, 3, FG);
    let hi = input.n_focus.saturating_sub(1).max(1) as f32;
    let place = |sheet: &mut RgbImage, row: usize, col: usize, label: &str, img: &RgbImage| {
        let x = PAD + col * cell_w;
        let y = title_h + row * cell_h;
        draw_text(sheet, x, y, label, LABEL, FG);
        if (img.width, img.height) == (tile_w, tile_h) {
            blit(sheet, img, x, y + lab_h);
        } else {
            blit(sheet, &resize(img, tile_w, tile_h), x, y + lab_h);
        }
    };
    for (i, (label, frame)) in input.frames.iter().take(cols).enumerate() {
        place(&mut sheet, 0, i, label, frame);
    }
    place(
        &mut sheet,
        1,
        0,
        "1 INITIAL",
        &colorize(&small(input.initial), 0.0, hi),
    );
    place(
        &mut sheet,
        1,
        1,
        "2 INPAINTED",
        &colorize(&small(input.inpainted), 0.0, hi),
    );
    place(
        &mut sheet,
        1,
        2,
        "3 TV (FINAL)",
        &colorize(&small(input.final_index), 0.0, hi),
    );
    if let Some(gt) = input.ground_truth {
        place(
            &mut sheet,
            1,
            3,
            "GROUND TRUTH",
            &colorize(&small(gt), 0.0, hi),
        );
    }
    let cmax = 2.0 * input.credibility_threshold.max(1e-3);
    place(
        &mut sheet,
        2,
        0,
        &format!("CREDIBILITY 0-{cmax:.1}"),
        &colorize(&small(input.credibility), 0.0, cmax),
    );
    let share = input.unreliable.iter().filter(|&&u| u).count() as f64
        / input.unreliable.len().max(1) as f64;
    place(
        &mut sheet,
        2,
        1,
        &format!("UNRELIABLE {:.0}%", 100.0 * share),
        &mask_image(
            tile_w,
            tile_h,
            &sample(input.unreliable, (w, h), (tile_w, tile_h)),
        ),
    );
    place(&mut sheet, 2, 2, "ALL-IN-FOCUS", input.all_in_focus);
    // Colour bar for the depth maps, beside row 1.
    let dist = input.focus_distances_m;
    let label = |v: f32| -> String {
        match dist {
            Some(d) if !d.is_empty() => {
                let m = dualbracket_core::optics::index_to_distance_m(v as f64, d);
                format!("{v:.0} {m:.2}M")
            }
            _ => format!("{v:.0}"),
        }
    };
    let bar = colour_bar(tile_h + lab_h, 18, 0.0, hi, &label, 4);
    blit(&mut sheet, &bar, PAD + cols * cell_w, title_h + cell_h);
    draw_text(
        &mut sheet,
        PAD + cols * cell_w,
        title_h + cell_h - text_height(1) - 4,
        "FOCUS STEP",
        1,
        FG,
    );
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resize_averages_blocks() {
        let img = RgbImage::from_vec(
            2,
            2,
            vec![0, 0, 0, 100, 100, 100, 200, 200, 200, 100, 100, 100],
        );
        let r = resize(&img, 1, 1);
        assert_eq!(r.pixel(0, 0), [100, 100, 100]);
    }

    #[test]
    fn sampling_takes_each_block_centre() {
        // A 6 × 4 ramp sampled to 3 × 2: blocks of 2 × 2, centres at (1, 1), (3, 1), (5, 1), ...
        let data: Vec<u32> = (0..24).collect();
        assert_eq!(sample(&data, (6, 4), (3, 2)), vec![7, 9, 11, 19, 21, 23]);
        assert_eq!(sample(&data, (6, 4), (6, 4)), data);
        // Up: each pixel repeated.
        assert_eq!(sample(&[1u8, 2], (2, 1), (4, 1)), vec![1, 1, 2, 2]);
    }

    #[test]
    fn sheet_shows_the_maps_in_their_tiles() {
        let (w, h) = (80, 40);
        let depth = Plane::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| (i % w) as f32 / w as f32 * 9.0)
                .collect(),
        );
        let frame = RgbImage::new(w, h);
        let aif = RgbImage::from_vec(w, h, vec![200; w * h * 3]);
        let mask = vec![false; w * h];
        let sheet = contact_sheet(&SheetInput {
            title: "TEST".into(),
            frames: vec![("F00".into(), &frame)],
            initial: &depth,
            inpainted: &depth,
            final_index: &depth,
            credibility: &depth,
            credibility_threshold: 1.0,
            unreliable: &mask,
            all_in_focus: &aif,
            n_focus: 10,
            focus_distances_m: None,
            ground_truth: None,
        });
        assert!(sheet.width > 4 * w && sheet.height > 3 * h);
        // The all-in-focus tile (row 2, column 2) is uniformly 200 grey in its middle.
        let (tile_w, tile_h) = tile_size(w, h);
        let cell_w = tile_w + PAD;
        let cell_h = tile_h + text_height(LABEL) + 6 + PAD;
        let title_h = text_height(3) + 2 * PAD;
        let (x, y) = (
            PAD + 2 * cell_w + tile_w / 2,
            title_h + 2 * cell_h + text_height(LABEL) + 6 + tile_h / 2,
        );
        assert_eq!(sheet.pixel(x, y), [200, 200, 200]);
        // The final depth tile shows the colour ramp: left is bluer than right.
        let (x0, x1, yy) = (
            PAD + 2 * cell_w + 2,
            PAD + 2 * cell_w + tile_w - 3,
            title_h + cell_h + text_height(LABEL) + 6 + tile_h / 2,
        );
        assert!(sheet.pixel(x0, yy)[2] > sheet.pixel(x0, yy)[0]);
        assert!(sheet.pixel(x1, yy)[0] > sheet.pixel(x1, yy)[2]);
    }
}
