//! Writers for every output format, all atomic: data goes to a temporary file in the
//! destination folder, is flushed, then renamed over the final name, so an interrupted run
//! never leaves a half-written file under a final name.

use std::fs;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use dualbracket_core::{Plane, RgbImage};

use crate::error::IoError;

/// A destination that can also seek (formats such as TIFF patch their directory offset
/// after the data): what [`atomic_write`] hands its `fill`.
pub trait WriteSeek: Write + Seek {}
impl<T: Write + Seek> WriteSeek for T {}

/// Writes `path` atomically: `fill` writes into a temporary file beside it, which is then
/// renamed to `path`. On error the temporary file is removed and `path` is untouched.
pub fn atomic_write<F>(path: &Path, fill: F) -> Result<(), IoError>
where
    F: FnOnce(&mut dyn WriteSeek) -> Result<(), IoError>,
{
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let ctx = |e: std::io::Error| IoError::io(path, e);
    let tmp = tempfile::Builder::new()
        .prefix(".dualbracket-")
        .suffix(".tmp")
        .tempfile_in(&dir)
        .map_err(ctx)?;
    {
        let mut w = BufWriter::new(tmp.as_file());
        fill(&mut w)?;
        w.flush().map_err(ctx)?;
    }
    tmp.as_file().sync_all().map_err(ctx)?;
    // The temporary file is private (0600); outputs are ordinary files others may read.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(fs::Permissions::from_mode(0o644))
            .map_err(ctx)?;
    }
    tmp.persist(path).map_err(|e| IoError::io(path, e.error))?;
    Ok(())
}

/// Writes bytes atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    atomic_write(path, |w| {
        w.write_all(bytes).map_err(|e| IoError::io(path, e))
    })
}

/// 32-bit float single-channel TIFF (uncompressed), encoded straight into the file: no copy
/// of the image in memory (96 MB at 24 MP).
pub fn write_tiff_f32(path: &Path, plane: &Plane) -> Result<(), IoError> {
    // The file's own failures (a full disk) stay I/O errors; the rest are the encoder's.
    let error = |e: tiff::TiffError| match e {
        tiff::TiffError::IoError(e) => IoError::io(path, e),
        e => IoError::encode(path, e.to_string()),
    };
    atomic_write(path, |w| {
        let mut enc = tiff::encoder::TiffEncoder::new(w).map_err(error)?;
        enc.write_image::<tiff::encoder::colortype::Gray32Float>(
            plane.width as u32,
            plane.height as u32,
            &plane.data,
        )
        .map_err(error)
    })
}

/// Encodes a PNG of `data` (whole rows of samples) into `out`. The fast compression
/// (fdeflate) needs the whole image at once: the png crate's stream writer would deflate row
/// by row with zlib's level 1, much slower (docs/performance.md#outputs).
fn encode_png<W: Write>(
    path: &Path,
    out: W,
    (width, height): (usize, usize),
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), IoError> {
    let encode = |e: png::EncodingError| match e {
        png::EncodingError::IoError(e) => IoError::io(path, e),
        e => IoError::encode(path, e.to_string()),
    };
    let mut enc = png::Encoder::new(out, width as u32, height as u32);
    enc.set_color(color);
    enc.set_depth(depth);
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header().map_err(encode)?;
    w.write_image_data(data).map_err(encode)?;
    w.finish().map_err(encode)
}

/// A PNG of `data` written atomically to `path`: the encoder writes into the file, with no
/// copy of the whole file in memory besides the compressed data the encoder itself holds.
fn write_png(
    path: &Path,
    size: (usize, usize),
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), IoError> {
    atomic_write(path, |w| encode_png(path, w, size, color, depth, data))
}

/// 16-bit greyscale PNG (big-endian samples as PNG requires).
pub fn write_png_gray16(
    path: &Path,
    width: usize,
    height: usize,
    data: &[u16],
) -> Result<(), IoError> {
    assert_eq!(data.len(), width * height);
    use rayon::prelude::*;
    // Across the cores, in pieces whose loops vectorise (24 MP: 48 MB).
    const PIECE: usize = 1 << 14;
    let mut bytes = vec![0u8; data.len() * 2];
    bytes
        .par_chunks_mut(2 * PIECE)
        .zip(data.par_chunks(PIECE))
        .for_each(|(b, v)| {
            for (b, &v) in b.chunks_exact_mut(2).zip(v) {
                b.copy_from_slice(&v.to_be_bytes());
            }
        });
    write_png(
        path,
        (width, height),
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &bytes,
    )
}

/// 8-bit greyscale PNG.
pub fn write_png_gray8(
    path: &Path,
    width: usize,
    height: usize,
    data: &[u8],
) -> Result<(), IoError> {
    assert_eq!(data.len(), width * height);
    write_png(
        path,
        (width, height),
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        data,
    )
}

/// 8-bit RGB PNG.
pub fn write_png_rgb8(path: &Path, image: &RgbImage) -> Result<(), IoError> {
    write_png(
        path,
        (image.width, image.height),
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &image.data,
    )
}

/// 8-bit RGB PNG in memory (for pages that embed it); `path` names it in errors.
pub fn png_rgb8_bytes(path: &Path, image: &RgbImage) -> Result<Vec<u8>, IoError> {
    let mut out = Vec::new();
    encode_png(
        path,
        &mut out,
        (image.width, image.height),
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &image.data,
    )?;
    Ok(out)
}

/// Baseline JPEG, `quality` 1..=100: chroma 4:4:4 from quality 90 up, 4:2:0 below (the
/// encoder's default).
pub fn write_jpeg_rgb8(path: &Path, image: &RgbImage, quality: u8) -> Result<(), IoError> {
    let mut out = Vec::new();
    let enc = jpeg_encoder::Encoder::new(&mut out, quality.clamp(1, 100));
    enc.encode(
        &image.data,
        image.width as u16,
        image.height as u16,
        jpeg_encoder::ColorType::Rgb,
    )
    .map_err(|e| IoError::encode(path, e.to_string()))?;
    write_bytes(path, &out)
}

/// Pretty JSON, atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), IoError> {
    let text =
        serde_json::to_string_pretty(value).map_err(|e| IoError::encode(path, e.to_string()))?;
    write_bytes(path, text.as_bytes())
}

/// Creates `dir` (and parents) if it does not exist.
pub fn ensure_dir(dir: &Path) -> Result<(), IoError> {
    fs::create_dir_all(dir).map_err(|e| IoError::io(dir, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_writes_replace_whole_files_and_leave_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.bin");
        write_bytes(&p, b"first").unwrap();
        write_bytes(&p, b"second").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"second");
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "a temporary file was left behind");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = fs::metadata(&p).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o644, "outputs are readable like any other file");
        }
        let failed = atomic_write(&p, |_| Err(IoError::encode(&p, "refused".to_string())));
        assert!(failed.is_err());
        assert_eq!(
            fs::read(&p).unwrap(),
            b"second",
            "a failed write leaves the old file"
        );
    }
}
