//! Decoders against files written by the crate's own writers (and the png/tiff encoders
//! for layouts our writers do not produce), plus corrupt, truncated and foreign inputs.

use std::path::Path;

use dualbracket_core::{LoadRequest, Luma, Plane, RgbImage};
use dualbracket_io::write::{
    write_bytes, write_jpeg_rgb8, write_png_gray16, write_png_gray8, write_png_rgb8, write_tiff_f32,
};
use dualbracket_io::{
    decode_frame, read_dimensions, read_pfm, read_png_gray8, read_tiff_f32, IoError,
};

fn luma(r: u8, g: u8, b: u8) -> f32 {
    (0.299 * r as f32 + 0.587 * g as f32 + 0.114 * b as f32) / 255.0
}

fn smooth_rgb(w: usize, h: usize) -> RgbImage {
    let mut img = RgbImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let i = 3 * (y * w + x);
            img.data[i] = (x * 255 / w.max(1)) as u8;
            img.data[i + 1] = (y * 255 / h.max(1)) as u8;
            img.data[i + 2] = (((x + y) * 2) % 256) as u8 / 2 + 64;
        }
    }
    img
}

fn png_raw(
    path: &Path,
    w: u32,
    h: u32,
    ct: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
    palette: Option<Vec<u8>>,
) {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(ct);
        enc.set_depth(depth);
        if let Some(p) = palette {
            enc.set_palette(p);
        }
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(data).unwrap();
    }
    std::fs::write(path, out).unwrap();
}

/// The error names the file and is of the expected kind.
fn check_err(e: IoError, file: &str, kind: fn(&IoError) -> bool) {
    let msg = e.to_string();
    assert!(msg.contains(file), "message does not name {file}: {msg}");
    assert!(kind(&e), "unexpected variant for {file}: {e:?}");
}
fn is_decode(e: &IoError) -> bool {
    matches!(e, IoError::Decode { .. })
}

#[test]
fn png_gray8_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("g8.png");
    let data: Vec<u8> = (0..12u8).map(|v| v * 20).collect();
    write_png_gray8(&p, 4, 3, &data).unwrap();
    let f = decode_frame(&p, LoadRequest::new(true)).unwrap().frame;
    assert_eq!((f.luma.plane().width, f.luma.plane().height), (4, 3));
    for (l, &v) in f.luma.plane().data.iter().zip(&data) {
        assert_eq!(*l, v as f32 / 255.0);
    }
    let rgb = f.rgb.unwrap();
    assert_eq!(rgb.pixel(1, 0), [20, 20, 20]);
    assert_eq!(read_png_gray8(&p).unwrap(), (4, 3, data));
    assert_eq!(read_dimensions(&p).unwrap(), (4, 3));
}

#[test]
fn png_gray16_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("g16.png");
    let data: Vec<u16> = vec![0, 1, 128, 129, 257, 32768, 65534, 65535];
    write_png_gray16(&p, 4, 2, &data).unwrap();
    let f = decode_frame(&p, LoadRequest::new(true)).unwrap().frame;
    for (l, &v) in f.luma.plane().data.iter().zip(&data) {
        assert_eq!(*l, v as f32 / 65535.0);
    }
    let rgb = f.rgb.unwrap();
    let want: Vec<u8> = data
        .iter()
        .map(|&v| (v as f64 / 257.0).round() as u8)
        .collect();
    let got: Vec<u8> = rgb.data.chunks(3).map(|p| p[0]).collect();
    assert_eq!(got, want);
    // Not an 8-bit mask.
    assert!(matches!(
        read_png_gray8(&p),
        Err(IoError::Unsupported { .. })
    ));
}

#[test]
fn png_rgb8_round_trip_and_luma() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("rgb.png");
    let img = smooth_rgb(17, 9);
    write_png_rgb8(&p, &img).unwrap();
    let f = decode_frame(&p, LoadRequest::new(true)).unwrap().frame;
    assert_eq!(f.rgb.as_ref().unwrap(), &img);
    for (i, l) in f.luma.plane().data.iter().enumerate() {
        let px = &img.data[3 * i..3 * i + 3];
        assert!((l - luma(px[0], px[1], px[2])).abs() < 1e-6);
    }
    let g = decode_frame(&p, LoadRequest::new(false)).unwrap().frame;
    assert!(g.rgb.is_none());
    assert_eq!(g.luma, f.luma);
}

