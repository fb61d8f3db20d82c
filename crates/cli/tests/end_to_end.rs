//! simulate → depth → eval through the built binary, on a reduced desk scene: the thesis
//! method must meet a stated error bound, every output must exist with the right size and
//! no map may hold a NaN.

mod common;

use common::*;

#[test]
fn simulate_depth_eval_on_the_desk_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let stack = tmp.path().join("stack");
    let out = tmp.path().join("out");
    // A quarter-size 600D frame, 17 focus steps × 5 f-numbers, with breathing, jitter, noise, JPEG.
    simulate_small("desk", &stack, (360, 240), (17, 5));
    run_ok(&["depth", s(&stack), "--out", s(&out), "--method", "thesis"]);
    for name in [
        "focus_index.tiff",
        "depth_m.tiff",
        "depth_mm.png",
        "confidence.tiff",
        "unreliable.png",
        "initial_index.tiff",
        "inpainted_index.tiff",
        "all_in_focus.png",
        "report.html",
        "contact_sheet.png",
        "source_frame.png",
        "out_of_range.png",
        "point_cloud.ply",
        "mesh.glb",
    ] {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    for name in [
        "focus_index.tiff",
        "confidence.tiff",
        "initial_index.tiff",
        "inpainted_index.tiff",
    ] {
        let (w, h, v) = read_f32_tiff(&out.join(name));
        assert_eq!((w, h), (360, 240), "{name}");
        assert!(
            v.iter().all(|x| x.is_finite()),
            "{name} has a non-finite value"
        );
    }
    // Metres are NaN exactly where the range mask marks the pixel, and finite elsewhere.
    let (_, _, depth) = read_f32_tiff(&out.join("depth_m.tiff"));
    let range = read_png8(&out.join("out_of_range.png"));
    assert_eq!(range.len(), depth.len());
    for (i, (&z, &r)) in depth.iter().zip(&range).enumerate() {
        assert_eq!(z.is_nan(), r != 0, "pixel {i}: {z} m, range {r}");
        assert!(z.is_nan() || (z.is_finite() && z > 0.0), "pixel {i}: {z} m");
    }
    let json = run_ok(&["eval", s(&stack), s(&out)]).stdout;
    let e: serde_json::Value = serde_json::from_slice(&json).unwrap();
    let mae = e["mae_steps"].as_f64().unwrap();
    let within = e["within_1_step"].as_f64().unwrap();
    let absrel = e["absrel"].as_f64().unwrap();
    let psnr = e["all_in_focus_psnr_db"].as_f64().unwrap();
    eprintln!("thesis on desk 360x240 17x5: mae {mae:.3} steps, within 1 step {within:.3}, absrel {absrel:.3}, AIF PSNR {psnr:.2} dB");
    // Stated bound for the thesis baseline (measured 2.2 steps and 14.8 dB: it has no
    // alignment, so focus breathing blurs its maps and its all-in-focus image).
    assert!(mae < THESIS_MAE_BOUND, "mae {mae}");
    assert!(psnr > 13.0, "all-in-focus PSNR {psnr}");
    // The stages are all reported.
    assert_eq!(e["stages"].as_array().unwrap().len(), 3);

    // The default (dual) method on the same stack: a stated bound, and far better than the thesis.
    let out2 = tmp.path().join("out_dual");
    run_ok(&["depth", s(&stack), "--out", s(&out2)]);
    let d: serde_json::Value =
        serde_json::from_slice(&run_ok(&["eval", s(&stack), s(&out2)]).stdout).unwrap();
    let dual_mae = d["mae_steps"].as_f64().unwrap();
    let dual_within = d["within_1_step"].as_f64().unwrap();
    let dual_psnr = d["all_in_focus_psnr_db"].as_f64().unwrap();
    eprintln!("dual on desk 360x240 17x5: mae {dual_mae:.3} steps, within 1 step {dual_within:.3}, AIF PSNR {dual_psnr:.2} dB");
    assert!(dual_mae < DUAL_MAE_BOUND, "dual mae {dual_mae}");
    assert!(dual_within > 0.9, "dual within one step {dual_within}");
    assert!(
        dual_mae * 5.0 < mae,
        "dual {dual_mae} is not 5x better than thesis {mae}"
    );
    assert!(
        dual_psnr > psnr + 5.0,
        "dual all-in-focus {dual_psnr} dB vs thesis {psnr} dB"
    );
}

const DUAL_MAE_BOUND: f64 = 0.5;

const THESIS_MAE_BOUND: f64 = 3.5;

#[test]
fn existing_results_are_not_clobbered_without_force() {
    let tmp = tempfile::tempdir().unwrap();
    let stack = tmp.path().join("stack");
    let out = tmp.path().join("out");
    simulate_small("plane", &stack, (96, 64), (6, 2));
    run_ok(&["depth", s(&stack), "--out", s(&out)]);
    let again = run(&["depth", s(&stack), "--out", s(&out)]);
    assert!(!again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("--force") && err.contains(s(&out)), "{err}");
    // Replacing: the earlier run's outputs go (the thesis method's map is another), what
    // else the folder holds stays, and no hidden folder is left behind.
    let notes = out.join("notes.txt");
    std::fs::write(&notes, "mine").unwrap();
    let before = std::fs::read(out.join("focus_index.tiff")).unwrap();
    run_ok(&[
        "depth",
        s(&stack),
        "--out",
        s(&out),
        "--force",
        "--method",
        "thesis",
    ]);
    assert_ne!(std::fs::read(out.join("focus_index.tiff")).unwrap(), before);
    assert_eq!(std::fs::read_to_string(&notes).unwrap(), "mine");
    let hidden: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(hidden.is_empty(), "{hidden:?}");
    for name in ["report.html", "all_in_focus.png", "confidence.tiff"] {
        assert!(out.join(name).is_file(), "{name}");
    }
    // Simulating over an existing stack is refused too.
    assert!(!run(&["simulate", "plane", "--out", s(&stack)])
        .status
        .success());
}

#[test]
fn bad_input_names_the_folder_and_fails() {
    let tmp = tempfile::tempdir().unwrap();
    let out = run(&[
        "depth",
        s(&tmp.path().join("nope")),
        "--out",
        s(&tmp.path().join("o")),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope"));
    let out = run(&[
        "depth",
        s(tmp.path()),
        "--out",
        s(&tmp.path().join("o")),
        "--method",
        "magic",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("magic"));
}
