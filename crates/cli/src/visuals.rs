//! The run's pictures: the contact sheet (`contact_sheet.png`) and the report page
//! (`report.html`). Both are made from what the run already holds: the sheet's input frames
//! are thumbnails taken as the pipeline decodes them ([`Thumbnails`], no frame decoded again
//! where the pipeline decoded it in colour), every map is sampled down to its picture's size
//! before it is coloured, and the report's pictures are encoded in parallel while the
//! contracted outputs are written. The page's HTML is put together last, once the summary
//! counts the time the pictures took.

use std::path::Path;
use std::sync::Mutex;

use anyhow::Result;
use dualbracket_core::{
    grey_to_rgb, DepthParams, DepthResult, Frame, FrameSource, Hooked, LoadRequest, Method,
    RgbImage,
};
use dualbracket_io::{write, Stack};
use dualbracket_report::sheet::{resize, tile_size};
use dualbracket_report::{
    contact_sheet, report_html, report_maps, ReportContext, ReportPage, SheetInput,
};

use crate::depth::intrinsics_of;
use crate::outputs::{CONTACT_SHEET, REPORT};

/// The frames the sheet shows: near, middle and far focus at the widest aperture, and the
/// middle focus at the narrowest.
fn picks(n: usize, m: usize) -> Vec<(usize, usize)> {
    let mut v: Vec<(usize, usize)> = Vec::new();
    for p in [(0, 0), (n / 2, 0), (n - 1, 0), (n / 2, m - 1)] {
        if !v.contains(&p) {
            v.push(p);
        }
    }
    v
}

/// A sheet-sized thumbnail of each picked frame that the pipeline decodes in colour (the
/// default method decodes the widest and the narrowest apertures so), taken as it reads the
/// stack through [`Thumbnails::source`].
pub struct Thumbnails<'a> {
    stack: &'a Stack,
    picks: Vec<(usize, usize)>,
    tile: (usize, usize),
    taken: Mutex<Vec<Option<RgbImage>>>,
}

impl<'a> Thumbnails<'a> {
    /// For `stack`'s sheet.
    pub fn new(stack: &'a Stack) -> Self {
        let picks = picks(stack.n_focus, stack.n_apertures);
        Thumbnails {
            stack,
            tile: tile_size(stack.width, stack.height),
            taken: Mutex::new(vec![None; picks.len()]),
            picks,
        }
    }

    /// The stack as the pipeline reads it: every load goes to the stack unchanged, and its
    /// frame is offered to the thumbnails on the way.
    pub fn source(&self) -> impl FrameSource + '_ {
        Hooked::new(self.stack, |stack, k, a, request| {
            let frame = stack.load(k, a, request)?;
            self.offer(k, a, &frame);
            Ok(frame)
        })
    }

    /// Keeps frame (k, a)'s thumbnail when it is a picked one with colour.
    fn offer(&self, k: usize, a: usize, frame: &Frame) {
        let Some(j) = self.picks.iter().position(|&p| p == (k, a)) else {
            return;
        };
        let Some(rgb) = &frame.rgb else {
            return;
        };
        // A frame read by rows (the textureless pass) may be cut short: only whole ones.
        if (rgb.width, rgb.height) != (self.stack.width, self.stack.height) {
            return;
        }
        let thumb = resize(rgb, self.tile.0, self.tile.1);
        self.taken.lock().unwrap_or_else(|e| e.into_inner())[j] = Some(thumb);
    }

    /// The picked frames' thumbnails with their labels: those taken, the others decoded now.
    fn frames(&self) -> Result<Vec<(String, RgbImage)>> {
        let taken = std::mem::take(&mut *self.taken.lock().unwrap_or_else(|e| e.into_inner()));
        let mut frames = Vec::new();
        for (&(k, a), thumb) in self.picks.iter().zip(taken) {
            let thumb = match thumb {
                Some(t) => t,
                None => {
                    let fr = self.stack.load_frame(k, a, LoadRequest::new(true))?;
                    let rgb = fr.rgb.unwrap_or_else(|| grey_to_rgb(&fr.luma.plane()));
                    resize(&rgb, self.tile.0, self.tile.1)
                }
            };
            let f = self
                .stack
                .f_numbers
                .as_ref()
                .and_then(|f| f.get(a))
                .map(|n| format!(" F/{n:.1}"))
                .unwrap_or_default();
            frames.push((format!("FOCUS {k} AP {a}{f}"), thumb));
        }
        Ok(frames)
    }
}