#[test]
fn png_other_layouts() {
    let tmp = tempfile::tempdir().unwrap();
    // 16-bit RGB: luma from the 16-bit values.
    let p = tmp.path().join("rgb16.png");
    let px: [u16; 3] = [65535, 32768, 1000];
    let bytes: Vec<u8> = px.iter().flat_map(|v| v.to_be_bytes()).collect();
    png_raw(
        &p,
        1,
        1,
        png::ColorType::Rgb,
        png::BitDepth::Sixteen,
        &bytes,
        None,
    );
    let f = decode_frame(&p, LoadRequest::new(true)).unwrap().frame;
    let want = (0.299 * 65535.0 + 0.587 * 32768.0 + 0.114 * 1000.0) / 65535.0;
    assert!((f.luma.plane().data[0] - want).abs() < 1e-6);
    assert_eq!(f.rgb.unwrap().data, vec![255, 128, 4]);
    // Palette.
    let p = tmp.path().join("pal.png");
    png_raw(
        &p,
        2,
        1,
        png::ColorType::Indexed,
        png::BitDepth::Eight,
        &[1, 0],
        Some(vec![10, 20, 30, 200, 100, 50]),
    );
    let f = decode_frame(&p, LoadRequest::new(true)).unwrap().frame;
    assert_eq!(f.rgb.unwrap().data, vec![200, 100, 50, 10, 20, 30]);
    assert!((f.luma.plane().data[1] - luma(10, 20, 30)).abs() < 1e-6);
    // Grey + alpha and RGBA: alpha ignored.
    let p = tmp.path().join("ga.png");
    png_raw(
        &p,
        1,
        1,
        png::ColorType::GrayscaleAlpha,
        png::BitDepth::Eight,
        &[99, 7],
        None,
    );
    assert_eq!(
        decode_frame(&p, LoadRequest::new(false))
            .unwrap()
            .frame
            .luma
            .plane()
            .data,
        vec![99.0 / 255.0]
    );
    let p = tmp.path().join("rgba.png");
    png_raw(
        &p,
        1,
        1,
        png::ColorType::Rgba,
        png::BitDepth::Eight,
        &[1, 2, 3, 0],
        None,
    );
    assert_eq!(
        decode_frame(&p, LoadRequest::new(true))
            .unwrap()
            .frame
            .rgb
            .unwrap()
            .data,
        vec![1, 2, 3]
    );
    // 1-bit grey is expanded.
    let p = tmp.path().join("g1.png");
    png_raw(
        &p,
        8,
        1,
        png::ColorType::Grayscale,
        png::BitDepth::One,
        &[0b1010_0000],
        None,
    );
    let f = decode_frame(&p, LoadRequest::new(false)).unwrap().frame;
    assert_eq!(f.luma.plane().data[0], 1.0);
    assert_eq!(f.luma.plane().data[1], 0.0);
}

