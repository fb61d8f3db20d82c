//! `dualbracket depth` runs without error on every stack in ../shared/data that has frames,
//! and on a light-field stack made from the HCI light field; every output is finite.

mod common;

use common::*;

fn depth_ok(stack: &std::path::Path, out: &std::path::Path) {
    run_ok(&["depth", s(stack), "--out", s(out)]);
    for name in [
        "focus_index.tiff",
        "initial_index.tiff",
        "inpainted_index.tiff",
        "confidence.tiff",
    ] {
        let (_, _, v) = read_f32_tiff(&out.join(name));
        assert!(
            v.iter().all(|x| x.is_finite()),
            "{}: {name} has a non-finite value",
            stack.display()
        );
    }
    assert!(out.join("all_in_focus.png").is_file() && out.join("contact_sheet.png").is_file());
}

#[test]
fn depth_runs_on_every_real_stack() {
    let Some(data) = shared_data() else {
        eprintln!("skipped: ../shared/data is absent");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    for name in [
        "focus-stack-pcb",
        "phone-balls-unaligned",
        "pixel5-metric",
        "vdff-sim256",
    ] {
        let out = tmp.path().join(name);
        depth_ok(&data.join(name), &out);
        eprintln!("{name}: ok");
    }
    // The Pixel's file names carry focus distances: metric outputs appear.
    assert!(tmp.path().join("pixel5-metric/depth_m.tiff").is_file());
    assert!(tmp.path().join("pixel5-metric/depth_mm.png").is_file());
}

#[test]
fn depth_runs_on_a_light_field_stack_and_eval_scores_disparity() {
    let Some(data) = shared_data() else {
        eprintln!("skipped: ../shared/data is absent");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let stack = tmp.path().join("lf");
    let out = tmp.path().join("out");
    run_ok(&[
        "lightfield",
        s(&data.join("hci-antinous-lightfield")),
        "--out",
        s(&stack),
    ]);
    depth_ok(&stack, &out);
    let thesis_out = tmp.path().join("thesis");
    run_ok(&[
        "depth",
        s(&stack),
        "--out",
        s(&thesis_out),
        "--method",
        "thesis",
        "--no-sheet",
    ]);
    let disparity = |out: &std::path::Path| {
        let e: serde_json::Value =
            serde_json::from_slice(&run_ok(&["eval", s(&stack), s(out)]).stdout).unwrap();
        let fin = e["stages"][2]["disparity"].clone();
        (
            fin["mse"].as_f64().unwrap(),
            fin["bumpiness"].as_f64().unwrap(),
        )
    };
    let (mse, bump) = disparity(&out);
    let (thesis_mse, thesis_bump) = disparity(&thesis_out);
    eprintln!(
        "light field 10 × 4: dual MSE {mse:.3} px², bumpiness {bump:.3}; \
         thesis MSE {thesis_mse:.3} px², bumpiness {thesis_bump:.3}"
    );
    // Issue 3's goals: MSE ≤ 0.15 px² (measured 0.083), bumpiness no worse than the
    // thesis method's (measured 0.76 against 2.06).
    assert!(mse <= 0.15, "dual disparity MSE {mse}");
    assert!(
        bump <= thesis_bump,
        "bumpiness {bump} against the thesis's {thesis_bump}"
    );
    // The thesis baseline (measured 0.53 px²; far below a random map's).
    assert!(thesis_mse < 1.0, "thesis disparity MSE {thesis_mse}");
}
