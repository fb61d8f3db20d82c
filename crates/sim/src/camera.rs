//! The simulated camera and bracketing as plain configuration: a Canon 600D body with an
//! 18 mm lens, a focus bracket evenly spaced in dioptres from a near focus to the
//! hyperfocal distance, an f-number list from Canon's 1/3-stop scale, and the effects that
//! make frames realistic (focus breathing, Av-mode exposure jitter, sensor noise, JPEG).
//!
//! Units: lengths in the names (`_mm`, `_m`), image sizes in pixels, noise levels in
//! [0, 1] intensity units, exposure in seconds. Every struct is serde (de)serialisable and
//! has the documented defaults, so a `SimConfig` can live in a JSON file.

use serde::{Deserialize, Serialize};

use dualbracket_core::optics;

use crate::error::SimError;
use crate::scene::SceneKind;
use crate::texture::TextureFamily;

/// Canon's 1/3-stop f-number scale from f/3.5 to f/22 (17 values).
pub const CANON_THIRD_STOPS: [f64; 17] = [
    3.5, 4.0, 4.5, 5.0, 5.6, 6.3, 7.1, 8.0, 9.0, 10.0, 11.0, 13.0, 14.0, 16.0, 18.0, 20.0, 22.0,
];

/// `count` f-numbers picked from [`CANON_THIRD_STOPS`] at indices
/// `round(linspace(0, 16, count))`; 10 gives 3.5 4.5 5.6 6.3 8 10 13 14 18 22.
pub fn canon_f_numbers(count: usize) -> Vec<f64> {
    let last = (CANON_THIRD_STOPS.len() - 1) as f64;
    match count {
        0 => Vec::new(),
        1 => vec![CANON_THIRD_STOPS[0]],
        _ => (0..count)
            .map(|i| {
                let t = last * i as f64 / (count - 1) as f64;
                CANON_THIRD_STOPS[t.round() as usize]
            })
            .collect(),
    }
}

/// Lens and body: what maps scene distances to pixels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CameraConfig {
    /// Lens focal length, mm (default 18).
    pub focal_length_mm: f64,
    /// Sensor width, mm (default 22.3, Canon 600D / APS-C).
    pub sensor_width_mm: f64,
    /// Circle of confusion used for the hyperfocal distance, mm (default 0.019).
    pub coc_mm: f64,
    /// Output frame width, px (default 720).
    pub width: usize,
    /// Output frame height, px (default 480).
    pub height: usize,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            focal_length_mm: 18.0,
            sensor_width_mm: 22.3,
            coc_mm: optics::COC_APS_C_M * 1e3,
            width: 720,
            height: 480,
        }
    }
}

impl CameraConfig {
    pub fn focal_length_m(&self) -> f64 {
        self.focal_length_mm * 1e-3
    }
    pub fn sensor_width_m(&self) -> f64 {
        self.sensor_width_mm * 1e-3
    }
    /// Pixel pitch on the sensor, metres.
    pub fn pixel_pitch_m(&self) -> f64 {
        self.sensor_width_m() / self.width as f64
    }
}

/// The dual bracketing: focus steps × f-numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BracketConfig {
    /// Number of focus steps (default 34).
    pub n_focus: usize,
    /// Nearest focus distance, metres (default 0.25).
    pub near_focus_m: f64,
    /// Farthest focus distance, metres; `None` (default) = hyperfocal distance at the
    /// widest f-number.
    pub far_focus_m: Option<f64>,
    /// f-numbers, widest first (default [`canon_f_numbers`]`(10)`).
    pub f_numbers: Vec<f64>,
}

impl Default for BracketConfig {
    fn default() -> Self {
        BracketConfig {
            n_focus: 34,
            near_focus_m: 0.25,
            far_focus_m: None,
            f_numbers: canon_f_numbers(10),
        }
    }
}

