//! `report.html`: one self-contained page (no network; every image a data URI, one small
//! inline script) that shows the result as pictures: the depth maps with colour bars in
//! metres, credibility, the unreliable and out-of-range masks, the all-in-focus image and the
//! frame each of its pixels came from; a click on a pixel draws its focus-measure surface over
//! focus × aperture with the fitted Gaussians and the chosen depth (thesis fig. 33/37/40); a
//! WebGL view of the coloured depth mesh (orbit, zoom); the input contact sheet.
//!
//! With `#selftest` in its URL the page exercises itself (clicks the centre pixel, reads back
//! both canvases) and writes the outcome as JSON into `<pre id="selftest-result">`, which the browser
//! tests read.

use dualbracket_core::{fit_curve, DepthResult, Plane, RgbImage, BEYOND, NEARER};
use serde_json::{json, Value};

use crate::colormap::{colorize, turbo};
use rayon::prelude::*;

use crate::sheet::{resize, sample, sample_plane};

/// What the page says about the stack beyond the [`DepthResult`].
pub struct ReportContext<'a> {
    pub title: String,
    pub summary: Vec<String>,
    /// "thesis" or "dual".
    pub method: String,
    pub focus_distances_m: Option<&'a [f64]>,
    pub f_numbers: Option<&'a [f64]>,
    /// File name of frame k · n_apertures + a, when known.
    pub frame_names: Vec<String>,
    /// Pinhole intrinsics (fx, fy, cx, cy) in full-resolution pixels, when known.
    pub intrinsics: Option<[f64; 4]>,
    pub credibility_threshold: f32,
    /// The contact sheet, PNG-encoded.
    pub sheet_png: Option<Vec<u8>>,
}

/// Largest width of the map pictures embedded in the page (clicks map back to full size).
pub const MAP_MAX_WIDTH: usize = 1024;
/// Largest number of vertices of the 3D view's grid (16-bit indices).
const MESH_MAX_VERTICES: usize = 65_000;

/// The page's map pictures, PNG-encoded: the part of the page that costs (colouring and
/// encoding), made before the run's summary is final so that the summary can count it.
pub struct ReportMaps {
    layers: Vec<Value>,
}

/// The map pictures of `r` for the page: each map sampled down to at most
/// [`MAP_MAX_WIDTH`] wide before it is coloured ([`sample`]), the all-in-focus image
/// box-filtered, and the pictures encoded by `png` (RGB to PNG bytes) in parallel.
pub fn report_maps(
    r: &DepthResult,
    ctx: &ReportContext,
    png: &(dyn Fn(&RgbImage) -> Vec<u8> + Sync),
) -> ReportMaps {
    let (w, h) = (r.width, r.height);
    let (mw, mh) = if w > MAP_MAX_WIDTH {
        (MAP_MAX_WIDTH, (h * MAP_MAX_WIDTH / w).max(1))
    } else {
        (w, h)
    };
    let small = |p: &Plane| sample_plane(p, mw, mh);
    let mask = |v: &[u8], palette: &[[u8; 3]]| {
        mask_rgb(mw, mh, sample(v, (w, h), (mw, mh)).into_iter(), palette)
    };
    let hi = r.n_focus.saturating_sub(1).max(1) as f32;
    let depth_legend = depth_legend(hi, ctx.focus_distances_m);
    let cred_hi = (2.0 * ctx.credibility_threshold).max(1e-3);
    let m = r.n_apertures.max(1);
    let source_steps = Plane::from_vec(
        mw,
        mh,
        sample(&r.source_frame, (w, h), (mw, mh))
            .into_iter()
            .map(|f| (f as usize / m) as f32)
            .collect(),
    );
    let unreliable: Vec<u8> = r.unreliable.iter().map(|&u| u as u8).collect();
    let aif = if (w, h) == (mw, mh) {
        r.all_in_focus.clone()
    } else {
        resize(&r.all_in_focus, mw, mh)
    };
    let pictures: Vec<(&str, &str, RgbImage, Value)> = vec![
        (
            "final",
            "final depth (TV)",
            colorize(&small(&r.focus_index), 0.0, hi),
            depth_legend.clone(),
        ),
        (
            "initial",
            "initial depth",
            colorize(&small(&r.initial), 0.0, hi),
            depth_legend.clone(),
        ),
        (
            "inpainted",
            "inpainted depth",
            colorize(&small(&r.inpainted), 0.0, hi),
            depth_legend.clone(),
        ),
        (
            "credibility",
            "credibility",
            colorize(&small(&r.credibility), 0.0, cred_hi),
            turbo_legend(
                (0..=4)
                    .map(|i| {
                        let v = cred_hi * i as f32 / 4.0;
                        (i as f32 / 4.0, format!("{v:.2}"))
                    })
                    .collect(),
                "focus steps (lower is more reliable)",
            ),
        ),
        (
            "unreliable",
            "unreliable (inpainted)",
            mask(&unreliable, &[[0, 0, 0], [255, 255, 255]]),
            classes(&[([0, 0, 0], "measured"), ([255, 255, 255], "inpainted")]),
        ),
        (
            "range",
            "out of range",
            mask(&r.range, &RANGE_COLOURS),
            classes(&[
                ([0, 0, 0], "in range"),
                (
                    RANGE_COLOURS[NEARER as usize],
                    "nearer than the nearest focus",
                ),
                (RANGE_COLOURS[BEYOND as usize], "beyond the far limit"),
            ]),
        ),
        ("aif", "all-in-focus", aif, Value::Null),
        (
            "source",
            "source frame",
            colorize(&source_steps, 0.0, hi),
            turbo_legend(
                (0..=6)
                    .map(|i| {
                        let k = (hi * i as f32 / 6.0).round();
                        (k / hi, format!("step {k:.0}"))
                    })
                    .collect(),
                "focus step of the frame each pixel came from",
            ),
        ),
    ];
    let layers = pictures
        .into_par_iter()
        .map(|(key, label, img, legend)| layer(key, label, data_uri(&png(&img)), legend))
        .collect();
    ReportMaps { layers }
}

