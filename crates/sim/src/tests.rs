//! Tests against known answers: the thin-lens PSF, focus selection, seams, occlusion,
//! breathing, determinism and the files of a written stack.

use std::path::PathBuf;

use dualbracket_core::optics;

use crate::camera::{EffectsConfig, SimConfig};
use crate::render::{
    render_region, render_region_reference, DiscKernel, PreparedScene, Rect, Source,
};
use crate::rng::Rng;
use crate::scene::{Geometry, Material, Sample, SceneKind, Shape};
use crate::stack::{write_stack, MANIFEST};

fn ideal(width: usize, height: usize, n_focus: usize, n_apertures: usize) -> SimConfig {
    SimConfig {
        effects: EffectsConfig::ideal(),
        ..SimConfig::small(width, height, n_focus, n_apertures)
    }
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dualbracket-sim-{}-{}", name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
#[ignore]
fn default_stack_timing() {
    let dir = temp_dir("default");
    let s = write_stack(&dir, &SimConfig::default(), None).unwrap();
    eprintln!(
        "default stack: {} frames in {:.2} s",
        s.frames.len(),
        s.seconds
    );
    let _ = std::fs::remove_dir_all(&dir);
}
