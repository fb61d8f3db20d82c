//! The robustness suite's CI subset (`eval --suite small`): simulated camera-like stacks
//! (photographic or photo-like textures, demosaiced sensor noise, JPEG, breathing; 10, 3 and
//! 1 apertures) and the noisy light field when ../shared/data has it. The default method
//! must beat the thesis method on every cell, by a margin, and stay within bounds that the
//! method before the robustness work failed (its noisy light-field cell: disparity MSE 1.45
//! px², below the thesis's 0.73).

use std::process::Command;

#[test]
fn the_default_beats_the_thesis_on_every_cell_of_the_small_suite() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("suite.json");
    let out = Command::new(env!("CARGO_BIN_EXE_dualbracket"))
        .args(["-q", "eval", "--suite", "small", "--work"])
        .arg(tmp.path().join("work"))
        .arg("--suite-json")
        .arg(&json)
        // From the workspace root, where ../shared/data (textures, light field) is found.
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert!(rows.len() >= 5, "{} cells", rows.len());
    for r in rows {
        let cell = r["cell"].as_str().unwrap();
        let (dual, thesis) = (&r["dual"], &r["thesis"]);
        let err = |s: &serde_json::Value| {
            s["disparity_mse"]
                .as_f64()
                .unwrap_or_else(|| s["mae_steps"].as_f64().unwrap())
        };
        let (d, t) = (err(dual), err(thesis));
        assert!(d.is_finite() && t.is_finite(), "{cell}");
        assert!(
            d * 1.5 < t,
            "{cell}: default {d:.3} against the thesis's {t:.3}"
        );
        let bound = if dual["disparity_mse"].is_number() {
            0.3
        } else {
            1.6
        };
        assert!(d < bound, "{cell}: {d:.3} over {bound}");
        let recall = dual["confidence"]["mask_recall"].as_f64();
        assert!(
            recall.is_none_or(|r| r >= 0.4),
            "{cell}: mask recall {recall:?}"
        );
    }
    // The table and the summary line are printed.
    assert!(stdout.contains("| cell |") && stdout.contains("median gain over the thesis"));
}