/// Renders the page from the result, its context and its map pictures ([`report_maps`]).
pub fn report_html(r: &DepthResult, ctx: &ReportContext, maps: ReportMaps) -> String {
    ReportPage::new(r, ctx, maps).html(&ctx.summary)
}

/// The page rendered but for the run's summary: everything that costs (the maps, the
/// contact sheet's data URI, the pixel inspector's focus curves and fits, the mesh, the
/// JSON) is done here, so that it can run beside the outputs' writing and the summary
/// (which counts it) is put in last.
pub struct ReportPage {
    /// Up to the summary's `<pre>`.
    head: String,
    /// From the end of the summary's `<pre>` on.
    tail: String,
}

impl ReportPage {
    /// Renders the page from the result, its context (its `summary` is not read) and its map
    /// pictures ([`report_maps`]).
    pub fn new(r: &DepthResult, ctx: &ReportContext, maps: ReportMaps) -> ReportPage {
        let (w, h) = (r.width, r.height);
        let layers = maps.layers;
        let ((sj, mj), sheet_uri) = rayon::join(
            || (samples_json(r, ctx), mesh_json(r, ctx)),
            || ctx.sheet_png.as_deref().map(data_uri),
        );
        let data = json!({
            "title": ctx.title,
            "method": ctx.method,
            "width": w,
            "height": h,
            "n_focus": r.n_focus,
            "n_apertures": r.n_apertures,
            "f_numbers": ctx.f_numbers,
            "focus_distances_m": ctx.focus_distances_m,
            "frame_names": ctx.frame_names,
            "credibility_threshold": ctx.credibility_threshold,
            "weights": r.aperture_weights,
            "layers": layers,
            "samples": sj,
            "mesh": mj,
        });
        let mut head = String::with_capacity(1 << 20);
        head.push_str("<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n<meta name=\"viewport\" content=\"width=device-width,initial-scale=1\">\n<title>");
        head.push_str(&escape(&ctx.title));
        head.push_str("</title>\n<style>");
        head.push_str(include_str!("assets/report.css"));
        head.push_str("</style></head><body>\n<h1>");
        head.push_str(&escape(&ctx.title));
        head.push_str("</h1>\n");
        head.push_str(include_str!("assets/report_body.html"));
        if let Some(sheet_uri) = sheet_uri {
            head.push_str(
                "<section><h2>Input frames and maps</h2><img id=\"sheet\" alt=\"contact sheet\" src=\"",
            );
            head.push_str(&sheet_uri);
            head.push_str("\"></section>\n");
        }
        head.push_str("<section><h2>Run</h2><pre id=\"summary\">");
        let mut tail = String::with_capacity(1 << 20);
        tail.push_str("</pre></section>\n<pre id=\"selftest-result\" hidden></pre>\n");
        // JSON inside a script element: only "</" could end it early.
        tail.push_str("<script type=\"application/json\" id=\"data\">");
        tail.push_str(&script_json(&data));
        tail.push_str("</script>\n<script>");
        tail.push_str(include_str!("assets/report.js"));
        tail.push_str("</script>\n</body></html>\n");
        ReportPage { head, tail }
    }

