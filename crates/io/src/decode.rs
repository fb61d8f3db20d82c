//! Frame decoding: JPEG (our own decoder for the common sequential file, [`crate::jpeg`],
//! zune-jpeg for the rest), PNG 8/16-bit (png) and TIFF 8/16-bit integer or
//! 32-bit float (tiff) into a [`Frame`] whose luma is Y = 0.299 R + 0.587 G + 0.114 B with
//! channels scaled to [0, 1] (8-bit ÷ 255, 16-bit ÷ 65535; grey frames as they are, float
//! grey unscaled), plus the 8-bit RGB when asked (16-bit → 8-bit by rounding v/257). The
//! format is found from the magic bytes, never the extension; declared dimensions are
//! capped ([`MAX_SIDE`], [`MAX_PIXELS`]) before anything is allocated, and every failure is
//! an [`IoError`] naming the file (third-party decoders run under `catch_unwind`, so even
//! a decoder bug on hostile input becomes an error, not a crash). A luma-only JPEG uses
//! the decoder's own Y channel (JPEG's Y is BT.601 luma already), which skips colour
//! conversion; it can differ from the RGB path's luma by a rounding step.
//!
//! Also the readers for the project's own auxiliary maps: [`read_tiff_f32`] (maps written
//! by `write_tiff_f32`), [`read_png_gray8`] (masks) and [`read_pfm`] (light-field ground truth).

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use dualbracket_core::luminance::{codes_to_luma, luma_rgb8, LumaSum, W_B, W_G, W_R};
use dualbracket_core::{buffers, Frame, LoadRequest, LumaCodes, Plane, RgbImage};

use crate::error::IoError;

/// Largest accepted width or height, pixels.
pub const MAX_SIDE: usize = 65_535;
/// Largest accepted pixel count (100 megapixels).
pub const MAX_PIXELS: usize = 100_000_000;
/// Largest file read into memory whole (JPEG, PFM), bytes.
const MAX_FILE_BYTES: u64 = 1 << 30;

/// Image container recognised from the first bytes of a file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageFormat {
    Jpeg,
    Png,
    Tiff,
}

/// Recognises JPEG, PNG and TIFF (classic and BigTIFF) by their signatures.
pub fn sniff_format(head: &[u8]) -> Option<ImageFormat> {
    if head.len() >= 3 && head[..3] == [0xFF, 0xD8, 0xFF] {
        Some(ImageFormat::Jpeg)
    } else if head.len() >= 8 && head[..8] == [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A] {
        Some(ImageFormat::Png)
    } else if head.len() >= 4
        && (head[..4] == [b'I', b'I', 42, 0]
            || head[..4] == [b'M', b'M', 0, 42]
            || head[..4] == [b'I', b'I', 43, 0]
            || head[..4] == [b'M', b'M', 0, 43])
    {
        Some(ImageFormat::Tiff)
    } else {
        None
    }
}

/// Names a few formats we recognise but do not read, for a clearer message.
fn describe_unknown(head: &[u8]) -> String {
    let known: &[(&[u8], &str)] = &[
        (b"GIF8", "GIF"),
        (b"BM", "BMP"),
        (b"RIFF", "RIFF/WebP"),
        (b"P5", "PGM"),
        (b"P6", "PPM"),
        (b"Pf", "PFM"),
        (b"PF", "PFM"),
        (b"FUJIFILM", "Fujifilm RAF"),
    ];
    for (magic, name) in known {
        if head.starts_with(magic) {
            return format!("{name} files are not supported (use JPEG, PNG or TIFF)");
        }
    }
    if head.len() >= 12 && &head[4..8] == b"ftyp" {
        return "HEIF/ISO-BMFF files are not supported (use JPEG, PNG or TIFF)".into();
    }
    if head.is_empty() {
        return "empty file".into();
    }
    let shown: Vec<String> = head.iter().take(8).map(|b| format!("{b:02x}")).collect();
    format!(
        "not a JPEG, PNG or TIFF file (starts with {})",
        shown.join(" ")
    )
}

fn read_head(path: &Path, n: usize) -> Result<Vec<u8>, IoError> {
    let mut f = File::open(path).map_err(|e| IoError::io(path, e))?;
    let mut head = Vec::with_capacity(n);
    (&mut f)
        .take(n as u64)
        .read_to_end(&mut head)
        .map_err(|e| IoError::io(path, e))?;
    Ok(head)
}

/// Finds the format of `path` from its first bytes; an unknown signature is a decode error.
pub fn detect_format(path: &Path) -> Result<ImageFormat, IoError> {
    let head = read_head(path, 16)?;
    match sniff_format(&head) {
        Some(f) => Ok(f),
        None => {
            let msg = describe_unknown(&head);
            if msg.contains("not supported") {
                Err(IoError::unsupported(path, msg))
            } else {
                Err(IoError::decode(path, msg))
            }
        }
    }
}

fn check_dims(path: &Path, width: usize, height: usize) -> Result<(), IoError> {
    if width == 0 || height == 0 {
        return Err(IoError::decode(
            path,
            format!("image has zero size ({width}×{height})"),
        ));
    }
    if width > MAX_SIDE || height > MAX_SIDE {
        return Err(IoError::limits(
            path,
            format!("{width}×{height} pixels: each side must be at most {MAX_SIDE}"),
        ));
    }
    if width.saturating_mul(height) > MAX_PIXELS {
        return Err(IoError::limits(
            path,
            format!(
                "{width}×{height} = {} pixels is more than {MAX_PIXELS}",
                width.saturating_mul(height)
            ),
        ));
    }
    Ok(())
}

/// Pixels of more than this many bytes are only taken for a file that can hold them.
const PLAUSIBLE_FREE_BYTES: usize = 64 << 20;
/// The most pixel bytes a PNG's byte can hold: deflate expands at most 1032:1.
const PNG_EXPANSION: u64 = 1100;
/// The most pixel bytes a TIFF's byte can hold: LZW expands at most about 2700:1 (deflate
/// 1032:1, PackBits 64:1).
const TIFF_EXPANSION: u64 = 4096;
/// The most (RGB) pixel bytes a JPEG's byte can hold: every 8 × 8 block takes one bit at
/// least (a Huffman code for its DC), so 512 pixels a byte, 3 bytes each.
const JPEG_EXPANSION: u64 = 3 * 512;

/// Refuses a file of `file_len` bytes that declares `pixel_bytes` of pixels, more than its
/// data can hold at `expansion` bytes a byte (a damaged or hostile header), before the memory
/// is taken; the pixels of a file up to [`PLAUSIBLE_FREE_BYTES`] are always decoded.
fn check_plausible(
    path: &Path,
    format: &str,
    file_len: u64,
    pixel_bytes: usize,
    expansion: u64,
) -> Result<(), IoError> {
    if pixel_bytes > PLAUSIBLE_FREE_BYTES && pixel_bytes as u64 > expansion * file_len {
        return Err(IoError::decode(
            path,
            format!(
                "{format} declares {pixel_bytes} bytes of pixels, more than its {file_len} bytes can hold"
            ),
        ));
    }
    Ok(())
}

fn file_len(path: &Path) -> Result<u64, IoError> {
    std::fs::metadata(path)
        .map(|m| m.len())
        .map_err(|e| IoError::io(path, e))
}

