//! Tests of the camera-realism features: texture families, the fine scene, demosaiced noise
//! and the image statistics that measure them.

use std::path::PathBuf;

use dualbracket_core::{LoadRequest, RgbImage};

use crate::camera::{EffectsConfig, SimConfig, DEMOSAIC_NOISE_VARIANCE};
use crate::render::{bayer_demosaic_noisy, LinearImage, PreparedScene};
use crate::rng::Rng;
use crate::scene::{Sample, SceneKind, FINE_DARK_ALBEDO, FINE_RODS, FINE_WIRES};
use crate::stats::{high_frequency_share, rgb_image_stats, HIGH_FREQ_CUTOFF};
use crate::texture::TextureFamily;

/// The project's photographs (`DUALBRACKET_TEXTURES`, or `shared/data/textures` beside the
/// checkout) or, where there are none, smooth synthetic photographs written to a temp folder.
fn photo_dir() -> PathBuf {
    let candidates = [
        std::env::var_os("DUALBRACKET_TEXTURES").map(PathBuf::from),
        Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/textures")),
        Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/textures")),
    ];
    for dir in candidates.into_iter().flatten() {
        if crate::texture::photo_files(&dir).is_ok() {
            return dir;
        }
    }
    let dir = std::env::temp_dir().join(format!("dbsim-photos-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (w, h) = (640usize, 400usize);
    for k in 0..4u64 {
        let mut rng = Rng::new(100 + k);
        let waves: Vec<[f64; 4]> = (0..6)
            .map(|_| {
                [
                    rng.range(0.002, 0.03),
                    rng.range(0.0, std::f64::consts::TAU),
                    rng.range(0.0, std::f64::consts::TAU),
                    rng.range(0.03, 0.12),
                ]
            })
            .collect();
        let mut data = Vec::with_capacity(3 * w * h);
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let mut v = 0.45 + 0.05 * c as f64;
                    for wv in &waves {
                        let (f, a, p, amp) = (wv[0], wv[1], wv[2], wv[3]);
                        v += amp
                            * (f * (x as f64 * a.cos() + y as f64 * a.sin()) + p + c as f64).sin();
                    }
                    data.push((v.clamp(0.0, 1.0) * 255.0).round() as u8);
                }
            }
        }
        dualbracket_io::write::write_png_rgb8(
            &dir.join(format!("synthetic{k}.png")),
            &RgbImage::from_vec(w, h, data),
        )
        .unwrap();
    }
    dir
}

fn desk(width: usize, height: usize, textures: TextureFamily) -> SimConfig {
    SimConfig {
        textures,
        ..SimConfig::small(width, height, 2, 1)
    }
}

/// High-frequency share of the luma of an 8-bit RGB image.
fn hf_share(img: &RgbImage) -> f64 {
    rgb_image_stats(img).high_freq_share
}