#[test]
fn tiff_round_trips() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("map.tiff");
    let plane = Plane::from_vec(3, 2, vec![0.0, -1.5, 2.25, f32::NAN, 1e-7, 7.0]);
    write_tiff_f32(&p, &plane).unwrap();
    let back = read_tiff_f32(&p).unwrap();
    assert_eq!((back.width, back.height), (3, 2));
    for (a, b) in back.data.iter().zip(&plane.data) {
        assert!(a == b || (a.is_nan() && b.is_nan()));
    }
    let f = decode_frame(&p, LoadRequest::new(true)).unwrap().frame;
    assert_eq!(f.luma.plane().data[2], 2.25);
    assert_eq!(f.rgb.unwrap().pixel(2, 0), [255, 255, 255]);
    assert_eq!(read_dimensions(&p).unwrap(), (3, 2));

    // 8-bit RGB and 16-bit grey via the tiff encoder.
    use tiff::encoder::{colortype, TiffEncoder};
    let p8 = tmp.path().join("rgb8.tif");
    let img = smooth_rgb(5, 4);
    {
        let mut f = std::fs::File::create(&p8).unwrap();
        let mut enc = TiffEncoder::new(&mut f).unwrap();
        enc.write_image::<colortype::RGB8>(5, 4, &img.data).unwrap();
    }
    let f = decode_frame(&p8, LoadRequest::new(true)).unwrap().frame;
    assert_eq!(f.rgb.unwrap(), img);
    let p16 = tmp.path().join("g16.tif");
    {
        let mut f = std::fs::File::create(&p16).unwrap();
        let mut enc = TiffEncoder::new(&mut f).unwrap();
        enc.write_image::<colortype::Gray16>(2, 1, &[0u16, 65535])
            .unwrap();
    }
    assert_eq!(
        decode_frame(&p16, LoadRequest::new(false))
            .unwrap()
            .frame
            .luma
            .plane()
            .data,
        vec![0.0, 1.0]
    );
    // An integer TIFF is not a float map.
    assert!(matches!(
        read_tiff_f32(&p16),
        Err(IoError::Unsupported { .. })
    ));
}

#[test]
fn jpeg_round_trip_within_tolerance() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("x.jpg");
    let img = smooth_rgb(64, 48);
    write_jpeg_rgb8(&p, &img, 95).unwrap();
    assert_eq!(read_dimensions(&p).unwrap(), (64, 48));
    let f = decode_frame(&p, LoadRequest::new(true)).unwrap().frame;
    let rgb = f.rgb.unwrap();
    let mad: f64 = rgb
        .data
        .iter()
        .zip(&img.data)
        .map(|(&a, &b)| (a as f64 - b as f64).abs())
        .sum::<f64>()
        / img.data.len() as f64;
    assert!(mad < 3.0, "JPEG MAD {mad}");
    // Both paths take the file's Y as the luma: the same values with or without colour,
    // and within rounding of the BT.601 luma of the decoded colour.
    let y = decode_frame(&p, LoadRequest::new(false)).unwrap().frame;
    assert!(y.rgb.is_none());
    assert_eq!(y.luma.plane().data, f.luma.plane().data);
    let d: f64 = rgb
        .data
        .chunks_exact(3)
        .zip(&f.luma.plane().data)
        .map(|(c, &l)| {
            let l601 = (0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64) / 255.0;
            (l601 - l as f64).abs()
        })
        .fold(0.0, f64::max);
    assert!(
        d < 0.02,
        "luma and the decoded colour's BT.601 luma differ by {d}"
    );
}

/// A frame decoded with its luma kept as codes has the luma plane, mean and colour of the
/// plain decode, to the bit, for colour and luma-only decodes of JPEGs (of colours and of
/// greys); an image that is not a JPEG has its plane either way.
#[test]
fn coded_frames_carry_the_luma_of_the_plain_decode() {
    let tmp = tempfile::tempdir().unwrap();
    let colour = tmp.path().join("c.jpg");
    // Odd sizes: partial MCUs.
    write_jpeg_rgb8(&colour, &smooth_rgb(203, 117), 90).unwrap();
    let grey = tmp.path().join("g.jpg");
    let mut g = smooth_rgb(97, 61);
    for px in g.data.chunks_exact_mut(3) {
        (px[1], px[2]) = (px[0], px[0]);
    }
    write_jpeg_rgb8(&grey, &g, 90).unwrap();
    let png = tmp.path().join("p.png");
    write_png_rgb8(&png, &smooth_rgb(31, 17)).unwrap();
    for path in [&colour, &grey] {
        for want_rgb in [true, false] {
            let plain = decode_frame(path, LoadRequest::new(want_rgb))
                .unwrap()
                .frame;
            let mut coded = decode_frame(path, LoadRequest::new(want_rgb).coded(true))
                .unwrap()
                .frame;
            assert_eq!(coded.size(), plain.size());
            assert_eq!(coded.luma_mean, plain.luma_mean, "{path:?} {want_rgb}");
            assert_eq!(
                coded.rgb.as_ref().map(|c| &c.data),
                plain.rgb.as_ref().map(|c| &c.data)
            );
            // Both decodes of a YCbCr JPEG have the Y codes.
            assert!(matches!(coded.luma, Luma::Codes(_)), "{path:?} {want_rgb}");
            let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            let plane = bits(coded.luma.make_plane());
            assert_eq!(plane, bits(&plain.luma.plane()), "{path:?} {want_rgb}");
            assert!(matches!(coded.luma, Luma::Plane(_)));
        }
    }
    let coded = decode_frame(&png, LoadRequest::new(false).coded(true))
        .unwrap()
        .frame;
    assert!(matches!(coded.luma, Luma::Plane(_)));
    assert_eq!(
        coded.luma.plane().data,
        decode_frame(&png, LoadRequest::new(false))
            .unwrap()
            .frame
            .luma
            .plane()
            .data
    );
}