fn read_capped(path: &Path) -> Result<Vec<u8>, IoError> {
    let f = File::open(path).map_err(|e| IoError::io(path, e))?;
    let len = f.metadata().map_err(|e| IoError::io(path, e))?.len();
    if len > MAX_FILE_BYTES {
        return Err(IoError::limits(
            path,
            format!("file is {len} bytes, more than {MAX_FILE_BYTES}"),
        ));
    }
    let mut buf = Vec::with_capacity(len as usize);
    f.take(MAX_FILE_BYTES)
        .read_to_end(&mut buf)
        .map_err(|e| IoError::io(path, e))?;
    Ok(buf)
}

/// Runs a third-party decoder so that a panic inside it becomes a decode error.
fn guarded<T>(path: &Path, f: impl FnOnce() -> Result<T, IoError>) -> Result<T, IoError> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(_) => Err(IoError::decode(path, "decoder failed on malformed data")),
    }
}

/// Width and height from the file header only (cheap: no pixel data is decoded).
pub fn read_dimensions(path: &Path) -> Result<(usize, usize), IoError> {
    let (w, h) = match detect_format(path)? {
        ImageFormat::Jpeg => jpeg_dimensions(path)?,
        ImageFormat::Png => guarded(path, || {
            let f = File::open(path).map_err(|e| IoError::io(path, e))?;
            let mut dec = png::Decoder::new(BufReader::new(f));
            dec.set_limits(png::Limits { bytes: 1 << 20 });
            let info = dec.read_header_info().map_err(|e| png_error(path, e))?;
            Ok((info.width as usize, info.height as usize))
        })?,
        ImageFormat::Tiff => guarded(path, || {
            check_tiff_directory(path)?;
            let f = File::open(path).map_err(|e| IoError::io(path, e))?;
            let mut dec =
                tiff::decoder::Decoder::new(BufReader::new(f)).map_err(|e| tiff_error(path, e))?;
            let (w, h) = dec.dimensions().map_err(|e| tiff_error(path, e))?;
            Ok((w as usize, h as usize))
        })?,
    };
    check_dims(path, w, h)?;
    Ok((w, h))
}

/// Walks the JPEG marker segments up to the first start-of-frame and reads its size.
fn jpeg_dimensions(path: &Path) -> Result<(usize, usize), IoError> {
    let f = File::open(path).map_err(|e| IoError::io(path, e))?;
    let mut r = BufReader::new(f);
    let truncated = || IoError::decode(path, "truncated JPEG header (no frame header found)");
    let mut byte = [0u8; 1];
    let mut read1 = |r: &mut BufReader<File>| -> Result<u8, IoError> {
        r.read_exact(&mut byte).map_err(|_| truncated())?;
        Ok(byte[0])
    };
    // SOI
    if read1(&mut r)? != 0xFF || read1(&mut r)? != 0xD8 {
        return Err(IoError::decode(path, "not a JPEG file"));
    }
    for _ in 0..10_000 {
        let mut b = read1(&mut r)?;
        if b != 0xFF {
            return Err(IoError::decode(
                path,
                "corrupt JPEG: expected a marker before the frame header",
            ));
        }
        while b == 0xFF {
            b = read1(&mut r)?;
        }
        let marker = b;
        match marker {
            0x01 | 0xD0..=0xD7 => continue,
            0xD9 | 0xDA => return Err(truncated()),
            _ => {}
        }
        let mut len = [0u8; 2];
        r.read_exact(&mut len).map_err(|_| truncated())?;
        let len = u16::from_be_bytes(len) as i64;
        if len < 2 {
            return Err(IoError::decode(path, "corrupt JPEG: bad segment length"));
        }
        let is_sof = matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC);
        if is_sof {
            let mut sof = [0u8; 5];
            r.read_exact(&mut sof).map_err(|_| truncated())?;
            let h = u16::from_be_bytes([sof[1], sof[2]]) as usize;
            let w = u16::from_be_bytes([sof[3], sof[4]]) as usize;
            return Ok((w, h));
        }
        r.seek(SeekFrom::Current(len - 2))
            .map_err(|e| IoError::io(path, e))?;
    }
    Err(IoError::decode(path, "corrupt JPEG: too many segments"))
}

/// True when an end-of-image marker follows the first start-of-scan. Entropy-coded data
/// cannot contain FF D9 (0xFF is byte-stuffed), and header segments (an EXIF thumbnail
/// with its own EOI) are skipped by their lengths, so this detects truncation; data
/// appended after the EOI (phone "motion photos", MPF) is allowed.
fn jpeg_is_complete(data: &[u8]) -> bool {
    let mut pos = 2usize;
    while pos + 4 <= data.len() {
        if data[pos] != 0xFF {
            return false;
        }
        let marker = data[pos + 1];
        match marker {
            0xFF => {
                pos += 1;
                continue;
            }
            0x01 | 0xD0..=0xD7 => {
                pos += 2;
                continue;
            }
            0xD9 => return false,
            _ => {}
        }
        let len = u16::from_be_bytes([data[pos + 2], data[pos + 3]]) as usize;
        if marker == 0xDA {
            let scan = pos.saturating_add(2 + len);
            // From the end: a whole file's EOI is its last two bytes.
            return data
                .get(scan..)
                .is_some_and(|rest| memchr::memmem::rfind(rest, &[0xFF, 0xD9]).is_some());
        }
        pos = pos.saturating_add(2 + len);
    }
    false
}

/// Checks a TIFF's first directory before the tiff crate reads it: every entry's values lie
/// within the file. (The tiff crate reserves memory for an entry's values before it reads
/// them, up to its default limit of 256 MB for a file of a few bytes that claims a huge
/// count; it reads the directory before any limit of ours applies.)
fn check_tiff_directory(path: &Path) -> Result<(), IoError> {
    let mut f = File::open(path).map_err(|e| IoError::io(path, e))?;
    let len = f.metadata().map_err(|e| IoError::io(path, e))?.len();
    let truncated = || IoError::decode(path, "truncated TIFF (unexpected end of file)");
    let mut head = [0u8; 16];
    let n = f.read(&mut head).map_err(|e| IoError::io(path, e))?;
    if n < 8 {
        return Err(truncated());
    }
    let le = head[0] == b'I';
    let u16_of = |b: &[u8]| {
        let b = [b[0], b[1]];
        if le {
            u16::from_le_bytes(b)
        } else {
            u16::from_be_bytes(b)
        }
    };
    let u32_of = |b: &[u8]| {
        let b = [b[0], b[1], b[2], b[3]];
        if le {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        }
    };
    let u64_of = |b: &[u8]| {
        let b: [u8; 8] = b[..8].try_into().unwrap();
        if le {
            u64::from_le_bytes(b)
        } else {
            u64::from_be_bytes(b)
        }
    };
    let big = u16_of(&head[2..]) == 43;
    let (first, count_len, entry_len, inline) = if big {
        if n < 16 {
            return Err(truncated());
        }
        (u64_of(&head[8..]), 8u64, 20u64, 8u64)
    } else {
        (u32_of(&head[4..]) as u64, 2, 12, 4)
    };
    if first.saturating_add(count_len) > len {
        return Err(IoError::decode(
            path,
            format!("TIFF: first directory at {first}, past the end of the file ({len} bytes)"),
        ));
    }
    f.seek(SeekFrom::Start(first))
        .map_err(|e| IoError::io(path, e))?;
    let mut c = [0u8; 8];
    f.read_exact(&mut c[..count_len as usize])
        .map_err(|_| truncated())?;
    let entries = if big { u64_of(&c) } else { u16_of(&c) as u64 };
    if first + count_len + entries.saturating_mul(entry_len) > len {
        return Err(IoError::decode(
            path,
            format!("TIFF: a directory of {entries} entries, more than the file holds"),
        ));
    }
    let mut dir = vec![0u8; (entries * entry_len) as usize];
    f.read_exact(&mut dir).map_err(|_| truncated())?;
    for e in dir.chunks_exact(entry_len as usize) {
        let size: u64 = match u16_of(&e[2..]) {
            1 | 2 | 6 | 7 => 1,
            3 | 8 => 2,
            4 | 9 | 11 | 13 => 4,
            5 | 10 | 12 | 16 | 17 | 18 => 8,
            // A type the tiff crate does not know: not read.
            _ => continue,
        };
        let count = if big {
            u64_of(&e[4..])
        } else {
            u32_of(&e[4..]) as u64
        };
        let bytes = count.saturating_mul(size);
        if bytes > inline && bytes > len {
            return Err(IoError::decode(
                path,
                format!(
                    "TIFF: tag {} has {count} values, more than the file's {len} bytes hold",
                    u16_of(e)
                ),
            ));
        }
    }
    Ok(())
}

