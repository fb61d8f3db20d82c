//! The stack manifest `bracket.json` (docs/design.md#manifest). Readers ignore fields they do not
//! know; writers emit only what is known (`None` fields are skipped).

use serde::{Deserialize, Serialize};

/// The whole manifest.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focal_length_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor_width_mm: Option<f64>,
    pub frames: Vec<FrameEntry>,
    /// Written by the simulator and the light-field tool: where the ground truth lies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<GroundTruth>,
}

/// One frame of the bracketing.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct FrameEntry {
    /// Path relative to the stack folder.
    pub file: String,
    /// 0 = nearest focus step.
    pub focus_index: usize,
    /// 0 = widest aperture.
    pub aperture_index: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus_distance_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub f_number: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focal_length_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure_time_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iso: Option<f64>,
}

/// Ground truth of a synthetic stack (simulator or light field); all paths relative to the
/// stack folder, all maps at frame resolution.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct GroundTruth {
    /// 32-bit float TIFF, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_m: Option<String>,
    /// 32-bit float TIFF, continuous focus-step index (0 = nearest step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus_index: Option<String>,
    /// 8-bit RGB PNG, the sharp (pinhole) render.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sharp: Option<String>,
    /// 8-bit PNG mask, non-zero where the scene has low texture.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub low_texture: Option<String>,
    /// 32-bit float TIFF, light-field disparity (px between adjacent views).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disparity: Option<String>,
    /// Disparity at which each focus slice is in focus (light-field stacks), one per focus index.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slice_disparity: Option<Vec<f64>>,
    /// Focus-breathing magnification of each focus step relative to step 0 (simulator).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub magnification: Option<Vec<f64>>,
}

impl Manifest {
    pub fn from_json(text: &str) -> Result<Manifest, serde_json::Error> {
        serde_json::from_str(text)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("manifest serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_fields_are_ignored_and_optionals_default() {
        let m = Manifest::from_json(
            r#"{"camera":"600D","frames":[{"file":"a.jpg","focus_index":2,"aperture_index":1,"lens":"x"}]}"#,
        )
        .unwrap();
        assert_eq!(m.frames.len(), 1);
        assert_eq!(m.frames[0].focus_index, 2);
        assert_eq!(m.frames[0].f_number, None);
        assert_eq!(m.focal_length_mm, None);
    }

    #[test]
    fn round_trips() {
        let m = Manifest {
            focal_length_mm: Some(18.0),
            sensor_width_mm: Some(22.3),
            frames: vec![FrameEntry {
                file: "f00_a00.jpg".into(),
                focus_distance_m: Some(0.25),
                f_number: Some(3.5),
                ..Default::default()
            }],
            ground_truth: None,
        };
        assert_eq!(Manifest::from_json(&m.to_json()).unwrap(), m);
    }
}
