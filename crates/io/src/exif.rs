//! EXIF metadata of a frame (kamadak-exif): the exposure (FNumber, ExposureTime, ISO),
//! the lens (FocalLength, FocalLengthIn35mmFilm), DateTimeOriginal, Orientation, and the
//! focus distance in metres from the standard SubjectDistance (0x9206) or from Canon's
//! maker note, ShotInfo (tag 0x0004) entries 19/20 = FocusDistanceUpper/Lower in cm
//! (ExifTool's Canon ShotInfo table; 65535 = infinity, 0 = not recorded). The maker note
//! is parsed by hand from the raw TIFF buffer, every offset bounds-checked, so a corrupt
//! or foreign maker note yields `None`, never a panic. Missing or unreadable EXIF is not
//! an error: every field is an `Option`.

use std::fs::File;
use std::io::BufReader;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use ::exif::{In, Tag, Value};

/// What the EXIF of one frame says; `None` where a field is absent or malformed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExifInfo {
    pub make: Option<String>,
    pub model: Option<String>,
    pub f_number: Option<f64>,
    pub focal_length_mm: Option<f64>,
    pub focal_length_35mm: Option<f64>,
    pub exposure_time_s: Option<f64>,
    pub iso: Option<f64>,
    /// As written, "YYYY:MM:DD HH:MM:SS".
    pub date_time_original: Option<String>,
    /// EXIF orientation 1..=8 (1 = as stored).
    pub orientation: Option<u32>,
    /// Standard SubjectDistance (0x9206), metres; infinite when the tag says infinity.
    pub subject_distance_m: Option<f64>,
    /// Canon ShotInfo FocusDistanceUpper, metres (infinite for 65535).
    pub canon_focus_distance_upper_m: Option<f64>,
    /// Canon ShotInfo FocusDistanceLower, metres (infinite for 65535).
    pub canon_focus_distance_lower_m: Option<f64>,
}

impl ExifInfo {
    /// Best focus distance estimate, metres, finite and positive: the Canon maker note
    /// (midpoint of upper and lower, or upper alone) first, else SubjectDistance.
    pub fn focus_distance_m(&self) -> Option<f64> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        match (
            self.canon_focus_distance_upper_m,
            self.canon_focus_distance_lower_m,
        ) {
            (Some(u), Some(l)) if ok(u) && ok(l) => return Some(0.5 * (u + l)),
            (Some(u), _) if ok(u) => return Some(u),
            _ => {}
        }
        self.subject_distance_m.filter(|&v| ok(v))
    }

    /// Where [`focus_distance_m`](Self::focus_distance_m) came from, for assumption lines.
    pub fn focus_distance_source(&self) -> Option<&'static str> {
        let ok = |v: Option<f64>| v.is_some_and(|v| v.is_finite() && v > 0.0);
        if ok(self.canon_focus_distance_upper_m) {
            Some("Canon maker note ShotInfo FocusDistanceUpper/Lower")
        } else if ok(self.subject_distance_m) {
            Some("EXIF SubjectDistance")
        } else {
            None
        }
    }
}

/// Reads the EXIF of a JPEG, TIFF or PNG (eXIf). `None` when the file has none or it
/// cannot be parsed.
pub fn read_exif(path: &Path) -> Option<ExifInfo> {
    let file = File::open(path).ok()?;
    let parsed = catch_unwind(AssertUnwindSafe(|| {
        let mut r = BufReader::new(file);
        ::exif::Reader::new().read_from_container(&mut r).ok()
    }))
    .ok()
    .flatten()?;
    catch_unwind(AssertUnwindSafe(|| info_from_exif(&parsed))).ok()
}

/// Parses raw TIFF-structured EXIF bytes (as in a JPEG APP1 after "Exif\0\0").
pub fn read_exif_raw(tiff: Vec<u8>) -> Option<ExifInfo> {
    let parsed = catch_unwind(AssertUnwindSafe(|| {
        ::exif::Reader::new().read_raw(tiff).ok()
    }))
    .ok()
    .flatten()?;
    catch_unwind(AssertUnwindSafe(|| info_from_exif(&parsed))).ok()
}

