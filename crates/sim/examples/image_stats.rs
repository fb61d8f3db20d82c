//! Prints the flat-area noise σ and the high-frequency share ([`dualbracket_sim::stats`])
//! of each image given (JPEG, PNG): `cargo run --release -p dualbracket-sim --example
//! image_stats -- IMAGE...`.

use std::path::Path;

use dualbracket_core::LoadRequest;

fn main() {
    let paths: Vec<String> = std::env::args().skip(1).collect();
    if paths.is_empty() {
        eprintln!("usage: image_stats IMAGE...");
        std::process::exit(2);
    }
    let mut failed = false;
    for p in &paths {
        match dualbracket_io::decode::decode_frame(Path::new(p), LoadRequest::new(true)) {
            Ok(decoded) => {
                let rgb = decoded.frame.rgb.expect("decoded with colour");
                let s = dualbracket_sim::rgb_image_stats(&rgb);
                println!(
                    "{p}: {}x{} noise sigma {:.3}/255 (luma {:.3}), high-frequency share {:.4} ({} flat blocks)",
                    rgb.width,
                    rgb.height,
                    s.noise_sigma_255,
                    s.luma_noise_sigma_255,
                    s.high_freq_share,
                    s.flat_blocks
                );
            }
            Err(e) => {
                eprintln!("{p}: {e}");
                failed = true;
            }
        }
    }
    if failed {
        std::process::exit(1);
    }
}