fn png_error(path: &Path, e: png::DecodingError) -> IoError {
    match e {
        png::DecodingError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            IoError::decode(path, "truncated PNG (unexpected end of file)")
        }
        png::DecodingError::IoError(io) => IoError::decode(path, format!("PNG: {io}")),
        png::DecodingError::LimitsExceeded => {
            IoError::limits(path, "PNG needs more memory than allowed")
        }
        other => IoError::decode(path, format!("PNG: {other}")),
    }
}

fn tiff_error(path: &Path, e: tiff::TiffError) -> IoError {
    match e {
        tiff::TiffError::UnsupportedError(u) => IoError::unsupported(path, format!("TIFF: {u}")),
        tiff::TiffError::LimitsExceeded => {
            IoError::limits(path, "TIFF needs more memory than allowed")
        }
        tiff::TiffError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            IoError::decode(path, "truncated TIFF (unexpected end of file)")
        }
        other => IoError::decode(path, format!("TIFF: {other}")),
    }
}

/// A decoded frame, the image's height, and what was wrong with its data where it decoded
/// despite damage.
#[derive(Debug)]
pub struct DecodedFrame {
    pub frame: Frame,
    /// The image's full height: the frame's own, or more where only its first rows were
    /// asked for ([`LoadRequest::rows`]) and decoded.
    pub height: usize,
    /// Where the file's data is damaged but a decoder made a frame of it all the same (a JPEG
    /// scan with corrupt entropy-coded data, or one cut short and padded): what was wrong,
    /// e.g. "decoded with errors: AC coefficients past the end of a block". `None` for a
    /// file that decodes cleanly. (Found by our own JPEG decoder, for the files it reads:
    /// sequential Huffman 8-bit grey or YCbCr in one scan; others are not checked.)
    pub corrupt: Option<String>,
}

/// Decodes one frame as `request` asks: luma in [0, 1] and, with [`LoadRequest::rgb`], the
/// 8-bit RGB. With [`LoadRequest::codes`] the luma is kept as its 8-bit codes where it is
/// decoded from them (an 8-bit JPEG's Y or grey); other images have their plane. With
/// [`LoadRequest::rows`], a sequential JPEG stops decoding after those rows (its entropy
/// decoding, most of the cost, runs top to bottom), so the frame is that high; other images
/// are decoded whole. A file that does not decode at all is an error; one that decodes
/// despite damage says so ([`DecodedFrame::corrupt`]).
pub fn decode_frame(path: &Path, request: LoadRequest) -> Result<DecodedFrame, IoError> {
    let whole = |frame: Frame| DecodedFrame {
        height: frame.size().1,
        frame,
        corrupt: None,
    };
    match detect_format(path)? {
        ImageFormat::Jpeg => {
            let data = read_capped(path)?;
            decode_jpeg(path, data, request)
        }
        ImageFormat::Png => decode_png(path, request.rgb).map(whole),
        ImageFormat::Tiff => decode_tiff(path, request.rgb).map(whole),
    }
}

/// Where a sequential (baseline or extended, Huffman) JPEG with one scan keeps its frame
/// height: the offset of the SOF segment's height field, the height, and the height of one
/// MCU row (8 × the largest vertical sampling factor). `None` for any other JPEG
/// (progressive, lossless, arithmetic, several scans), whose scans cannot stop early.
fn sequential_height_field(data: &[u8]) -> Option<(usize, u16, usize)> {
    let mut pos = 2usize;
    let mut field = None;
    while pos + 4 <= data.len() {
        if data[pos] != 0xFF {
            return None;
        }
        let marker = data[pos + 1];
        if marker == 0xFF {
            pos += 1;
            continue;
        }
        let len = u16::from_be_bytes([data[pos + 2], data[pos + 3]]) as usize;
        match marker {
            0xC0 | 0xC1 => {
                // Length, precision, height, width, component count, then 3 bytes a component
                // (id, sampling factors H << 4 | V, table).
                let seg = data.get(pos + 2..pos + 2 + len)?;
                let count = *seg.get(7)? as usize;
                let comps = seg.get(8..8 + 3 * count)?;
                let v_max = comps.chunks_exact(3).map(|c| c[1] & 0x0F).max()?;
                let mcu_rows = 8 * v_max.max(1) as usize;
                field = Some((pos + 5, u16::from_be_bytes([seg[3], seg[4]]), mcu_rows));
            }
            // Any other start of frame.
            0xC2 | 0xC3 | 0xC5..=0xC7 | 0xC9..=0xCB | 0xCD..=0xCF => return None,
            0xDA => {
                // One scan only: the first marker after the entropy-coded data (where 0xFF is
                // followed by 00, a restart marker or fill) is the image's EOI, not another
                // SOS. Data after the EOI (an MPF preview, with scans of its own) is not read.
                let rest = data.get(pos + 2 + len..)?;
                let next = memchr::memchr_iter(0xFF, rest).find_map(|i| match rest.get(i + 1) {
                    Some(0x00 | 0xD0..=0xD7 | 0xFF) => None,
                    Some(&m) => Some(m),
                    None => Some(0xD9),
                })?;
                return (next == 0xD9).then_some(field).flatten();
            }
            _ => {}
        }
        pos = pos.saturating_add(2 + len);
    }
    None
}

/// Interleaved samples of an image (a decoded file's, or pixels held in memory) before
/// conversion to a [`Frame`].
pub enum Samples {
    U8(Vec<u8>),
    U16(Vec<u16>),
    F32(Vec<f32>),
}

/// Converts interleaved samples with `channels` per pixel (1 grey, 2 grey+alpha, 3 RGB,
/// 4 RGBA; alpha ignored) to a frame.
/// [`luma_rgb8`] over packed RGB, the same values as pixel by pixel: eight pixels at a time
/// with AVX2 where the CPU has it ([`rgb_to_luma_avx2`]), the rest in blocks
/// ([`rgb_to_luma_blocks`]).
/// Also returns the luma's sum ([`LumaSum`]), taken as it is written.
fn rgb_to_luma(rgb: &[u8]) -> (Vec<f32>, LumaSum) {
    let n = rgb.len() / 3;
    // Written in full, so a recycled frame buffer will do.
    let mut out = buffers::take_f32(n);
    #[cfg(target_arch = "x86_64")]
    let (done, mut sum) = if is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        let (done, lanes) = unsafe { rgb_to_luma_avx2(rgb, &mut out) };
        (done, LumaSum::from_lanes(lanes, done))
    } else {
        (0, LumaSum::new())
    };
    #[cfg(not(target_arch = "x86_64"))]
    let (done, mut sum) = (0, LumaSum::new());
    rgb_to_luma_blocks(&rgb[3 * done..3 * n], &mut out[done..], &mut sum);
    (out, sum)
}