/// Decoding into recycled frame buffers (dualbracket_core::buffers) gives exactly what
/// decoding into fresh ones does: the decoder writes every byte, partial MCUs included.
#[test]
fn recycled_buffers_leave_no_trace_in_a_decoded_frame() {
    use dualbracket_core::buffers;
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("big.jpg");
    // Odd sizes (partial MCUs), large enough to be pooled.
    let (w, h) = (701, 503);
    write_jpeg_rgb8(&p, &smooth_rgb(w, h), 90).unwrap();
    for want_rgb in [true, false] {
        buffers::clear();
        let fresh = decode_frame(&p, LoadRequest::new(want_rgb)).unwrap().frame;
        // (A luma-only decode hands its decoder buffer back.)
        buffers::clear();
        // Garbage of exactly the lengths the decoder (its grey or luma, and its colour)
        // and the luma conversion ask for.
        buffers::give_u8(vec![0xAB; w * h]);
        if want_rgb {
            buffers::give_u8(vec![0xCD; 3 * w * h]);
        }
        buffers::give_f32(vec![f32::NAN; w * h]);
        assert_eq!(buffers::held(), (1, 1 + want_rgb as usize));
        let recycled = decode_frame(&p, LoadRequest::new(want_rgb)).unwrap().frame;
        assert_eq!(buffers::held().0, 0, "the luma took the pooled buffer");
        // The decoder took them, and handed its grey or luma back once converted.
        assert_eq!(
            buffers::held().1,
            1,
            "the decoder's grey or luma buffer is back"
        );
        if want_rgb {
            assert_eq!(recycled.rgb.unwrap().data, fresh.rgb.unwrap().data);
        }
        assert_eq!(recycled.luma.plane().data, fresh.luma.plane().data);
    }
    buffers::clear();
}

#[test]
fn truncated_files_are_decode_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let img = smooth_rgb(64, 48);
    let jpg = tmp.path().join("t.jpg");
    write_jpeg_rgb8(&jpg, &img, 90).unwrap();
    let png_p = tmp.path().join("t.png");
    write_png_rgb8(&png_p, &img).unwrap();
    let tif = tmp.path().join("t.tif");
    write_tiff_f32(&tif, &Plane::new(64, 48, 0.5)).unwrap();
    for (p, name) in [(&jpg, "cut.jpg"), (&png_p, "cut.png"), (&tif, "cut.tif")] {
        let bytes = std::fs::read(p).unwrap();
        for frac in [0.5, 0.9] {
            let cut = tmp.path().join(name);
            write_bytes(&cut, &bytes[..(bytes.len() as f64 * frac) as usize]).unwrap();
            let e = decode_frame(&cut, LoadRequest::new(true)).unwrap_err();
            check_err(e, name, is_decode);
        }
        // Header only: dimensions may still be readable, pixels are not.
        let cut = tmp.path().join(name);
        write_bytes(&cut, &bytes[..40.min(bytes.len())]).unwrap();
        assert!(decode_frame(&cut, LoadRequest::new(false)).is_err());
    }
}