    /// The whole page, with `summary` (one line each) in its place.
    pub fn html(&self, summary: &[String]) -> String {
        let mut html = Vec::with_capacity(self.head.len() + self.tail.len() + 4096);
        self.write(&mut html, summary)
            .expect("writing into memory does not fail");
        String::from_utf8(html).expect("the page's pieces are UTF-8")
    }

    /// Writes the whole page into `out`, with `summary` (one line each) in its place.
    pub fn write(&self, out: &mut dyn std::io::Write, summary: &[String]) -> std::io::Result<()> {
        out.write_all(self.head.as_bytes())?;
        for l in summary {
            out.write_all(escape(l).as_bytes())?;
            out.write_all(b"\n")?;
        }
        out.write_all(self.tail.as_bytes())
    }
}

/// `value` as compact JSON (`value.to_string()`) that a script element can hold ("</"
/// written "<\/"), an object's members serialised across the cores: the page's JSON is
/// megabytes of data URIs and numbers.
fn script_json(value: &Value) -> String {
    let escape = |s: String| s.replace("</", "<\\/");
    let Value::Object(map) = value else {
        return escape(value.to_string());
    };
    let members: Vec<(&String, &Value)> = map.iter().collect();
    let parts: Vec<String> = members
        .into_par_iter()
        .map(|(k, v)| escape(format!("{}:{v}", Value::String(k.clone()))))
        .collect();
    format!("{{{}}}", parts.join(","))
}

/// Colours of the range classes (in range, nearer, beyond).
const RANGE_COLOURS: [[u8; 3]; 3] = [[0, 0, 0], [60, 120, 255], [255, 80, 60]];

/// Colours class c of each pixel with `palette[c]`.
fn mask_rgb(
    w: usize,
    h: usize,
    classes: impl Iterator<Item = u8>,
    palette: &[[u8; 3]],
) -> RgbImage {
    let mut img = RgbImage::new(w, h);
    for (i, c) in classes.enumerate() {
        let col = palette[(c as usize).min(palette.len() - 1)];
        img.data[3 * i..3 * i + 3].copy_from_slice(&col);
    }
    img
}

fn layer(key: &str, label: &str, uri: String, legend: Value) -> Value {
    json!({ "key": key, "label": label, "src": uri, "legend": legend })
}

fn classes(entries: &[([u8; 3], &str)]) -> Value {
    json!({
        "classes": entries
            .iter()
            .map(|(c, l)| json!([format!("rgb({},{},{})", c[0], c[1], c[2]), l]))
            .collect::<Vec<_>>()
    })
}

/// A turbo colour bar (a gradient as CSS stops) with ticks at fractions 0..1.
fn turbo_legend(ticks: Vec<(f32, String)>, unit: &str) -> Value {
    let stops: Vec<String> = (0..=16)
        .map(|i| {
            let c = turbo(i as f32 / 16.0);
            format!(
                "rgb({},{},{}) {:.2}%",
                c[0],
                c[1],
                c[2],
                100.0 * i as f32 / 16.0
            )
        })
        .collect();
    json!({
        "gradient": format!("linear-gradient(to right,{})", stops.join(",")),
        "ticks": ticks.iter().map(|(f, l)| json!([f, l])).collect::<Vec<_>>(),
        "unit": unit,
    })
}

/// The depth colour bar: focus steps 0..hi, labelled in metres when the distances are known.
fn depth_legend(hi: f32, distances: Option<&[f64]>) -> Value {
    let n_ticks = 6;
    let ticks: Vec<(f32, String)> = (0..=n_ticks)
        .map(|i| {
            let k = (hi * i as f32 / n_ticks as f32).round();
            let label = match distances.and_then(|d| d.get(k as usize)) {
                Some(&z) => format_metres(z),
                None => format!("{k:.0}"),
            };
            (k / hi, label)
        })
        .collect();
    let unit = if distances.is_some() {
        "metres (colour follows the focus step)"
    } else {
        "focus steps (0 = nearest focus)"
    };
    turbo_legend(ticks, unit)
}