/// [`rgb_to_luma`] without SIMD intrinsics: the channels of sixteen pixels split into three
/// arrays, so that the arithmetic runs on whole vectors.
fn rgb_to_luma_blocks(rgb: &[u8], out: &mut [f32], sum: &mut LumaSum) {
    const B: usize = 16;
    let mut blocks = rgb.chunks_exact(3 * B);
    let mut outs = out.chunks_exact_mut(B);
    for (block, l) in (&mut blocks).zip(&mut outs) {
        let mut c = [[0f32; B]; 3];
        for i in 0..B {
            for (k, ch) in c.iter_mut().enumerate() {
                ch[i] = block[3 * i + k] as f32;
            }
        }
        for i in 0..B {
            l[i] = (W_R * c[0][i] + W_G * c[1][i] + W_B * c[2][i]) / 255.0;
        }
        sum.add(l);
    }
    let rest = outs.into_remainder();
    for (o, px) in rest.iter_mut().zip(blocks.remainder().chunks_exact(3)) {
        *o = luma_rgb8(px[0], px[1], px[2]);
    }
    sum.add(rest);
}

/// The leading pixels of [`rgb_to_luma`] eight at a time with AVX2: the bytes of pixels 0–3
/// and 4–7 in the two 128-bit lanes, each channel shuffled into 32-bit slots and converted,
/// then the same multiplications, additions and division as [`luma_rgb8`] (no fused
/// multiply-add), so the same values bit for bit. (The compiler's own code for the
/// stride-3 byte loads is scalar.) Returns how many pixels it wrote (a multiple of 8) and
/// their sums in f64 per lane (pixel i in lane i mod 8, see [`LumaSum::from_lanes`]); every
/// 16-byte load stays inside `rgb`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn rgb_to_luma_avx2(rgb: &[u8], out: &mut [f32]) -> (usize, [f64; 8]) {
    use std::arch::x86_64::*;
    let n = out.len().min(rgb.len() / 3);
    // Byte k of channel c in 32-bit slot k of each lane: byte 3k + c, the rest zeros.
    let channel = |c: i8| {
        let mut mask = [-1i8; 32];
        for k in 0..4 {
            mask[4 * k] = c + 3 * k as i8;
            mask[16 + 4 * k] = c + 3 * k as i8;
        }
        _mm256_loadu_si256(mask.as_ptr() as *const __m256i)
    };
    let (mr, mg, mb) = (channel(0), channel(1), channel(2));
    let (wr, wg, wb) = (
        _mm256_set1_ps(W_R),
        _mm256_set1_ps(W_G),
        _mm256_set1_ps(W_B),
    );
    let scale = _mm256_set1_ps(255.0);
    let (mut lo4, mut hi4) = (_mm256_setzero_pd(), _mm256_setzero_pd());
    let mut i = 0;
    // Pixels i..i + 8 read bytes 3i .. 3i + 28 (the second load's 16 from 3i + 12).
    while i + 8 <= n && 3 * i + 28 <= rgb.len() {
        let p = rgb.as_ptr().add(3 * i);
        let lo = _mm_loadu_si128(p as *const __m128i);
        let hi = _mm_loadu_si128(p.add(12) as *const __m128i);
        let v = _mm256_set_m128i(hi, lo);
        let r = _mm256_cvtepi32_ps(_mm256_shuffle_epi8(v, mr));
        let g = _mm256_cvtepi32_ps(_mm256_shuffle_epi8(v, mg));
        let b = _mm256_cvtepi32_ps(_mm256_shuffle_epi8(v, mb));
        let rg = _mm256_add_ps(_mm256_mul_ps(wr, r), _mm256_mul_ps(wg, g));
        let y = _mm256_div_ps(_mm256_add_ps(rg, _mm256_mul_ps(wb, b)), scale);
        _mm256_storeu_ps(out.as_mut_ptr().add(i), y);
        lo4 = _mm256_add_pd(lo4, _mm256_cvtps_pd(_mm256_castps256_ps128(y)));
        hi4 = _mm256_add_pd(hi4, _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(y)));
        i += 8;
    }
    let mut lanes = [0f64; 8];
    _mm256_storeu_pd(lanes.as_mut_ptr(), lo4);
    _mm256_storeu_pd(lanes.as_mut_ptr().add(4), hi4);
    (i, lanes)
}

/// 8-bit grey (or a JPEG's Y component) as luma in [0, 1], and the luma's mean.
fn grey_plane_to_luma(grey: &[u8]) -> (Vec<f32>, f64) {
    // Written in full, so a recycled frame buffer will do.
    let mut luma = buffers::take_f32(grey.len());
    // Summed a piece at a time while it is in cache.
    let mut sum = LumaSum::new();
    for (l, p) in luma.chunks_mut(4096).zip(grey.chunks(4096)) {
        codes_to_luma(p, 1.0, l);
        sum.add(l);
    }
    (luma, sum.mean())
}

/// A frame whose luma is kept as its 8-bit codes ([`Luma::Codes`]), with its colour.
fn coded_frame(width: usize, height: usize, mut codes: Vec<u8>, rgb: Option<Vec<u8>>) -> Frame {
    codes.truncate(width * height);
    let codes = LumaCodes::from_vec(width, height, codes);
    // The same bits as grey_plane_to_luma's mean (the same pieces, in the same order).
    let mean = codes.mean();
    Frame::new(
        codes,
        rgb.map(|rgb| RgbImage::from_vec(width, height, rgb)),
        Some(mean),
    )
}

/// A colour JPEG decoded by our own decoder: its RGB kept as the colour image, its luminance
/// the file's own Y component (`y`), as the luma-only decode of the same file gives it. (Y is
/// BT.601's weighted sum of the RGB it was coded from; the weighted sum of the decoded RGB
/// differs from it by the rounding and clamping of the colour conversion.)
fn colour_jpeg_frame(width: usize, height: usize, rgb: Vec<u8>, y: Vec<u8>) -> Frame {
    let (luma, mean) = grey_plane_to_luma(&y);
    buffers::give_u8(y);
    Frame::new(
        Plane::from_vec(width, height, luma),
        Some(RgbImage::from_vec(width, height, rgb)),
        Some(mean),
    )
}

