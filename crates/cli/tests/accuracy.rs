//! Issue 3's accuracy goals on simulated stacks rendered here, through the built binary:
//! the full-size desk (720 × 480, 34 × 10, focus breathing, a low-texture box), a slanted
//! textured plane and the steps scene (17 × 5 each). Each stack is run with both methods.

mod common;

use common::*;
use std::path::Path;

struct Scores {
    mae: f64,
    within: f64,
    low_texture: Option<f64>,
}

fn depth_and_eval(stack: &Path, out: &Path, method: &str, extra: &[&str]) -> Scores {
    let mut args = vec![
        "depth",
        s(stack),
        "--out",
        s(out),
        "--method",
        method,
        "--no-sheet",
    ];
    args.extend_from_slice(extra);
    run_ok(&args);
    let e: serde_json::Value =
        serde_json::from_slice(&run_ok(&["eval", s(stack), s(out)]).stdout).unwrap();
    Scores {
        mae: e["mae_steps"].as_f64().unwrap(),
        within: e["within_1_step"].as_f64().unwrap(),
        low_texture: e["mae_steps_low_texture"].as_f64(),
    }
}

/// Renders `scene` and scores both methods on it (and the dual method without the
/// textureless-edge pass, when `without_edges`).
fn both(scene: &str, extra: &[&str]) -> (Scores, Scores) {
    let (dual, thesis, _) = scored(scene, extra, false);
    (dual, thesis)
}

fn scored(scene: &str, extra: &[&str], without_edges: bool) -> (Scores, Scores, Option<Scores>) {
    let tmp = tempfile::tempdir().unwrap();
    let stack = tmp.path().join("stack");
    let mut args = vec!["simulate", scene, "--out", s(&stack)];
    args.extend_from_slice(extra);
    run_ok(&args);
    let dual = depth_and_eval(&stack, &tmp.path().join("dual"), "dual", &[]);
    let thesis = depth_and_eval(&stack, &tmp.path().join("thesis"), "thesis", &[]);
    let no_edges = without_edges.then(|| {
        depth_and_eval(
            &stack,
            &tmp.path().join("no_edges"),
            "dual",
            &["--no-textureless-edges"],
        )
    });
    eprintln!(
        "{scene} {extra:?}: dual mae {:.3} steps, within 1 step {:.3}, low texture {:?}; \
         thesis mae {:.3}, within 1 step {:.3}",
        dual.mae, dual.within, dual.low_texture, thesis.mae, thesis.within
    );
    (dual, thesis, no_edges)
}

#[test]
fn desk_full_size_meets_the_goals() {
    let (dual, thesis, no_edges) = scored("desk", &[], true);
    // Goals: ≤ 0.6 steps, ≥ 80 % within one step, ≥ 5× lower error than the thesis method
    // (measured 0.149, 99.4 %, 3.12 / 0.149 = 20.9×).
    assert!(dual.mae <= 0.6, "mae {}", dual.mae);
    assert!(dual.within >= 0.8, "within one step {}", dual.within);
    assert!(
        dual.mae * 5.0 <= thesis.mae,
        "dual {} against thesis {}",
        dual.mae,
        thesis.mae
    );
    // Low texture ≤ 1.2 steps (measured 1.03; 1.27 / 1.10 / 0.97 on seeds 2–4; 0.84 with
    // the narrower window of 1/160, docs/robustness.md change 11): the plain box takes its
    // depth from its own outline. Without that pass it takes its neighbours'.
    let low = dual.low_texture.expect("the desk has a low-texture mask");
    assert!(low <= 1.2, "low-texture mae {low}");
    let without = no_edges.unwrap().low_texture.unwrap();
    assert!(
        without >= 2.0 * low,
        "without the pass {without}, with it {low}"
    );
}

#[test]
fn slanted_plane_beats_the_focus_stacking_peer() {
    let (dual, thesis) = both("plane", &["--focus-steps", "17", "--apertures", "5"]);
    // The peer (ECC alignment, Gaussian fit, widest aperture) reaches 0.15 steps here;
    // measured 0.071.
    assert!(dual.mae < 0.15, "mae {}", dual.mae);
    assert!(dual.within > 0.99, "within one step {}", dual.within);
    assert!(dual.mae * 5.0 <= thesis.mae);
}

#[test]
fn steps_scene_keeps_its_depth_edges() {
    let (dual, thesis) = both("steps", &["--focus-steps", "17", "--apertures", "5"]);
    // Five fronto-parallel bands, four depth edges; measured 0.092 steps, 99.7 %.
    assert!(dual.mae < 0.2, "mae {}", dual.mae);
    assert!(dual.within > 0.98, "within one step {}", dual.within);
    assert!(dual.mae * 5.0 <= thesis.mae);
}

#[test]
fn desk_as_a_plain_focus_stack_flags_its_textureless_box() {
    // One aperture: no aperture spread, so a flat noisy curve can look like a peak; the
    // pixels without texture in the all-in-focus image are unreliable (measured: low texture
    // 2.15 steps, mae 0.184; 5.89 and 0.244 before), and the box then takes its depth from
    // its outline.
    let (dual, thesis) = both("desk", &["--apertures", "1"]);
    assert!(dual.mae <= 0.3, "mae {}", dual.mae);
    assert!(dual.within >= 0.95, "within one step {}", dual.within);
    let low = dual.low_texture.expect("the desk has a low-texture mask");
    assert!(low <= 3.0, "low-texture mae {low}");
    assert!(dual.mae * 5.0 <= thesis.mae);
}