fn field(e: &::exif::Exif, tag: Tag) -> Option<&Value> {
    e.get_field(tag, In::PRIMARY).map(|f| &f.value)
}

fn first_f64(v: &Value) -> Option<f64> {
    let x = match v {
        Value::Rational(r) => r.first().filter(|r| r.denom != 0).map(|r| r.to_f64()),
        Value::SRational(r) => r.first().filter(|r| r.denom != 0).map(|r| r.to_f64()),
        Value::Short(s) => s.first().map(|&s| s as f64),
        Value::Long(s) => s.first().map(|&s| s as f64),
        Value::Float(s) => s.first().map(|&s| s as f64),
        Value::Double(s) => s.first().copied(),
        _ => None,
    }?;
    x.is_finite().then_some(x)
}

fn positive(v: Option<f64>) -> Option<f64> {
    v.filter(|&x| x.is_finite() && x > 0.0)
}

fn ascii(v: &Value) -> Option<String> {
    match v {
        Value::Ascii(parts) => {
            let s = parts.first()?;
            let s = String::from_utf8_lossy(s);
            let s = s.trim_matches(|c: char| c == '\0' || c.is_whitespace());
            (!s.is_empty()).then(|| s.to_string())
        }
        _ => None,
    }
}

fn info_from_exif(e: &::exif::Exif) -> ExifInfo {
    let num = |tag| field(e, tag).and_then(first_f64);
    let subject_distance_m = match field(e, Tag::SubjectDistance) {
        // EXIF: numerator 0xFFFFFFFF = infinity, 0 = unknown.
        Some(Value::Rational(r)) => r.first().and_then(|r| {
            if r.num == u32::MAX {
                Some(f64::INFINITY)
            } else if r.num == 0 || r.denom == 0 {
                None
            } else {
                Some(r.to_f64())
            }
        }),
        Some(v) => positive(first_f64(v)),
        None => None,
    };
    let make = field(e, Tag::Make).and_then(ascii);
    let (upper, lower) = if make
        .as_deref()
        .is_some_and(|m| m.to_ascii_lowercase().starts_with("canon"))
    {
        match field(e, Tag::MakerNote) {
            Some(Value::Undefined(bytes, offset)) => {
                canon_focus_distance(e.buf(), *offset as usize, bytes.len(), e.little_endian())
            }
            _ => (None, None),
        }
    } else {
        (None, None)
    };
    ExifInfo {
        model: field(e, Tag::Model).and_then(ascii),
        make,
        f_number: positive(num(Tag::FNumber)),
        focal_length_mm: positive(num(Tag::FocalLength)),
        focal_length_35mm: positive(num(Tag::FocalLengthIn35mmFilm)),
        exposure_time_s: positive(num(Tag::ExposureTime)),
        iso: positive(num(Tag::PhotographicSensitivity)),
        date_time_original: field(e, Tag::DateTimeOriginal).and_then(ascii),
        orientation: num(Tag::Orientation).map(|o| o as u32),
        subject_distance_m,
        canon_focus_distance_upper_m: upper,
        canon_focus_distance_lower_m: lower,
    }
}

fn rd_u16(buf: &[u8], at: usize, le: bool) -> Option<u16> {
    let b = buf.get(at..at.checked_add(2)?)?;
    Some(if le {
        u16::from_le_bytes([b[0], b[1]])
    } else {
        u16::from_be_bytes([b[0], b[1]])
    })
}

fn rd_u32(buf: &[u8], at: usize, le: bool) -> Option<u32> {
    let b = buf.get(at..at.checked_add(4)?)?;
    let b = [b[0], b[1], b[2], b[3]];
    Some(if le {
        u32::from_le_bytes(b)
    } else {
        u32::from_be_bytes(b)
    })
}