/// What makes frames look like a real camera's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EffectsConfig {
    /// Focus breathing: frame k is magnified by 1 + factor·(v_k/v_0 − 1) about the centre
    /// (default 1.0 = thin-lens breathing; 0 disables).
    pub breathing_factor: f64,
    /// Standard deviation of the per-frame exposure gain 1 + N(0, σ) (Av mode; default 0.02).
    pub exposure_jitter: f64,
    /// Gaussian read noise σ in [0, 1] units (default 0.005).
    pub read_noise: f64,
    /// Shot noise: σ = shot_noise · sqrt(value) (default 0.01).
    pub shot_noise: f64,
    /// JPEG quality 1..=100 (default 95).
    pub jpeg_quality: u8,
    /// Write PNG frames instead of JPEG (default false).
    pub lossless: bool,
    /// Camera-like noise (default false): the noise is drawn per photosite of an RGGB Bayer
    /// mosaic with σ(v)² = read_noise² + shot_noise²·v, and the mosaic (signal + noise) is
    /// demosaiced bilinearly, so the noise is spatially correlated and the colour channels
    /// are interpolated as in a camera. Demosaicing scales the noise variance by
    /// [`DEMOSAIC_NOISE_VARIANCE`] on average. Off: independent noise per pixel and channel.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub demosaic_noise: bool,
}

/// Mean noise variance after bilinear RGGB demosaicing over that of one photosite
/// (independent noise, flat signal): R and B keep 9/16 of it on average over a 2×2 cell
/// (own site 1, the two G sites 1/2 each, the B or R site 1/4), G keeps 10/16 (own sites 1,
/// the R and B sites 1/4), so over the three channels 7/12.
pub const DEMOSAIC_NOISE_VARIANCE: f64 = 7.0 / 12.0;

/// Share of the noise variance at mid-grey that [`EffectsConfig::camera`] gives to read
/// noise; the rest is shot noise.
pub const CAMERA_READ_NOISE_SHARE: f64 = 0.3;

impl Default for EffectsConfig {
    fn default() -> Self {
        EffectsConfig {
            breathing_factor: 1.0,
            exposure_jitter: 0.02,
            read_noise: 0.005,
            shot_noise: 0.01,
            jpeg_quality: 95,
            lossless: false,
            demosaic_noise: false,
        }
    }
}

impl EffectsConfig {
    /// No breathing, no jitter, no noise, lossless: frames are the optics alone.
    pub fn ideal() -> Self {
        EffectsConfig {
            breathing_factor: 0.0,
            exposure_jitter: 0.0,
            read_noise: 0.0,
            shot_noise: 0.0,
            jpeg_quality: 100,
            lossless: true,
            demosaic_noise: false,
        }
    }

    /// An ISO-like camera preset: demosaiced Bayer noise ([`EffectsConfig::demosaic_noise`])
    /// whose standard deviation at mid-grey (v = 0.5), after demosaicing and averaged over
    /// the pixels and channels of a flat grey, is `sigma_mid_255 / 255` (before 8-bit
    /// quantisation); [`CAMERA_READ_NOISE_SHARE`] of that variance is read noise, the rest
    /// shot noise. Exposure jitter 0.03, thin-lens breathing, and JPEG frames of
    /// `jpeg_quality` (clamped to 1..=100) or lossless PNG frames when `None`.
    /// `sigma_mid_255 = 0` gives no noise (the frames are still demosaiced).
    pub fn camera(sigma_mid_255: f64, jpeg_quality: Option<u8>) -> EffectsConfig {
        let post = if sigma_mid_255.is_finite() {
            sigma_mid_255.max(0.0) / 255.0
        } else {
            0.0
        };
        // Per-photosite variance at v = 0.5 that demosaics to post².
        let pre2 = post * post / DEMOSAIC_NOISE_VARIANCE;
        let read2 = CAMERA_READ_NOISE_SHARE * pre2;
        let shot2 = (1.0 - CAMERA_READ_NOISE_SHARE) * pre2 / 0.5;
        EffectsConfig {
            breathing_factor: 1.0,
            exposure_jitter: 0.03,
            read_noise: read2.sqrt(),
            shot_noise: shot2.sqrt(),
            jpeg_quality: jpeg_quality.map_or(95, |q| q.clamp(1, 100)),
            lossless: jpeg_quality.is_none(),
            demosaic_noise: true,
        }
    }
}