#[test]
fn procedural_family_is_the_original_geometry() {
    for kind in [SceneKind::Desk, SceneKind::Plane, SceneKind::Steps] {
        let a = kind.geometry(5);
        let b = kind
            .textured_geometry(5, &TextureFamily::Procedural)
            .unwrap();
        assert_eq!(a, b);
    }
    // New fields stay out of a default config's JSON.
    let text = serde_json::to_string(&SimConfig::default()).unwrap();
    assert!(
        !text.contains("textures") && !text.contains("demosaic"),
        "{text}"
    );
    let back: SimConfig = serde_json::from_str(&text).unwrap();
    assert_eq!(back, SimConfig::default());
    let photo = SimConfig {
        textures: TextureFamily::Photo {
            dir: "/some/where".into(),
        },
        ..SimConfig::default()
    };
    let text = serde_json::to_string(&photo).unwrap();
    assert_eq!(serde_json::from_str::<SimConfig>(&text).unwrap(), photo);
    let like: SimConfig = serde_json::from_str(r#"{"textures": "photolike"}"#).unwrap();
    assert_eq!(like.textures, TextureFamily::PhotoLike);
}

#[test]
fn photo_textures_have_far_less_fine_detail_than_procedural() {
    let dir = photo_dir();
    let families = [
        ("procedural", TextureFamily::Procedural),
        ("photolike", TextureFamily::PhotoLike),
        ("photo", TextureFamily::Photo { dir: dir.clone() }),
    ];
    let mut shares = Vec::new();
    for (name, family) in families {
        // The stack's size, 720×480: the share depends on the scale of the picture.
        let config = SimConfig {
            effects: EffectsConfig::ideal(),
            ..desk(720, 480, family)
        };
        let p = PreparedScene::new(&config).unwrap();
        let sharp = hf_share(&p.scene.reference_sharp());
        // The sharper frame of the two: the far focus step (most of the desk lies far).
        let frame = hf_share(&p.render_frame(1, 0));
        eprintln!("{name}: high-frequency share sharp {sharp:.4}, far-focus frame {frame:.4}");
        shares.push((sharp, frame));
    }
    let (proc, like, photo) = (shares[0], shares[1], shares[2]);
    assert!(photo.0 < 0.4 * proc.0, "{photo:?} vs {proc:?}");
    assert!(photo.1 < 0.6 * proc.1, "{photo:?} vs {proc:?}");
    assert!(like.0 < 0.2 * proc.0, "{like:?} vs {proc:?}");
    assert!(like.1 < 0.3 * proc.1, "{like:?} vs {proc:?}");
    // Photo-like: in the photographs' range.
    assert!((0.002..0.015).contains(&like.0), "{like:?}");
    // Still textured: not a flat image.
    assert!(photo.0 > 1e-4 && like.0 > 1e-4, "{photo:?} {like:?}");
}

#[test]
fn photo_family_loads_and_keeps_the_low_texture_box() {
    let dir = photo_dir();
    let config = desk(180, 120, TextureFamily::Photo { dir: dir.clone() });
    let p = PreparedScene::new(&config).unwrap();
    let low = p.scene.reference_low_texture();
    assert!(low.iter().filter(|&&v| v == 255).count() > 100);
    // Deterministic in the seed.
    let q = PreparedScene::new(&config).unwrap();
    assert_eq!(p.scene.rgb, q.scene.rgb);
    // A missing folder is an error naming it.
    let bad = desk(
        64,
        48,
        TextureFamily::Photo {
            dir: dir.join("no-such-folder"),
        },
    );
    let e = PreparedScene::new(&bad).unwrap_err().to_string();
    assert!(e.contains("no-such-folder"), "{e}");
}

/// Per-channel standard deviation (RMS over the channels) of an 8-bit RGB image inside a
/// border of `b` pixels, /255.
fn pixel_sigma_255(img: &RgbImage, b: usize) -> f64 {
    let mut var = 0.0;
    for c in 0..3 {
        let v: Vec<f64> = (b..img.height - b)
            .flat_map(|y| (b..img.width - b).map(move |x| (x, y)))
            .map(|(x, y)| img.data[3 * (y * img.width + x) + c] as f64)
            .collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        var += v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64 / 3.0;
    }
    var.sqrt()
}

fn flat_grey(config: &SimConfig) -> PreparedScene {
    PreparedScene::with_pixels(config, |_, _| Sample {
        rgb: [0.5; 3],
        depth_m: 1.0,
        low_texture: false,
    })
    .unwrap()
}

#[test]
fn camera_preset_hits_its_sigma_at_mid_grey() {
    for (sigma, jpeg) in [(2.0, None), (4.0, None), (8.0, None), (4.0, Some(95))] {
        let config = SimConfig {
            effects: EffectsConfig::camera(sigma, jpeg),
            ..SimConfig::small(240, 160, 2, 1)
        };
        assert!(config.effects.demosaic_noise);
        assert_eq!(config.effects.lossless, jpeg.is_none());
        let p = flat_grey(&config);
        let img = p.render_frame(0, 0);
        let measured = pixel_sigma_255(&img, 2);
        let stats = rgb_image_stats(&img);
        eprintln!(
            "preset σ {sigma}: per-pixel σ {measured:.3}, Immerkær {:.3} (luma {:.3})",
            stats.noise_sigma_255, stats.luma_noise_sigma_255
        );
        assert!(
            (measured - sigma).abs() < 0.15 * sigma,
            "preset σ {sigma}: measured {measured}"
        );
    }
    // σ 0: no noise at all.
    let config = SimConfig {
        effects: EffectsConfig::camera(0.0, None),
        ..SimConfig::small(64, 48, 2, 1)
    };
    let img = flat_grey(&config).render_frame(0, 0);
    assert_eq!(pixel_sigma_255(&img, 0), 0.0);
}

#[test]
fn demosaiced_noise_is_correlated_and_has_the_stated_variance() {
    let (w, h) = (256, 256);
    let lin = LinearImage {
        width: w,
        height: h,
        data: vec![[0.5; 3]; w * h],
    };
    let sigma = 0.02f32;
    let out = bayer_demosaic_noisy(&lin, 1.0, sigma, 0.0, &mut Rng::new(9));
    let (mut var, mut cov) = (0.0, 0.0);
    let mut n = 0.0;
    for y in 2..h - 2 {
        for x in 2..w - 3 {
            for (&a, &b) in out[y * w + x].iter().zip(&out[y * w + x + 1]) {
                let (a, b) = (a as f64 - 0.5, b as f64 - 0.5);
                var += a * a;
                cov += a * b;
            }
            n += 3.0;
        }
    }
    let (var, corr) = (var / n, cov / var);
    let want = DEMOSAIC_NOISE_VARIANCE * (sigma as f64).powi(2);
    assert!((var - want).abs() < 0.05 * want, "{var} vs {want}");
    assert!(corr > 0.2, "neighbour correlation {corr}");
    // Noise-free, a flat grey stays exactly flat.
    let out = bayer_demosaic_noisy(&lin, 1.0, 0.0, 0.0, &mut Rng::new(9));
    assert!(out
        .iter()
        .all(|c| c.iter().all(|&v| (v - 0.5).abs() < 1e-6)));
}

#[test]
fn fine_scene_renders_and_has_the_rod_depths() {
    let config = SimConfig {
        scene: SceneKind::from_name("fine").unwrap(),
        ..SimConfig::small(720, 480, 2, 1)
    };
    assert_eq!(config.scene.name(), "fine");
    let p = PreparedScene::new(&config).unwrap();
    let depth = p.scene.reference_depth_m();
    let (w, h) = (depth.width, depth.height);
    for &(_, z, width) in &FINE_RODS {
        let rows = (0..h)
            .filter(|&y| {
                (0..w).any(|x| {
                    let d = depth.at(x, y) as f64;
                    d >= z - 1e-4 && d <= z + width + 1e-4
                })
            })
            .count();
        assert!(rows as f64 > 0.8 * h as f64, "rod at {z} m in {rows} rows");
    }
    for wire in &FINE_WIRES {
        let (z, r) = (wire.depth_m, wire.radius_m);
        let n = depth
            .data
            .iter()
            .filter(|&&d| (d as f64) >= z - r - 1e-4 && (d as f64) <= z + 1e-4)
            .count();
        assert!(n > 300, "wire at {z} m: {n} pixels");
    }
    // The dark panel at 1.6 m.
    let sharp = p.scene.reference_sharp();
    let dark: Vec<f64> = (0..w * h)
        .filter(|&i| (depth.data[i] - 1.6).abs() < 1e-4)
        .map(|i| {
            let c = &sharp.data[3 * i..3 * i + 3];
            (0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64) / 255.0
        })
        .collect();
    assert!(dark.len() > 10_000, "{}", dark.len());
    let mean = dark.iter().sum::<f64>() / dark.len() as f64;
    assert!(
        mean > 0.5 * FINE_DARK_ALBEDO as f64 && mean < 1.6 * FINE_DARK_ALBEDO as f64,
        "dark panel mean {mean}"
    );
    let frame = p.render_frame(1, 0);
    assert_eq!((frame.width, frame.height), (720, 480));
    let luma: Vec<f64> = frame.data.chunks_exact(3).map(|c| c[1] as f64).collect();
    assert!(high_frequency_share(&luma, 720, 480, HIGH_FREQ_CUTOFF) > 1e-4);
    // Other families render the fine scene too.
    let like = SimConfig {
        textures: TextureFamily::PhotoLike,
        ..config.clone()
    };
    let q = PreparedScene::new(&like).unwrap();
    assert_eq!(q.scene.depth_m, p.scene.depth_m);
}

/// Prints the statistics of desk stacks at 720×480 for the three texture families and the
/// camera presets (for the README; `--ignored --nocapture`).
#[test]
#[ignore]
fn print_realism_statistics() {
    let dir = photo_dir();
    for family in [
        TextureFamily::Procedural,
        TextureFamily::PhotoLike,
        TextureFamily::Photo { dir },
    ] {
        let config = desk(720, 480, family.clone());
        let p = PreparedScene::new(&config).unwrap();
        let sharp = rgb_image_stats(&p.scene.reference_sharp());
        let frames: Vec<f64> = (0..2).map(|k| hf_share(&p.render_frame(k, 0))).collect();
        eprintln!(
            "{family:?}: sharp {:.4}, frames {:?}",
            sharp.high_freq_share, frames
        );
    }
    // The camera presets on a flat mid-grey: per-pixel σ and Immerkær's reading, lossless
    // and through the JPEG writer.
    let tmp = std::env::temp_dir().join(format!("dbsim-jpeg-{}.jpg", std::process::id()));
    for sigma in [1.0, 2.0, 4.0, 8.0] {
        for q in [None, Some(95u8), Some(85)] {
            let config = SimConfig {
                effects: EffectsConfig::camera(sigma, q),
                ..SimConfig::small(480, 320, 2, 1)
            };
            let mut img = flat_grey(&config).render_frame(0, 0);
            if let Some(q) = q {
                dualbracket_io::write::write_jpeg_rgb8(&tmp, &img, q).unwrap();
                img = dualbracket_io::decode::decode_frame(&tmp, LoadRequest::new(true))
                    .unwrap()
                    .frame
                    .rgb
                    .unwrap();
            }
            let st = rgb_image_stats(&img);
            eprintln!(
                "preset σ {sigma} jpeg {q:?}: per-pixel σ {:.3}, Immerkær {:.3} (luma {:.3})",
                pixel_sigma_255(&img, 2),
                st.noise_sigma_255,
                st.luma_noise_sigma_255
            );
        }
    }
    let _ = std::fs::remove_file(&tmp);
}
