//! Decoding one 720 × 480 JPEG frame (quality 90, 4:2:0, as a camera writes it), luma only
//! (our own decoder, and zune-jpeg's for comparison) and with colour: `cargo bench -p dualbracket-io`. This is the floor that the whole depth
//! run is measured against (`dualbracket bench`).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dualbracket_io::decode::decode_frame;

fn decode(c: &mut Criterion) {
    let (w, h) = (720u16, 480u16);
    // A textured image: smooth gradients plus fine detail, so the entropy coder has work.
    let mut rgb = Vec::with_capacity(w as usize * h as usize * 3);
    for y in 0..h as u32 {
        for x in 0..w as u32 {
            let t = (x.wrapping_mul(2654435761) ^ y.wrapping_mul(40503)) >> 24;
            rgb.extend_from_slice(&[
                (x / 3 + t / 4) as u8,
                (y / 2 + t / 3) as u8,
                ((x + y) / 5 + t / 2) as u8,
            ]);
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame.jpg");
    jpeg_encoder::Encoder::new_file(&path, 90)
        .unwrap()
        .encode(&rgb, w, h, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    c.bench_function("decode JPEG 720x480 luma", |b| {
        b.iter(|| decode_frame(black_box(&path), false).unwrap())
    });
    // The same luma from zune-jpeg, which decodes every other kind of file (the luma above
    // is our own decoder's, src/jpeg.rs).
    let data = std::fs::read(&path).unwrap();
    c.bench_function("decode JPEG 720x480 luma, zune-jpeg", |b| {
        use zune_jpeg::zune_core::{colorspace::ColorSpace, options::DecoderOptions};
        let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::Luma);
        b.iter(|| {
            zune_jpeg::JpegDecoder::new_with_options(black_box(data.as_slice()), opts)
                .decode()
                .unwrap()
        })
    });
    c.bench_function("decode JPEG 720x480 luma + colour", |b| {
        b.iter(|| decode_frame(black_box(&path), true).unwrap())
    });
    c.bench_function("decode JPEG 720x480 colour, zune-jpeg", |b| {
        use zune_jpeg::zune_core::{colorspace::ColorSpace, options::DecoderOptions};
        let opts = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
        b.iter(|| {
            zune_jpeg::JpegDecoder::new_with_options(black_box(data.as_slice()), opts)
                .decode()
                .unwrap()
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = decode
}
criterion_main!(benches);