fn format_metres(z: f64) -> String {
    if z < 1.0 {
        format!("{:.0} mm", z * 1000.0)
    } else {
        format!("{z:.2} m")
    }
}

fn round3(v: f32) -> Value {
    if v.is_finite() {
        json!((v as f64 * 1000.0).round() / 1000.0)
    } else {
        Value::Null
    }
}

/// The sample pixels: their surfaces quantised to 8 bits of their own maximum, the Gaussian
/// fitted to each aperture's curve (and to the combined curve of the dual method), and the
/// maps' values there.
fn samples_json(r: &DepthResult, ctx: &ReportContext) -> Value {
    let s = &r.samples;
    let (n, m) = (s.n_focus, s.n_apertures);
    let half = if ctx.method == "thesis" { 1 } else { 2 };
    // Each sampled pixel's scale, quantised curve, fits and values, across the cores (the
    // fits are most of the page's own cost); gathered in order.
    let per_sample: Vec<(Value, Vec<u8>, Value, Value)> = (0..s.len())
        .into_par_iter()
        .map(|i| {
            let vals = &s.values[i * n * m..(i + 1) * n * m];
            let max = vals
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(0f32, f32::max);
            let inv = if max > 0.0 { 255.0 / max } else { 0.0 };
            let q: Vec<u8> = vals
                .iter()
                .map(|&v| (v.max(0.0) * inv).round().min(255.0) as u8)
                .collect();
            let mut f: Vec<Value> = (0..m)
                .map(|a| {
                    let g = fit_curve(&s.curve(i, a), half);
                    json!([
                        round3(g.mean),
                        round3(g.sigma),
                        round3(g.amplitude / max.max(1e-30))
                    ])
                })
                .collect();
            if ctx.method != "thesis" {
                let comb = s.combined_curve(i, &r.aperture_weights);
                let cmax = comb.iter().copied().fold(0f32, f32::max).max(1e-30);
                let g = fit_curve(&comb, half);
                f.push(json!([
                    round3(g.mean),
                    round3(g.sigma),
                    round3(g.amplitude / cmax)
                ]));
            }
            let (x, y) = s.pixel(i);
            let p = y * r.width + x;
            let frame = r.source_frame.get(p).copied().unwrap_or(0) as usize;
            let at = json!([
                round3(r.initial.data[p]),
                round3(r.inpainted.data[p]),
                round3(r.focus_index.data[p]),
                round3(r.credibility.data[p]),
                r.unreliable[p] as u8,
                r.range[p],
                frame,
                r.depth_m
                    .as_ref()
                    .map_or(Value::Null, |d| round3(d.data[p])),
            ]);
            (json!(max), q, Value::Array(f), at)
        })
        .collect();
    let mut scale = Vec::with_capacity(s.len());
    let mut q = Vec::with_capacity(s.values.len());
    let mut fits = Vec::with_capacity(s.len());
    let mut at = Vec::with_capacity(s.len());
    for (sc, qs, f, a) in per_sample {
        scale.push(sc);
        q.extend_from_slice(&qs);
        fits.push(f);
        at.push(a);
    }
    json!({
        "stride": s.stride,
        "cols": s.cols,
        "rows": s.rows,
        "scale": scale,
        "q": base64(&q),
        "fits": fits,
        "at": at,
    })
}

/// The 3D view's grid: every `step` pixels, depth as 16-bit values (millimetres when metric,
/// else focus index × 1000 + 1; 0 = no value), the focus index likewise (the mesh is cut
/// where it jumps), coloured from the all-in-focus image.
fn mesh_json(r: &DepthResult, ctx: &ReportContext) -> Value {
    let (w, h) = (r.width, r.height);
    let step = ((w * h) as f64 / MESH_MAX_VERTICES as f64)
        .sqrt()
        .ceil()
        .max(1.0) as usize;
    let (gw, gh) = (w.div_ceil(step), h.div_ceil(step));
    let metric = r.depth_m.is_some() && ctx.intrinsics.is_some();
    let mut depth = Vec::with_capacity(gw * gh * 2);
    let mut index = Vec::with_capacity(gw * gh * 2);
    let mut rgb = Vec::with_capacity(gw * gh * 3);
    for gy in 0..gh {
        for gx in 0..gw {
            let (x, y) = ((gx * step).min(w - 1), (gy * step).min(h - 1));
            let p = y * w + x;
            let d = r.focus_index.data[p];
            let iv = if d.is_finite() {
                ((d.max(0.0) * 1000.0).round() + 1.0).min(65535.0) as u16
            } else {
                0
            };
            index.extend_from_slice(&iv.to_le_bytes());
            let v = if metric {
                let z = r.depth_m.as_ref().map_or(f32::NAN, |d| d.data[p]);
                if z.is_finite() && z > 0.0 && z * 1000.0 < 65535.0 {
                    (z * 1000.0).round().max(1.0) as u16
                } else {
                    0
                }
            } else if r.range[p] == 0 {
                iv
            } else {
                0
            };
            depth.extend_from_slice(&v.to_le_bytes());
            rgb.extend_from_slice(&r.all_in_focus.data[3 * p..3 * p + 3]);
        }
    }
    json!({
        "step": step,
        "gw": gw,
        "gh": gh,
        "metric": metric,
        "intrinsics": if metric { json!(ctx.intrinsics) } else { Value::Null },
        "depth": base64(&depth),
        "index": base64(&index),
        "rgb": base64(&rgb),
    })
}