/// An image held in memory as a [`Frame`], converted exactly as a decoded file's samples are:
/// `channels` interleaved samples per pixel (1 grey, 2 grey + alpha, 3 RGB, 4 RGBA; alpha
/// ignored), 8- or 16-bit codes or floats in [0, 1]. So pixels handed over in memory (the
/// Python package's `depth_from_arrays`) give the pipeline the same luma and colour as the
/// same pixels read from a PNG or TIFF file. `path` names the file (or what stands for it) in errors.
pub fn frame_from_samples(
    path: &Path,
    width: usize,
    height: usize,
    channels: usize,
    samples: Samples,
    want_rgb: bool,
) -> Result<Frame, IoError> {
    let n = width * height;
    let len = match &samples {
        Samples::U8(v) => v.len(),
        Samples::U16(v) => v.len(),
        Samples::F32(v) => v.len(),
    };
    if !(1..=4).contains(&channels) || len < n * channels {
        return Err(IoError::decode(
            path,
            format!("decoder returned {len} samples for {width}×{height}×{channels}"),
        ));
    }
    let colour = channels >= 3;
    let mut mean = None;
    // Reserved only by the paths that push into them: the common ones take buffers of their
    // own (a reservation here would map a frame's luma and colour and never use them;
    // docs/performance.md#allocator).
    let (mut luma, mut rgb) = (Vec::new(), Vec::new());
    let reserve = |luma: &mut Vec<f32>, rgb: &mut Vec<u8>| {
        luma.reserve_exact(n);
        if want_rgb {
            rgb.reserve_exact(3 * n);
        }
    };
    match samples {
        // The common case (8-bit colour): luma in one tight pass, the decoder's buffer kept
        // as the colour image.
        Samples::U8(v) if colour => {
            luma = if channels == 3 {
                let (luma, sum) = rgb_to_luma(&v[..3 * n]);
                mean = Some(sum.mean());
                luma
            } else {
                v.chunks_exact(channels)
                    .take(n)
                    .map(|px| luma_rgb8(px[0], px[1], px[2]))
                    .collect()
            };
            if want_rgb && channels == 3 && v.len() == 3 * n {
                rgb = v;
            } else {
                if want_rgb {
                    rgb = v
                        .chunks_exact(channels)
                        .take(n)
                        .flat_map(|px| [px[0], px[1], px[2]])
                        .collect();
                }
                buffers::give_u8(v);
            }
        }
        // 8-bit grey (the luma-only JPEG path): one tight, vectorisable pass.
        Samples::U8(v) if channels == 1 => {
            let (l, m) = grey_plane_to_luma(&v[..n]);
            (luma, mean) = (l, Some(m));
            if want_rgb {
                rgb = v[..n].iter().flat_map(|&p| [p; 3]).collect();
            }
            buffers::give_u8(v);
        }
        Samples::U8(v) => {
            reserve(&mut luma, &mut rgb);
            for px in v.chunks_exact(channels).take(n) {
                if colour {
                    let (r, g, b) = (px[0] as f32, px[1] as f32, px[2] as f32);
                    luma.push((W_R * r + W_G * g + W_B * b) / 255.0);
                    if want_rgb {
                        rgb.extend_from_slice(&px[..3]);
                    }
                } else {
                    luma.push(px[0] as f32 / 255.0);
                    if want_rgb {
                        rgb.extend_from_slice(&[px[0]; 3]);
                    }
                }
            }
        }
        Samples::U16(v) => {
            reserve(&mut luma, &mut rgb);
            let to8 = |s: u16| ((s as u32 + 128) / 257) as u8;
            for px in v.chunks_exact(channels).take(n) {
                if colour {
                    let (r, g, b) = (px[0] as f32, px[1] as f32, px[2] as f32);
                    luma.push((W_R * r + W_G * g + W_B * b) / 65535.0);
                    if want_rgb {
                        rgb.extend_from_slice(&[to8(px[0]), to8(px[1]), to8(px[2])]);
                    }
                } else {
                    luma.push(px[0] as f32 / 65535.0);
                    if want_rgb {
                        rgb.extend_from_slice(&[to8(px[0]); 3]);
                    }
                }
            }
        }
        Samples::F32(v) => {
            reserve(&mut luma, &mut rgb);
            let to8 = |s: f32| {
                if s.is_finite() {
                    (s.clamp(0.0, 1.0) * 255.0).round() as u8
                } else {
                    0
                }
            };
            for px in v.chunks_exact(channels).take(n) {
                if colour {
                    luma.push(W_R * px[0] + W_G * px[1] + W_B * px[2]);
                    if want_rgb {
                        rgb.extend_from_slice(&[to8(px[0]), to8(px[1]), to8(px[2])]);
                    }
                } else {
                    luma.push(px[0]);
                    if want_rgb {
                        rgb.extend_from_slice(&[to8(px[0]); 3]);
                    }
                }
            }
        }
    }
    Ok(Frame::new(
        Plane::from_vec(width, height, luma),
        want_rgb.then(|| RgbImage::from_vec(width, height, rgb)),
        mean,
    ))
}

/// A JPEG file's bytes `data` (named `path` in errors) decoded as [`decode_frame`] does.
pub(crate) fn decode_jpeg(
    path: &Path,
    mut data: Vec<u8>,
    request: LoadRequest,
) -> Result<DecodedFrame, IoError> {
    let (want_rgb, keep_codes) = (request.rgb, request.codes);
    let rows = request.rows.unwrap_or(usize::MAX);
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    // Fewer rows: the frame header says the image is that high, and the decoder stops there.
    let mut full_height = None;
    // One MCU row more than asked, so that the chroma upsampling of the last rows asked for
    // sees the rows below them as in a whole decode.
    let limited = rows < u16::MAX as usize;
    if let Some((at, h, mcu_rows)) = limited.then(|| sequential_height_field(&data)).flatten() {
        let rows = rows + mcu_rows;
        if rows < h as usize {
            full_height = Some(h as usize);
            data[at..at + 2].copy_from_slice(&(rows as u16).to_be_bytes());
        }
    }
    guarded(path, || {
        let opts = DecoderOptions::default()
            .set_max_width(MAX_SIDE)
            .set_max_height(MAX_SIDE)
            .set_strict_mode(true);
        let mut dec = zune_jpeg::JpegDecoder::new_with_options(data.as_slice(), opts);
        dec.decode_headers()
            .map_err(|e| IoError::decode(path, format!("JPEG: {e:?}")))?;
        let (w, h) = dec
            .dimensions()
            .ok_or_else(|| IoError::decode(path, "JPEG: no frame header"))?;
        check_dims(path, w, full_height.unwrap_or(h))?;
        check_plausible(path, "JPEG", data.len() as u64, 3 * w * h, JPEG_EXPANSION)?;
        let input = dec.get_input_colorspace();
        // The Y channel is luma only for YCbCr and grey input; CMYK/YCCK go through RGB. A
        // grey JPEG is always decoded as grey (the decoder does not map it to RGB; its colour
        // is the grey repeated).
        let luma_only = matches!(input, Some(ColorSpace::Luma))
            || (!want_rgb && matches!(input, Some(ColorSpace::YCbCr)));
        // Our own decoder where the file is of the common kind: the luma alone, or the
        // colour (it leaves the other kinds, and every error, to zune-jpeg). Data it finds
        // damaged is still decoded by zune-jpeg where zune-jpeg can, and the damage reported.
        let whole = full_height.is_none();
        let ours = if luma_only {
            crate::jpeg::decode(&data, false, whole)
        } else if matches!(input, Some(ColorSpace::YCbCr)) {
            crate::jpeg::decode(&data, true, whole)
        } else {
            Err(crate::jpeg::Skip::Unsupported("colour space"))
        };
        let corrupt = match ours {
            Err(crate::jpeg::Skip::Corrupt(why)) => Some(format!("decoded with errors: {why}")),
            _ => None,
        };
        if let Ok(img) = ours {
            let channels = if luma_only { 1 } else { 3 };
            if (img.width, img.height, img.channels) == (w, h, channels) && jpeg_is_complete(&data)
            {
                let frame = match img.luma {
                    Some(y) if want_rgb && y.len() == w * h && img.pixels.len() == 3 * w * h => {
                        if keep_codes {
                            coded_frame(w, h, y, Some(img.pixels))
                        } else {
                            colour_jpeg_frame(w, h, img.pixels, y)
                        }
                    }
                    None if keep_codes && luma_only && !want_rgb && img.pixels.len() >= w * h => {
                        coded_frame(w, h, img.pixels, None)
                    }
                    _ => {
                        frame_from_samples(path, w, h, channels, Samples::U8(img.pixels), want_rgb)?
                    }
                };
                return Ok(DecodedFrame {
                    frame,
                    height: full_height.unwrap_or(h),
                    corrupt: None,
                });
            }
            buffers::give_u8(img.pixels);
            if let Some(y) = img.luma {
                buffers::give_u8(y);
            }
        }
        let out = if luma_only {
            ColorSpace::Luma
        } else {
            ColorSpace::RGB
        };
        dec.set_options(opts.jpeg_set_out_colorspace(out));
        let size = dec
            .output_buffer_size()
            .ok_or_else(|| IoError::decode(path, "JPEG: no frame header"))?;
        // Every byte is written by the decoder: a recycled buffer will do.
        let mut pixels = buffers::take_u8(size);
        dec.decode_into(&mut pixels)
            .map_err(|e| IoError::decode(path, format!("JPEG: {e:?}")))?;
        // zune-jpeg pads a truncated scan with grey instead of failing: require the EOI.
        if !jpeg_is_complete(&data) {
            return Err(IoError::decode(
                path,
                "truncated JPEG (no end-of-image marker after the scan data)",
            ));
        }
        let channels = if luma_only { 1 } else { 3 };
        let frame = frame_from_samples(path, w, h, channels, Samples::U8(pixels), want_rgb)?;
        Ok(DecodedFrame {
            frame,
            height: full_height.unwrap_or(h),
            corrupt,
        })
    })
}

