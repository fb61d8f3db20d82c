//! `dualbracket-sim`: a physically based renderer of a dual bracketing (N focus steps × M
//! f-numbers) with exact ground truth — the test oracle of the depth pipeline.
//!
//! A scene ([`scene`]) is traced through a pinhole into a sharp image, a per-pixel depth
//! map and a low-texture mask. Each frame (k, a) is then rendered ([`render`]) with the
//! thin-lens blur of `dualbracket_core::optics` as a disc PSF, layered occlusion
//! compositing, focus breathing, Av-mode exposure jitter, sensor noise (optionally drawn on
//! a Bayer mosaic and demosaiced, [`EffectsConfig::camera`]) and 8-bit quantisation.
//! Surfaces carry procedural, photo-like or photographic textures ([`texture`]);
//! [`stats`] measures an image's flat-area noise and its share of fine detail. [`stack::write_stack`] writes the frames, the ground truth and
//! `bracket.json` (docs/design.md#manifest). Everything is deterministic in the config seed.
//!
//! ```no_run
//! use dualbracket_sim::{write_stack, PreparedScene, SceneKind, SimConfig};
//!
//! // The default: desk scene, Canon 600D + 18 mm, 34 focus steps × 10 f-numbers, 720×480.
//! let config = SimConfig { scene: SceneKind::from_name("desk")?, ..SimConfig::default() };
//! let summary = write_stack(std::path::Path::new("stack"), &config, None)?;
//! println!("{} frames in {:.1} s", summary.frames.len(), summary.seconds);
//!
//! // Or in memory, frame by frame, without touching the disk:
//! let small = SimConfig::small(96, 64, 5, 3);
//! let prepared = PreparedScene::new(&small)?;
//! let frame = prepared.render_frame(2, 0); // focus step 2, widest aperture
//! let depth = prepared.scene.reference_depth_m(); // ground truth, metres
//! # let _ = (frame, depth);
//! # Ok::<(), dualbracket_sim::SimError>(())
//! ```

pub mod camera;
pub mod error;
pub mod render;
pub mod rng;
pub mod scene;
pub mod stack;
pub mod stats;
pub mod texture;

pub use camera::{canon_f_numbers, BracketConfig, CameraConfig, EffectsConfig, SimConfig};
pub use error::SimError;
pub use render::{DiscKernel, LinearImage, PreparedScene};
pub use scene::{Geometry, Material, Sample, Scene, SceneKind, Shape};
pub use stack::{
    apply_camera_to_stack, render_stack_in_memory, write_prepared, write_stack, SimSummary,
};
pub use stats::{image_stats, rgb_image_stats, ImageStats};
pub use texture::{PhotoTexture, TextureFamily};

#[cfg(test)]
mod joint_fit_tests;
#[cfg(test)]
mod realism_tests;
#[cfg(test)]
mod tests;