pub fn data_uri(png: &[u8]) -> String {
    format!("data:image/png;base64,{}", base64(png))
}

pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Standard base64 (RFC 4648) with padding.
pub fn base64(data: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = vec![0u8; data.len().div_ceil(3) * 4];
    // Whole 3-byte groups into 4 characters each, in pieces across the cores (the page holds
    // megabytes of PNGs); then the padded tail.
    const GROUPS: usize = 16 * 1024;
    let whole = data.len() / 3;
    out[..whole * 4]
        .par_chunks_mut(4 * GROUPS)
        .zip(data[..whole * 3].par_chunks(3 * GROUPS))
        .for_each(|(o, d)| {
            for (o, c) in o.chunks_exact_mut(4).zip(d.chunks_exact(3)) {
                let n = (c[0] as u32) << 16 | (c[1] as u32) << 8 | c[2] as u32;
                o[0] = T[(n >> 18) as usize & 63];
                o[1] = T[(n >> 12) as usize & 63];
                o[2] = T[(n >> 6) as usize & 63];
                o[3] = T[n as usize & 63];
            }
        });
    let rest = &data[whole * 3..];
    if !rest.is_empty() {
        let n = (rest[0] as u32) << 16 | (*rest.get(1).unwrap_or(&0) as u32) << 8;
        let o = &mut out[whole * 4..];
        o[0] = T[(n >> 18) as usize & 63];
        o[1] = T[(n >> 12) as usize & 63];
        o[2] = if rest.len() > 1 {
            T[(n >> 6) as usize & 63]
        } else {
            b'='
        };
        o[3] = b'=';
    }
    String::from_utf8(out).expect("base64 is ASCII")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_of_known_strings() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
        assert_eq!(base64(b"fooba"), "Zm9vYmE=");
        assert_eq!(base64(&[0xff, 0xfe, 0xfd, 0x00]), "//79AA==");
    }

    #[test]
    fn base64_in_pieces_equals_the_one_group_at_a_time_encoding() {
        // Longer than one piece (16 Ki groups), and every tail length.
        const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        for len in [3 * 16 * 1024 * 2 + 1, 100_000, 100_001, 100_002] {
            let data: Vec<u8> = (0..len).map(|i| (i * 7 + i / 251) as u8).collect();
            let mut plain = String::new();
            for c in data.chunks(3) {
                let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
                let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
                for (j, shift) in [18, 12, 6, 0].into_iter().enumerate() {
                    plain.push(if j <= c.len() {
                        T[(n >> shift) as usize & 63] as char
                    } else {
                        '='
                    });
                }
            }
            assert_eq!(base64(&data), plain, "{len}");
        }
    }

    #[test]
    fn escapes_markup() {
        assert_eq!(
            escape("<a href=\"x\">&</a>"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&lt;/a&gt;"
        );
    }

    #[test]
    fn script_json_is_the_compact_json_with_its_end_tags_broken() {
        let v = json!({
            "title": "a \"quoted\" </script> title\n",
            "b": [1.5, null, {"x": "</", "y": [true, 2]}],
            "a": {"nested": "é ✓"},
            "layers": [],
        });
        let plain = v.to_string().replace("</", "<\\/");
        assert_eq!(script_json(&v), plain);
        assert!(!script_json(&v).contains("</"));
        assert_eq!(script_json(&json!([1, "</"])), "[1,\"<\\/\"]");
    }
}