/// Reads a PNG into interleaved samples, palette and low bit depths expanded.
fn png_samples(path: &Path) -> Result<(usize, usize, usize, Samples), IoError> {
    guarded(path, || {
        let f = File::open(path).map_err(|e| IoError::io(path, e))?;
        let mut dec = png::Decoder::new(BufReader::new(f));
        // Enough for the largest accepted image at 16-bit RGBA.
        dec.set_limits(png::Limits {
            bytes: MAX_PIXELS.saturating_mul(8).saturating_add(1 << 20),
        });
        let (w, h) = {
            let info = dec.read_header_info().map_err(|e| png_error(path, e))?;
            (info.width as usize, info.height as usize)
        };
        check_dims(path, w, h)?;
        dec.set_transformations(png::Transformations::EXPAND);
        let mut reader = dec.read_info().map_err(|e| png_error(path, e))?;
        let (ct, depth) = reader.output_color_type();
        let channels = match ct {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => {
                return Err(IoError::unsupported(path, "PNG palette was not expanded"))
            }
        };
        let size = reader.output_buffer_size();
        check_plausible(path, "PNG", file_len(path)?, size, PNG_EXPANSION)?;
        let mut buf = vec![0u8; size];
        let info = reader
            .next_frame(&mut buf)
            .map_err(|e| png_error(path, e))?;
        buf.truncate(info.buffer_size());
        let samples = match depth {
            png::BitDepth::Eight => Samples::U8(buf),
            png::BitDepth::Sixteen => Samples::U16(
                buf.chunks_exact(2)
                    .map(|b| u16::from_be_bytes([b[0], b[1]]))
                    .collect(),
            ),
            other => {
                return Err(IoError::unsupported(
                    path,
                    format!("PNG bit depth {other:?} after expansion"),
                ))
            }
        };
        Ok((w, h, channels, samples))
    })
}

fn decode_png(path: &Path, want_rgb: bool) -> Result<Frame, IoError> {
    let (w, h, channels, samples) = png_samples(path)?;
    frame_from_samples(path, w, h, channels, samples, want_rgb)
}

/// Reads the first image of a TIFF into interleaved samples.
fn tiff_samples(path: &Path) -> Result<(usize, usize, usize, Samples), IoError> {
    use tiff::decoder::DecodingResult;
    use tiff::ColorType;
    guarded(path, || {
        check_tiff_directory(path)?;
        let f = File::open(path).map_err(|e| IoError::io(path, e))?;
        let mut limits = tiff::decoder::Limits::default();
        limits.decoding_buffer_size = MAX_PIXELS.saturating_mul(16);
        limits.intermediate_buffer_size = MAX_PIXELS.saturating_mul(16);
        let mut dec = tiff::decoder::Decoder::new(BufReader::new(f))
            .map_err(|e| tiff_error(path, e))?
            .with_limits(limits);
        let (w, h) = dec.dimensions().map_err(|e| tiff_error(path, e))?;
        let (w, h) = (w as usize, h as usize);
        check_dims(path, w, h)?;
        let ct = dec.colortype().map_err(|e| tiff_error(path, e))?;
        let (channels, bits) = match ct {
            ColorType::Gray(b) => (1, b),
            ColorType::GrayA(b) => (2, b),
            ColorType::RGB(b) => (3, b),
            ColorType::RGBA(b) => (4, b),
            other => {
                return Err(IoError::unsupported(
                    path,
                    format!("TIFF colour type {other:?} (use grey or RGB)"),
                ))
            }
        };
        let bytes = (w * h * channels).saturating_mul(bits as usize) / 8;
        check_plausible(path, "TIFF", file_len(path)?, bytes, TIFF_EXPANSION)?;
        let img = dec.read_image().map_err(|e| tiff_error(path, e))?;
        let samples = match (img, bits) {
            (DecodingResult::U8(v), 8) => Samples::U8(v),
            (DecodingResult::U16(v), 16) => Samples::U16(v),
            (DecodingResult::F32(v), 32) => Samples::F32(v),
            (DecodingResult::F64(v), 64) => Samples::F32(v.into_iter().map(|x| x as f32).collect()),
            (_, b) => {
                return Err(IoError::unsupported(
                    path,
                    format!(
                        "TIFF sample format of {b} bits (use 8/16-bit integer or 32-bit float)"
                    ),
                ))
            }
        };
        Ok((w, h, channels, samples))
    })
}

fn decode_tiff(path: &Path, want_rgb: bool) -> Result<Frame, IoError> {
    let (w, h, channels, samples) = tiff_samples(path)?;
    frame_from_samples(path, w, h, channels, samples, want_rgb)
}

/// Reads a single-channel floating-point TIFF (as written by `write_tiff_f32`).
pub fn read_tiff_f32(path: &Path) -> Result<Plane, IoError> {
    if detect_format(path)? != ImageFormat::Tiff {
        return Err(IoError::decode(path, "not a TIFF file"));
    }
    let (w, h, channels, samples) = tiff_samples(path)?;
    match (channels, samples) {
        (1, Samples::F32(v)) if v.len() >= w * h => {
            let mut v = v;
            v.truncate(w * h);
            Ok(Plane::from_vec(w, h, v))
        }
        _ => Err(IoError::unsupported(
            path,
            "expected a single-channel 32-bit float TIFF",
        )),
    }
}

/// Reads an 8-bit greyscale PNG (a mask): (width, height, row-major bytes).
pub fn read_png_gray8(path: &Path) -> Result<(usize, usize, Vec<u8>), IoError> {
    if detect_format(path)? != ImageFormat::Png {
        return Err(IoError::decode(path, "not a PNG file"));
    }
    let (w, h, channels, samples) = png_samples(path)?;
    match (channels, samples) {
        (1 | 2, Samples::U8(v)) if v.len() >= w * h * channels => {
            let data = v.chunks_exact(channels).take(w * h).map(|p| p[0]).collect();
            Ok((w, h, data))
        }
        _ => Err(IoError::unsupported(
            path,
            "expected an 8-bit greyscale PNG",
        )),
    }
}