/// Everything the simulator needs; `seed` makes textures, jitter and noise deterministic.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimConfig {
    /// Scene (default [`SceneKind::Desk`]).
    pub scene: SceneKind,
    /// The surfaces' textures (default [`TextureFamily::Procedural`]).
    #[serde(skip_serializing_if = "TextureFamily::is_procedural")]
    pub textures: TextureFamily,
    pub camera: CameraConfig,
    pub bracket: BracketConfig,
    pub effects: EffectsConfig,
    /// Seed of every random choice (default 1).
    pub seed: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            scene: SceneKind::Desk,
            textures: TextureFamily::Procedural,
            camera: CameraConfig::default(),
            bracket: BracketConfig::default(),
            effects: EffectsConfig::default(),
            seed: 1,
        }
    }
}

/// Exposure time of the widest aperture (f/3.5) in Av mode, seconds.
pub const BASE_EXPOSURE_S: f64 = 1.0 / 80.0;
/// f-number that gets [`BASE_EXPOSURE_S`].
pub const BASE_F_NUMBER: f64 = 3.5;

impl SimConfig {
    /// Checks sizes and optics; the message says which field is wrong.
    pub fn validate(&self) -> Result<(), SimError> {
        let c = &self.camera;
        let b = &self.bracket;
        let bad = |m: String| Err(SimError::Config(m));
        if c.width < 2 || c.height < 2 || c.width > 16384 || c.height > 16384 {
            return bad(format!("frame size {}x{} out of range", c.width, c.height));
        }
        if !(c.focal_length_mm > 0.0 && c.sensor_width_mm > 0.0 && c.coc_mm > 0.0) {
            return bad("focal length, sensor width and CoC must be positive".into());
        }
        if b.n_focus == 0 || b.n_focus > 1000 {
            return bad(format!("n_focus = {} out of range 1..=1000", b.n_focus));
        }
        if b.f_numbers.is_empty() || b.f_numbers.iter().any(|&n| !(n > 0.0 && n.is_finite())) {
            return bad("f_numbers must be a non-empty list of positive numbers".into());
        }
        if !(b.near_focus_m > c.focal_length_m() && b.near_focus_m.is_finite()) {
            return bad(format!(
                "near_focus_m = {} must exceed the focal length",
                b.near_focus_m
            ));
        }
        let far = self.far_focus_m();
        if !(far >= b.near_focus_m && far.is_finite()) {
            return bad(format!(
                "far focus {far} m must be finite and not nearer than near_focus_m"
            ));
        }
        if !(1..=100).contains(&self.effects.jpeg_quality) {
            return bad("jpeg_quality must be 1..=100".into());
        }
        let e = &self.effects;
        if [
            e.exposure_jitter,
            e.read_noise,
            e.shot_noise,
            e.breathing_factor,
        ]
        .iter()
        .any(|v| !v.is_finite() || *v < 0.0)
        {
            return bad("effect levels must be finite and non-negative".into());
        }
        Ok(())
    }

    /// Widest aperture (smallest f-number) of the bracket.
    pub fn widest_f_number(&self) -> f64 {
        self.bracket
            .f_numbers
            .iter()
            .cloned()
            .fold(f64::INFINITY, f64::min)
    }

    /// Far focus: the explicit one or the hyperfocal distance at the widest f-number.
    pub fn far_focus_m(&self) -> f64 {
        self.bracket.far_focus_m.unwrap_or_else(|| {
            optics::hyperfocal_m(
                self.camera.focal_length_m(),
                self.widest_f_number(),
                self.camera.coc_mm * 1e-3,
            )
        })
    }

    /// Focus distance of each step, near → far, evenly spaced in dioptres.
    pub fn focus_distances_m(&self) -> Vec<f64> {
        optics::focus_distances_m(
            self.bracket.near_focus_m,
            self.far_focus_m(),
            self.bracket.n_focus,
        )
    }