#[test]
fn foreign_and_empty_files() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path().join("notes.jpg");
    std::fs::write(&t, "this is a text file, not a JPEG\n").unwrap();
    check_err(
        decode_frame(&t, LoadRequest::new(false)).unwrap_err(),
        "notes.jpg",
        is_decode,
    );
    check_err(read_dimensions(&t).unwrap_err(), "notes.jpg", is_decode);
    let e = tmp.path().join("empty.png");
    std::fs::write(&e, "").unwrap();
    check_err(
        decode_frame(&e, LoadRequest::new(false)).unwrap_err(),
        "empty.png",
        is_decode,
    );
    let b = tmp.path().join("pic.png");
    std::fs::write(&b, b"BM\x36\0\0\0\0\0\0\0\x36\0\0\0").unwrap();
    check_err(
        decode_frame(&b, LoadRequest::new(false)).unwrap_err(),
        "pic.png",
        |e| matches!(e, IoError::Unsupported { .. }),
    );
    let m = tmp.path().join("missing.png");
    check_err(
        decode_frame(&m, LoadRequest::new(false)).unwrap_err(),
        "missing.png",
        |e| matches!(e, IoError::Io { .. }),
    );
}

#[test]
fn huge_declared_dimensions_are_refused_before_allocating() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("huge.png");
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, 60_000, 60_000);
        enc.set_color(png::ColorType::Rgb);
        let w = enc.write_header().unwrap();
        drop(w);
    }
    std::fs::write(&p, &out).unwrap();
    check_err(
        decode_frame(&p, LoadRequest::new(false)).unwrap_err(),
        "huge.png",
        |e| matches!(e, IoError::Limits { .. }),
    );
    // A JPEG whose frame header claims 0 × 0.
    let j = tmp.path().join("zero.jpg");
    std::fs::write(
        &j,
        [0xFF, 0xD8, 0xFF, 0xC0, 0, 11, 8, 0, 0, 0, 0, 1, 1, 0x11, 0],
    )
    .unwrap();
    assert!(read_dimensions(&j).is_err());
    assert!(decode_frame(&j, LoadRequest::new(false)).is_err());
}

fn pfm_bytes(w: usize, h: usize, scale: &str, rows_bottom_up: &[f32], little: bool) -> Vec<u8> {
    let mut b = format!("Pf\n{w} {h}\n{scale}\n").into_bytes();
    for v in rows_bottom_up {
        b.extend_from_slice(&if little {
            v.to_le_bytes()
        } else {
            v.to_be_bytes()
        });
    }
    b
}

#[test]
fn pfm_flip_and_byte_order() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("d.pfm");
    // Stored bottom row first: [4, 5, 6] is the bottom row.
    std::fs::write(
        &p,
        pfm_bytes(3, 2, "-1.0", &[4.0, 5.0, 6.0, 1.0, 2.0, 3.0], true),
    )
    .unwrap();
    let pl = read_pfm(&p).unwrap();
    assert_eq!(pl.data, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    std::fs::write(
        &p,
        pfm_bytes(3, 2, "1.0", &[4.0, 5.0, 6.0, 1.0, 2.0, 3.0], false),
    )
    .unwrap();
    assert_eq!(
        read_pfm(&p).unwrap().data,
        vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    );
    let full = pfm_bytes(3, 2, "-1", &[0.0; 6], true);
    std::fs::write(&p, &full[..full.len() - 3]).unwrap();
    check_err(read_pfm(&p).unwrap_err(), "d.pfm", is_decode);
    std::fs::write(&p, b"PF\n1 1\n-1\n\0\0\0\0\0\0\0\0\0\0\0\0").unwrap();
    assert!(matches!(read_pfm(&p), Err(IoError::Unsupported { .. })));
    std::fs::write(&p, b"P6\n").unwrap();
    check_err(read_pfm(&p).unwrap_err(), "d.pfm", is_decode);
}
