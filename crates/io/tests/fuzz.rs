//! Hostile input never panics: random bytes (raw, or behind each format's signature, or a
//! valid file with random corruption) into the decoders and the EXIF reader, and random
//! JSON into the manifest parser and Stack::open.

use dualbracket_core::{LoadRequest, RgbImage};
use dualbracket_io::stack::parse_manifest;
use dualbracket_io::write::{write_jpeg_rgb8, write_png_rgb8, write_tiff_f32};
use dualbracket_io::{decode_frame, read_dimensions, read_exif, read_pfm, Stack};
use proptest::prelude::*;

fn decode_all(bytes: &[u8]) {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("x.jpg");
    std::fs::write(&p, bytes).unwrap();
    let _ = decode_frame(&p, LoadRequest::new(false));
    let _ = decode_frame(&p, LoadRequest::new(true));
    let _ = read_dimensions(&p);
    let _ = read_exif(&p);
    let _ = read_pfm(&p);
}

fn valid_files() -> Vec<Vec<u8>> {
    let tmp = tempfile::tempdir().unwrap();
    let mut img = RgbImage::new(24, 16);
    for (i, v) in img.data.iter_mut().enumerate() {
        *v = (i * 7 % 251) as u8;
    }
    let j = tmp.path().join("a.jpg");
    write_jpeg_rgb8(&j, &img, 80).unwrap();
    let p = tmp.path().join("a.png");
    write_png_rgb8(&p, &img).unwrap();
    let t = tmp.path().join("a.tif");
    write_tiff_f32(&t, &dualbracket_core::Plane::new(24, 16, 0.25)).unwrap();
    [j, p, t]
        .iter()
        .map(|f| std::fs::read(f).unwrap())
        .collect()
}

fn json_value() -> impl Strategy<Value = serde_json::Value> {
    let leaf = prop_oneof![
        Just(serde_json::Value::Null),
        any::<bool>().prop_map(serde_json::Value::Bool),
        any::<i64>().prop_map(|v| serde_json::json!(v)),
        any::<f64>().prop_map(|v| serde_json::json!(v)),
        "[a-z_./]{0,12}".prop_map(serde_json::Value::String),
    ];
    leaf.prop_recursive(4, 32, 6, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..6).prop_map(serde_json::Value::Array),
            prop::collection::vec(
                (
                    prop_oneof![
                        Just("frames".to_string()),
                        Just("file".to_string()),
                        Just("focus_index".to_string()),
                        Just("aperture_index".to_string()),
                        Just("f_number".to_string()),
                        Just("focus_distance_m".to_string()),
                        Just("ground_truth".to_string()),
                        "[a-z]{1,6}",
                    ],
                    inner
                ),
                0..6
            )
            .prop_map(|kv| serde_json::Value::Object(kv.into_iter().collect())),
        ]
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2048), sig in 0usize..5) {
        let prefix: &[u8] = match sig {
            0 => &[],
            1 => &[0xFF, 0xD8, 0xFF],
            2 => b"\x89PNG\r\n\x1a\n",
            3 => b"II*\0",
            _ => b"Pf\n4 4\n-1\n",
        };
        let mut b = prefix.to_vec();
        b.extend_from_slice(&bytes);
        decode_all(&b);
    }

    #[test]
    fn corrupted_valid_files_never_panic(which in 0usize..3, flips in prop::collection::vec((any::<usize>(), any::<u8>()), 1..12), cut in any::<usize>()) {
        let files = valid_files();
        let mut b = files[which].clone();
        for (at, v) in flips {
            let i = at % b.len();
            b[i] = v;
        }
        let keep = b.len() - cut % (b.len() / 2).max(1);
        b.truncate(keep);
        decode_all(&b);
    }

    #[test]
    fn random_json_never_panics(v in json_value(), raw in "[\\[\\]{}\":,0-9a-z. -]{0,64}") {
        let path = std::path::Path::new("bracket.json");
        let _ = parse_manifest(path, &v.to_string());
        let _ = parse_manifest(path, &raw);
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(tmp.path().join("bracket.json"), v.to_string()).unwrap();
        let _ = Stack::open(tmp.path());
    }
}