    /// Breathing magnification of each focus step relative to step 0:
    /// m_k = 1 + factor·(v_k/v_0 − 1), v = thin-lens image distance.
    pub fn magnifications(&self) -> Vec<f64> {
        let f = self.camera.focal_length_m();
        let s = self.focus_distances_m();
        let v0 = optics::image_distance_m(f, s[0]);
        s.iter()
            .map(|&sk| {
                1.0 + self.effects.breathing_factor * (optics::image_distance_m(f, sk) / v0 - 1.0)
            })
            .collect()
    }

    /// Av-mode exposure time of each aperture: t ∝ N², 1/80 s at f/3.5.
    pub fn exposure_times_s(&self) -> Vec<f64> {
        self.bracket
            .f_numbers
            .iter()
            .map(|&n| BASE_EXPOSURE_S * (n / BASE_F_NUMBER).powi(2))
            .collect()
    }

    /// A small, fast configuration: `width`×`height` over the full 600D field of view
    /// (a downscaled photo, so blur in pixels shrinks with the width), `n_focus` steps and
    /// [`canon_f_numbers`]`(n_apertures)`.
    pub fn small(width: usize, height: usize, n_focus: usize, n_apertures: usize) -> Self {
        SimConfig {
            camera: CameraConfig {
                width,
                height,
                ..CameraConfig::default()
            },
            bracket: BracketConfig {
                n_focus,
                f_numbers: canon_f_numbers(n_apertures),
                ..BracketConfig::default()
            },
            ..SimConfig::default()
        }
    }
}

impl SimConfig {
    /// Like [`SimConfig::small`] but a centre crop of the 600D sensor at its 720-px pitch
    /// (31 µm): blur in pixels is as large as in the full-size stack, the field of view is
    /// `width / 720` of it. For tests that need realistic defocus on few pixels.
    pub fn cropped(width: usize, height: usize, n_focus: usize, n_apertures: usize) -> Self {
        let mut c = SimConfig::small(width, height, n_focus, n_apertures);
        c.camera.sensor_width_mm = 22.3 * width as f64 / 720.0;
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_f_numbers_follow_the_third_stop_picks() {
        assert_eq!(
            canon_f_numbers(10),
            vec![3.5, 4.5, 5.6, 6.3, 8.0, 10.0, 13.0, 14.0, 18.0, 22.0]
        );
        assert_eq!(canon_f_numbers(2), vec![3.5, 22.0]);
    }

    #[test]
    fn default_bracket_spans_near_to_hyperfocal() {
        let c = SimConfig::default();
        c.validate().unwrap();
        let s = c.focus_distances_m();
        assert_eq!(s.len(), 34);
        assert!((s[0] - 0.25).abs() < 1e-12);
        let h = optics::hyperfocal_m(0.018, 3.5, optics::COC_APS_C_M);
        assert!((s[33] - h).abs() < 1e-9);
        let t = c.exposure_times_s();
        assert!((t[0] - 1.0 / 80.0).abs() < 1e-15);
        assert!((t[9] / t[0] - (22.0f64 / 3.5).powi(2)).abs() < 1e-9);
    }

    #[test]
    fn config_round_trips_through_json_and_fills_defaults() {
        let c = SimConfig::default();
        let text = serde_json::to_string(&c).unwrap();
        let back: SimConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, c);
        let partial: SimConfig = serde_json::from_str(r#"{"seed": 7, "scene": "plane"}"#).unwrap();
        assert_eq!(partial.seed, 7);
        assert_eq!(partial.scene, SceneKind::Plane);
        assert_eq!(partial.bracket.n_focus, 34);
    }

    #[test]
    fn invalid_configs_are_refused() {
        let mut c = SimConfig::default();
        c.bracket.f_numbers.clear();
        assert!(c.validate().is_err());
        let mut c = SimConfig::default();
        c.camera.width = 0;
        assert!(c.validate().is_err());
    }
}
