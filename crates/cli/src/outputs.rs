//! The files `dualbracket depth` writes (DESIGN.md §5; the names are a contract), all
//! atomically, plus the contact sheet and a self-contained report page. An existing output
//! folder is only written into with `--force`, and never where an output would replace an
//! input frame.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use dualbracket_core::image::{Plane, RgbImage};
use dualbracket_core::DepthResult;
use dualbracket_io::write;

/// Contracted output names.
pub const FOCUS_INDEX: &str = "focus_index.tiff";
pub const DEPTH_M: &str = "depth_m.tiff";
pub const DEPTH_MM: &str = "depth_mm.png";
pub const CONFIDENCE: &str = "confidence.tiff";
pub const UNRELIABLE: &str = "unreliable.png";
pub const INITIAL_INDEX: &str = "initial_index.tiff";
pub const INPAINTED_INDEX: &str = "inpainted_index.tiff";
pub const ALL_IN_FOCUS: &str = "all_in_focus.png";
pub const REPORT: &str = "report.html";
pub const CONTACT_SHEET: &str = "contact_sheet.png";
pub const ALL: [&str; 10] = [
    FOCUS_INDEX,
    DEPTH_M,
    DEPTH_MM,
    CONFIDENCE,
    UNRELIABLE,
    INITIAL_INDEX,
    INPAINTED_INDEX,
    ALL_IN_FOCUS,
    REPORT,
    CONTACT_SHEET,
];

/// Checks that `out` may be written: refuses an existing folder that already holds outputs
/// unless `force`, and always refuses to overwrite any of `inputs`.
pub fn prepare_out_dir(out: &Path, force: bool, inputs: &[PathBuf]) -> Result<()> {
    if out.exists() && !out.is_dir() {
        bail!("{}: exists and is not a folder", out.display());
    }
    if out.is_dir() && !force {
        let existing: Vec<&str> = ALL
            .iter()
            .copied()
            .filter(|n| out.join(n).exists())
            .collect();
        if !existing.is_empty() {
            bail!(
                "{}: already holds results ({}); pass --force to replace them",
                out.display(),
                existing.join(", ")
            );
        }
    }
    write::ensure_dir(out)?;
    let canon_out = out
        .canonicalize()
        .with_context(|| format!("{}", out.display()))?;
    for input in inputs {
        if let (Some(dir), Some(name)) = (input.parent(), input.file_name()) {
            if dir.canonicalize().ok().as_deref() == Some(canon_out.as_path())
                && ALL.iter().any(|n| std::ffi::OsStr::new(n) == name)
            {
                bail!(
                    "{}: an output would overwrite this input frame; choose another --out",
                    input.display()
                );
            }
        }
    }
    Ok(())
}

/// Metres → 16-bit millimetres, 0 = no value.
pub fn depth_to_mm(depth_m: &Plane) -> Vec<u16> {
    depth_m
        .data
        .iter()
        .map(|&z| {
            let mm = z as f64 * 1000.0;
            if mm.is_finite() && mm >= 0.5 && mm <= 65535.0 {
                mm.round() as u16
            } else {
                0
            }
        })
        .collect()
}

/// Writes every contracted file for `result` into `out`.
pub fn write_depth_outputs(out: &Path, r: &DepthResult) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let mut put = |name: &str| -> PathBuf {
        let p = out.join(name);
        written.push(p.clone());
        p
    };
    write::write_tiff_f32(&put(FOCUS_INDEX), &r.focus_index)?;
    write::write_tiff_f32(&put(INITIAL_INDEX), &r.initial)?;
    write::write_tiff_f32(&put(INPAINTED_INDEX), &r.inpainted)?;
    write::write_tiff_f32(&put(CONFIDENCE), &r.credibility)?;
    let mask: Vec<u8> = r
        .unreliable
        .iter()
        .map(|&u| if u { 255 } else { 0 })
        .collect();
    write::write_png_gray8(&put(UNRELIABLE), r.width, r.height, &mask)?;
    write::write_png_rgb8(&put(ALL_IN_FOCUS), &r.all_in_focus)?;
    if let Some(d) = &r.depth_m {
        write::write_tiff_f32(&put(DEPTH_M), d)?;
        write::write_png_gray16(&put(DEPTH_MM), r.width, r.height, &depth_to_mm(d))?;
    }
    Ok(written)
}

/// Writes the contact sheet PNG and a self-contained report page embedding it.
pub fn write_sheet_and_report(
    out: &Path,
    sheet: &RgbImage,
    title: &str,
    summary_lines: &[String],
) -> Result<()> {
    let sheet_path = out.join(CONTACT_SHEET);
    write::write_png_rgb8(&sheet_path, sheet)?;
    let png = std::fs::read(&sheet_path).with_context(|| format!("{}", sheet_path.display()))?;
    let mut html = String::new();
    html.push_str("<!doctype html><html><head><meta charset=\"utf-8\"><title>");
    html.push_str(&escape(title));
    html.push_str("</title><style>body{background:#18181c;color:#eee;font-family:sans-serif;margin:1.5em}img{max-width:100%}pre{background:#222;padding:1em}</style></head><body><h1>");
    html.push_str(&escape(title));
    html.push_str("</h1><img alt=\"contact sheet\" src=\"data:image/png;base64,");
    html.push_str(&base64(&png));
    html.push_str("\"><pre>");
    for l in summary_lines {
        html.push_str(&escape(l));
        html.push('\n');
    }
    html.push_str("</pre></body></html>\n");
    write::write_bytes(&out.join(REPORT), html.as_bytes())?;
    Ok(())
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn base64(data: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        s.push(T[(n >> 18) as usize & 63] as char);
        s.push(T[(n >> 12) as usize & 63] as char);
        s.push(if c.len() > 1 {
            T[(n >> 6) as usize & 63] as char
        } else {
            '='
        });
        s.push(if c.len() > 2 {
            T[n as usize & 63] as char
        } else {
            '='
        });
    }
    s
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
    }

    #[test]
    fn millimetres_with_no_value_as_zero() {
        let p = Plane::from_vec(4, 1, vec![0.25, f32::INFINITY, 70.0, f32::NAN]);
        assert_eq!(depth_to_mm(&p), vec![250, 0, 0, 0]);
    }
}