/// Reads a greyscale PFM ("Pf"): the sign of the scale gives the byte order (negative =
/// little-endian); rows are stored bottom-to-top and are returned top-to-bottom.
pub fn read_pfm(path: &Path) -> Result<Plane, IoError> {
    let data = read_capped(path)?;
    // Header: three whitespace-separated tokens after the magic, then one whitespace byte.
    let mut pos = 0usize;
    let mut tokens: Vec<String> = Vec::with_capacity(4);
    while tokens.len() < 4 {
        while pos < data.len() && data[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < data.len() && !data[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos || pos - start > 32 {
            return Err(IoError::decode(path, "PFM: truncated or malformed header"));
        }
        tokens.push(String::from_utf8_lossy(&data[start..pos]).into_owned());
    }
    pos += 1; // the single whitespace byte before the raster
    match tokens[0].as_str() {
        "Pf" => {}
        "PF" => {
            return Err(IoError::unsupported(
                path,
                "colour PFM (\"PF\"); only greyscale \"Pf\" is read",
            ))
        }
        _ => return Err(IoError::decode(path, "not a PFM file (no \"Pf\" header)")),
    }
    let parse_dim = |s: &str| {
        s.parse::<usize>()
            .map_err(|_| IoError::decode(path, format!("PFM: bad dimension {s:?}")))
    };
    let w = parse_dim(&tokens[1])?;
    let h = parse_dim(&tokens[2])?;
    let scale: f64 = tokens[3]
        .parse()
        .map_err(|_| IoError::decode(path, format!("PFM: bad scale {:?}", tokens[3])))?;
    if !scale.is_finite() || scale == 0.0 {
        return Err(IoError::decode(
            path,
            "PFM: scale must be finite and non-zero",
        ));
    }
    check_dims(path, w, h)?;
    let need = w * h * 4;
    let raster = data.get(pos..).unwrap_or(&[]);
    if raster.len() < need {
        return Err(IoError::decode(
            path,
            format!(
                "truncated PFM: {} bytes of raster, {need} needed",
                raster.len()
            ),
        ));
    }
    let little = scale < 0.0;
    let mut out = vec![0f32; w * h];
    for (row_file, chunk) in raster[..need].chunks_exact(4 * w).enumerate() {
        let row = h - 1 - row_file;
        for (x, b) in chunk.chunks_exact(4).enumerate() {
            let b = [b[0], b[1], b[2], b[3]];
            out[row * w + x] = if little {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
        }
    }
    Ok(Plane::from_vec(w, h, out))
}

#[cfg(test)]
mod tests {
    /// How a test JPEG is written.
    #[derive(Clone, Copy, Debug)]
    struct Coding {
        progressive: bool,
        /// Chroma subsampling (None: a grey image).
        sampling: Option<jpeg_encoder::SamplingFactor>,
        restart_interval: u16,
        /// Image rows per MCU row; 0 where the file cannot stop early (progressive, or a
        /// scan per component) and is decoded whole.
        mcu_rows: usize,
    }

    /// A textured w×h JPEG at `path`.
    fn write_jpeg(path: &Path, w: u16, h: u16, coding: Coding) {
        let mut x = 99u32;
        let rgb: Vec<u8> = (0..3 * w as usize * h as usize)
            .map(|i| {
                x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                ((i / 3 % w as usize) as u32 + (x >> 27)) as u8
            })
            .collect();
        let mut enc = jpeg_encoder::Encoder::new_file(path, 90).unwrap();
        enc.set_progressive(coding.progressive);
        enc.set_restart_interval(coding.restart_interval);
        match coding.sampling {
            Some(s) => {
                enc.set_sampling_factor(s);
                enc.encode(&rgb, w, h, jpeg_encoder::ColorType::Rgb)
                    .unwrap();
            }
            None => {
                let grey: Vec<u8> = rgb.iter().step_by(3).copied().collect();
                enc.encode(&grey, w, h, jpeg_encoder::ColorType::Luma)
                    .unwrap();
            }
        }
    }

    #[test]
    fn the_first_rows_of_a_sequential_jpeg_equal_those_of_the_whole_decode() {
        use jpeg_encoder::SamplingFactor as S;
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (53usize, 97usize);
        let coding = |progressive, sampling, restart_interval, mcu_rows| Coding {
            progressive,
            sampling,
            restart_interval,
            mcu_rows,
        };
        for (n, c) in [
            coding(false, Some(S::R_4_2_0), 0, 16),
            coding(false, Some(S::R_4_2_0), 3, 16),
            coding(false, Some(S::R_4_4_4), 0, 8),
            coding(false, Some(S::R_4_2_2), 0, 8),
            // jpeg-encoder writes a scan per component for a vertical factor of 4.
            coding(false, Some(S::R_4_4_1), 0, 0),
            coding(false, None, 5, 8),
            coding(true, Some(S::R_4_2_0), 0, 0),
        ]
        .into_iter()
        .enumerate()
        {
            let path = dir.path().join(format!("f{n}.jpg"));
            write_jpeg(&path, w as u16, h as u16, c);
            let whole = decode_frame(&path, LoadRequest::new(true)).unwrap().frame;
            for rows in [1usize, 16, 40, 64, 81, 82, 97, 500] {
                let decoded = decode_frame(&path, LoadRequest::new(true).first_rows(rows)).unwrap();
                let (part, full) = (decoded.frame, decoded.height);
                assert_eq!(full, h);
                let ph = part.luma.plane().height;
                // A sequential JPEG with one scan stops one MCU row below the rows asked for
                // (within the image); the others are decoded whole.
                let expected = if c.mcu_rows == 0 {
                    h
                } else {
                    (rows + c.mcu_rows).min(h)
                };
                assert_eq!((part.luma.plane().width, ph), (w, expected), "{c:?} {rows}");
                // The rows asked for are those of the whole decode (the margin below them
                // may differ where the chroma upsampling meets the lowered image edge).
                let n = rows.min(h);
                assert_eq!(
                    part.luma.plane().data[..w * n],
                    whole.luma.plane().data[..w * n],
                    "{c:?} {rows}"
                );
                let rgb = part.rgb.unwrap();
                assert_eq!(
                    rgb.data[..3 * w * n],
                    whole.rgb.as_ref().unwrap().data[..3 * w * n],
                    "{c:?} {rows}"
                );
            }
        }
    }

    #[test]
    fn a_preview_appended_after_the_image_keeps_the_partial_decode() {
        // An MPF-style second image after the EOI (with scans of its own) does not make the
        // main image look like a multi-scan one.
        let dir = tempfile::tempdir().unwrap();
        let (main, preview) = (dir.path().join("main.jpg"), dir.path().join("preview.jpg"));
        let c = Coding {
            progressive: false,
            sampling: Some(jpeg_encoder::SamplingFactor::R_4_2_0),
            restart_interval: 0,
            mcu_rows: 16,
        };
        write_jpeg(&main, 40, 64, c);
        write_jpeg(&preview, 16, 16, c);
        let mut bytes = std::fs::read(&main).unwrap();
        bytes.extend(std::fs::read(&preview).unwrap());
        std::fs::write(&main, &bytes).unwrap();
        let decoded = decode_frame(&main, LoadRequest::new(false).first_rows(8)).unwrap();
        assert_eq!((decoded.frame.size().1, decoded.height), (24, 64));
    }

    #[test]
    fn blocked_luma_equals_the_pixel_by_pixel_one() {
        let mut x = 12345u32;
        let rgb: Vec<u8> = (0..3 * 1000 + 3 * 7)
            .map(|_| {
                x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                (x >> 24) as u8
            })
            .collect();
        let plain: Vec<f32> = rgb
            .chunks_exact(3)
            .map(|p| super::luma_rgb8(p[0], p[1], p[2]))
            .collect();
        let luma_and_mean = |rgb: &[u8]| {
            let (luma, sum) = super::rgb_to_luma(rgb);
            (luma, sum.mean().to_bits())
        };
        let mean_of = |y: &[f32]| dualbracket_core::luminance::mean_luma(y).to_bits();
        assert_eq!(luma_and_mean(&rgb), (plain.clone(), mean_of(&plain)));
        // Every length around the SIMD path's steps and its end condition, both paths, with
        // the sum taken on the way bit for bit the plane's mean.
        for n in 0..40 {
            let part = &rgb[..3 * n];
            let plain: Vec<f32> = part
                .chunks_exact(3)
                .map(|p| super::luma_rgb8(p[0], p[1], p[2]))
                .collect();
            assert_eq!(
                luma_and_mean(part),
                (plain.clone(), mean_of(&plain)),
                "{n} pixels"
            );
            let mut blocks = vec![0f32; n];
            let mut sum = super::LumaSum::new();
            super::rgb_to_luma_blocks(part, &mut blocks, &mut sum);
            assert_eq!(blocks, plain, "{n} pixels, blocks");
            assert_eq!(
                sum.mean().to_bits(),
                mean_of(&plain),
                "{n} pixels, blocks' sum"
            );
        }
        // The extremes of every channel.
        let corners: Vec<u8> = (0..64u32)
            .flat_map(|i| {
                [0u8, 1, 128, 254, 255].map(|v| v.wrapping_add((i as u8).wrapping_mul(37)))
            })
            .collect();
        let corners = &corners[..corners.len() / 3 * 3];
        let plain: Vec<f32> = corners
            .chunks_exact(3)
            .map(|p| super::luma_rgb8(p[0], p[1], p[2]))
            .collect();
        assert_eq!(luma_and_mean(corners), (plain.clone(), mean_of(&plain)));
    }

    #[test]
    fn decoded_frames_carry_their_luma_mean_bit_for_bit() {
        let mut x = 99u32;
        let mut rnd = || {
            x = x.wrapping_mul(1664525).wrapping_add(1013904223);
            (x >> 24) as u8
        };
        let p = Path::new("test");
        use dualbracket_core::luminance::mean_luma;
        for n in [1usize, 7, 9, 4096 * 2 + 3] {
            let grey: Vec<u8> = (0..n).map(|_| rnd()).collect();
            let f = frame_from_samples(p, n, 1, 1, Samples::U8(grey), false).unwrap();
            assert_eq!(
                f.luma_mean.map(f64::to_bits),
                Some(mean_luma(&f.luma.plane().data).to_bits())
            );
            let rgb: Vec<u8> = (0..3 * n).map(|_| rnd()).collect();
            let f = frame_from_samples(p, n, 1, 3, Samples::U8(rgb), true).unwrap();
            assert_eq!(
                f.luma_mean.map(f64::to_bits),
                Some(mean_luma(&f.luma.plane().data).to_bits())
            );
        }
    }

    /// A colour JPEG's luminance is its Y component whether or not its colour is decoded, so
    /// that the frames of one stack decoded either way have the same luma for the same file.
    #[test]
    fn a_colour_decode_has_the_luma_of_the_luma_only_decode() {
        use jpeg_encoder::SamplingFactor as S;
        use zune_jpeg::zune_core::{colorspace::ColorSpace, options::DecoderOptions};
        let dir = tempfile::tempdir().unwrap();
        for (w, h) in [(53u16, 97u16), (16, 8), (1, 1), (120, 33)] {
            for sampling in [S::F_1_1, S::F_2_1, S::F_2_2, S::F_1_2] {
                for restart_interval in [0, 3] {
                    let coding = Coding {
                        progressive: false,
                        sampling: Some(sampling),
                        restart_interval,
                        mcu_rows: 0,
                    };
                    let path = dir.path().join(format!("c{w}x{h}.jpg"));
                    write_jpeg(&path, w, h, coding);
                    let grey = decode_frame(&path, LoadRequest::new(false)).unwrap().frame;
                    let colour = decode_frame(&path, LoadRequest::new(true)).unwrap().frame;
                    let what = format!("{w}x{h} {sampling:?} restart {restart_interval}");
                    assert_eq!(grey.luma.plane().data, colour.luma.plane().data, "{what}");
                    assert_eq!(
                        grey.luma_mean.map(f64::to_bits),
                        colour.luma_mean.map(f64::to_bits),
                        "{what}"
                    );
                    assert_eq!(
                        colour.luma_mean.map(f64::to_bits),
                        Some(
                            dualbracket_core::luminance::mean_luma(&colour.luma.plane().data)
                                .to_bits()
                        ),
                        "{what}"
                    );
                    // The colour is the general decoder's, and the luma its Y.
                    let data = std::fs::read(&path).unwrap();
                    let decode = |space: ColorSpace| {
                        let opts = DecoderOptions::default().jpeg_set_out_colorspace(space);
                        zune_jpeg::JpegDecoder::new_with_options(data.as_slice(), opts)
                            .decode()
                            .unwrap()
                    };
                    assert_eq!(colour.rgb.unwrap().data, decode(ColorSpace::RGB), "{what}");
                    let y: Vec<f32> = decode(ColorSpace::Luma)
                        .iter()
                        .map(|&p| p as f32 / 255.0)
                        .collect();
                    assert_eq!(colour.luma.plane().data, y, "{what}");
                }
            }
        }
    }

    use super::*;

    #[test]
    fn sniffs_signatures() {
        assert_eq!(
            sniff_format(&[0xFF, 0xD8, 0xFF, 0xE0]),
            Some(ImageFormat::Jpeg)
        );
        assert_eq!(
            sniff_format(b"\x89PNG\r\n\x1a\n...."),
            Some(ImageFormat::Png)
        );
        assert_eq!(sniff_format(b"II*\0...."), Some(ImageFormat::Tiff));
        assert_eq!(sniff_format(b"MM\0*...."), Some(ImageFormat::Tiff));
        assert_eq!(sniff_format(b"hello"), None);
        assert_eq!(sniff_format(b""), None);
    }

    #[test]
    fn luma_weights_and_16_bit_rounding() {
        let p = Path::new("x");
        let f = frame_from_samples(p, 1, 1, 3, Samples::U8(vec![255, 0, 0]), true).unwrap();
        assert!((f.luma.plane().data[0] - 0.299).abs() < 1e-6);
        let f = frame_from_samples(
            p,
            2,
            1,
            3,
            Samples::U16(vec![65535, 0, 128, 257, 258, 385]),
            true,
        )
        .unwrap();
        let rgb = f.rgb.unwrap().data;
        assert_eq!(rgb, vec![255, 0, 0, 1, 1, 1]);
        let want = (0.299 * 65535.0 + 0.114 * 128.0) / 65535.0;
        assert!((f.luma.plane().data[0] - want).abs() < 1e-6);
    }
}