/// The contact sheet: the picked frames, the maps of each stage and, for a simulated stack,
/// the truth.
pub fn sheet_for(
    stack: &Stack,
    frames: &[(String, RgbImage)],
    r: &DepthResult,
    params: &DepthParams,
) -> RgbImage {
    let gt = match stack
        .ground_truth
        .as_ref()
        .and_then(|g| g.focus_index.as_ref())
    {
        Some(name) => dualbracket_io::decode::read_tiff_f32(&stack.dir.join(name)).ok(),
        None => None,
    };
    contact_sheet(&SheetInput {
        title: format!(
            "DUALBRACKET  {} X {}  METHOD {:?}",
            r.n_focus, r.n_apertures, params.method
        ),
        frames: frames.iter().map(|(l, f)| (l.clone(), f)).collect(),
        initial: &r.initial,
        inpainted: &r.inpainted,
        final_index: &r.focus_index,
        credibility: &r.credibility,
        credibility_threshold: params.credibility_threshold,
        unreliable: &r.unreliable,
        all_in_focus: &r.all_in_focus,
        n_focus: r.n_focus,
        focus_distances_m: stack.focus_distances_m.as_deref(),
        ground_truth: gt
            .as_ref()
            .filter(|g| (g.width, g.height) == (r.width, r.height)),
    })
}

/// What the report page needs from the stack beyond the result.
pub fn report_context<'a>(
    stack: &'a Stack,
    params: &DepthParams,
    summary: &[String],
) -> ReportContext<'a> {
    let (n, m) = (stack.n_focus, stack.n_apertures);
    let frame_names = (0..n * m)
        .map(|id| stack.frame_name(id / m, id % m).unwrap_or_default())
        .collect();
    let intrinsics = intrinsics_of(stack).map(|k| [k.fx, k.fy, k.cx, k.cy]);
    ReportContext {
        title: format!("dualbracket: {}", stack.dir.display()),
        summary: summary.to_vec(),
        method: match params.method {
            Method::Thesis => "thesis".into(),
            Method::Dual => "dual".into(),
        },
        focus_distances_m: stack.focus_distances_m.as_deref(),
        f_numbers: stack.f_numbers.as_deref(),
        frame_names,
        intrinsics,
        credibility_threshold: params.credibility_threshold,
        sheet_png: None,
    }
}

/// The pictures once made: the contact sheet (already written) and the report page but for
/// its summary.
pub struct Pictures {
    page: ReportPage,
}

/// Makes the contact sheet (written into `dir`) and the report page, all but the run's
/// summary, which [`write_report`] puts in.
pub fn make_pictures(
    dir: &Path,
    stack: &Stack,
    thumbnails: &Thumbnails,
    r: &DepthResult,
    params: &DepthParams,
) -> Result<Pictures> {
    let sheet_path = dir.join(CONTACT_SHEET);
    let report = dir.join(REPORT);
    let encode = |img: &RgbImage| write::png_rgb8_bytes(&report, img).unwrap_or_default();
    let mut ctx = report_context(stack, params, &[]);
    // The sheet on one core, the page's maps on the other.
    let (sheet_png, maps) = rayon::join(
        || -> Result<Vec<u8>> {
            let sheet = sheet_for(stack, &thumbnails.frames()?, r, params);
            let png = write::png_rgb8_bytes(&sheet_path, &sheet)?;
            write::write_bytes(&sheet_path, &png)?;
            Ok(png)
        },
        || report_maps(r, &ctx, &encode),
    );
    ctx.sheet_png = Some(sheet_png?);
    Ok(Pictures {
        page: ReportPage::new(r, &ctx, maps),
    })
}

/// Writes `report.html` into `dir`: the page [`make_pictures`] made, with the run's final
/// `summary`.
pub fn write_report(dir: &Path, pictures: &Pictures, summary: &[String]) -> Result<()> {
    let path = dir.join(REPORT);
    write::atomic_write(&path, |w| {
        pictures
            .page
            .write(w, summary)
            .map_err(|e| dualbracket_io::IoError::io(&path, e))
    })?;
    Ok(())
}

/// Writes `report.html` into `dir` for a result whose frames are not in a stack folder
/// (frames held in memory): the page without a contact sheet, `ctx` saying what is known.
pub fn write_report_without_sheet(dir: &Path, r: &DepthResult, ctx: &ReportContext) -> Result<()> {
    let report = dir.join(REPORT);
    let encode = |img: &RgbImage| write::png_rgb8_bytes(&report, img).unwrap_or_default();
    let maps = report_maps(r, ctx, &encode);
    write::write_bytes(&report, report_html(r, ctx, maps).as_bytes())?;
    Ok(())
}