/// Canon maker note: a bare IFD at `note_offset` of the TIFF buffer whose value offsets are
/// relative to the TIFF header. Returns ShotInfo[19], ShotInfo[20] in metres.
pub(crate) fn canon_focus_distance(
    tiff: &[u8],
    note_offset: usize,
    note_len: usize,
    le: bool,
) -> (Option<f64>, Option<f64>) {
    let none = (None, None);
    let Some(note_end) = note_offset.checked_add(note_len) else {
        return none;
    };
    if note_end > tiff.len() {
        return none;
    }
    let Some(count) = rd_u16(tiff, note_offset, le) else {
        return none;
    };
    if count == 0 || count > 512 || 2 + 12 * count as usize > note_len {
        return none;
    }
    for i in 0..count as usize {
        let entry = note_offset + 2 + 12 * i;
        let (Some(tag), Some(typ), Some(n)) = (
            rd_u16(tiff, entry, le),
            rd_u16(tiff, entry + 2, le),
            rd_u32(tiff, entry + 4, le),
        ) else {
            return none;
        };
        if tag != 0x0004 {
            continue;
        }
        // SHORT or SSHORT array of at least 21 entries (index 0 is its size in bytes).
        if !(typ == 3 || typ == 8) || n < 21 {
            return none;
        }
        let Some(data_at) = rd_u32(tiff, entry + 8, le) else {
            return none;
        };
        let data_at = data_at as usize;
        let conv = |raw: u16| -> Option<f64> {
            match raw {
                0 => None,
                u16::MAX => Some(f64::INFINITY),
                v => Some(v as f64 / 100.0),
            }
        };
        let upper = rd_u16(tiff, data_at.saturating_add(2 * 19), le).and_then(conv);
        // ExifTool extracts Lower only when Upper is non-zero.
        let lower = upper.and(rd_u16(tiff, data_at.saturating_add(2 * 20), le).and_then(conv));
        return (upper, lower);
    }
    none
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A little-endian maker-note IFD with a ShotInfo array at a given TIFF offset.
    fn note_with_shot_info(upper: u16, lower: u16) -> Vec<u8> {
        // TIFF buffer: 8 header bytes, maker note at 8 (2 + 12 + 4 bytes), ShotInfo after.
        let mut t = vec![b'I', b'I', 42, 0, 8, 0, 0, 0];
        let shot_at = 8 + 18;
        t.extend_from_slice(&1u16.to_le_bytes());
        t.extend_from_slice(&4u16.to_le_bytes());
        t.extend_from_slice(&3u16.to_le_bytes());
        t.extend_from_slice(&34u32.to_le_bytes());
        t.extend_from_slice(&(shot_at as u32).to_le_bytes());
        t.extend_from_slice(&0u32.to_le_bytes());
        let mut shot = [0u16; 34];
        shot[0] = 68;
        shot[19] = upper;
        shot[20] = lower;
        for s in shot {
            t.extend_from_slice(&s.to_le_bytes());
        }
        t
    }

    #[test]
    fn canon_shot_info_focus_distance() {
        let t = note_with_shot_info(123, 119);
        let (u, l) = canon_focus_distance(&t, 8, 18, true);
        assert_eq!(u, Some(1.23));
        assert_eq!(l, Some(1.19));
        let t = note_with_shot_info(65535, 300);
        assert_eq!(canon_focus_distance(&t, 8, 18, true).0, Some(f64::INFINITY));
        let t = note_with_shot_info(0, 300);
        assert_eq!(canon_focus_distance(&t, 8, 18, true), (None, None));
    }

    #[test]
    fn canon_parse_is_bounds_checked() {
        let t = note_with_shot_info(123, 119);
        for cut in 0..t.len() {
            let _ = canon_focus_distance(&t[..cut], 8, 18, true);
        }
        let _ = canon_focus_distance(&t, usize::MAX - 3, 18, true);
        let _ = canon_focus_distance(&t, 8, usize::MAX, true);
    }
}
