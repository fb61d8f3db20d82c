//! Decoding one 720 × 480 JPEG frame (quality 90, which the encoder writes 4:4:4), luma only
//! and with colour, by our own decoder (`src/jpeg.rs`) and by zune-jpeg for comparison:
//! `cargo bench -p dualbracket-io`. This is the floor that the whole depth run is measured
//! against (`dualbracket bench`).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use dualbracket_core::{buffers, LoadRequest};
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
    // As the pipeline decodes: the frame's buffers handed back for the next frame. Ours
    // (src/jpeg.rs) includes reading the file and converting to f32 luma; zune-jpeg's is its
    // decode alone, into a buffer kept between runs.
    let data = std::fs::read(&path).unwrap();
    // Ours on `file`, luma only and with colour, under `label`.
    let ours = |c: &mut Criterion, label: &str, file: &std::path::Path| {
        for (name, colour) in [("luma", false), ("luma + colour", true)] {
            c.bench_function(&format!("decode JPEG {label} {name}"), |b| {
                b.iter(|| {
                    let f = decode_frame(black_box(file), LoadRequest::new(colour))
                        .unwrap()
                        .frame;
                    f.luma.give_back();
                    if let Some(rgb) = f.rgb {
                        buffers::give_u8(rgb.data);
                    }
                })
            });
        }
    };
    ours(c, "720x480", &path);
    // A camera's frame of your own, if given (e.g. one of `dualbracket bench`'s stacks):
    // DUALBRACKET_DECODE_FILE=path cargo bench -p dualbracket-io -- file
    if let Some(own) = std::env::var_os("DUALBRACKET_DECODE_FILE") {
        ours(c, "file", std::path::Path::new(&own));
    }
    use zune_jpeg::zune_core::{colorspace::ColorSpace, options::DecoderOptions};
    for (name, space) in [("luma", ColorSpace::Luma), ("colour", ColorSpace::RGB)] {
        let opts = DecoderOptions::default().jpeg_set_out_colorspace(space);
        let mut out = vec![0u8; 720 * 480 * space.num_components()];
        c.bench_function(&format!("decode JPEG 720x480 {name}, zune-jpeg"), |b| {
            b.iter(|| {
                zune_jpeg::JpegDecoder::new_with_options(black_box(data.as_slice()), opts)
                    .decode_into(&mut out)
                    .unwrap()
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = decode
}
criterion_main!(benches);
