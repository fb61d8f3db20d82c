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

#[test]
fn lightfield_takes_the_camera_model() {
    let Some(data) = shared_data() else {
        eprintln!("skipped: ../shared/data is absent");
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let lf = data.join("hci-antinous-lightfield");
    let make = |name: &str, extra: &[&str]| {
        let dir = tmp.path().join(name);
        let mut args = vec!["lightfield", s(&lf), "--out", s(&dir), "--slices", "6"];
        args.extend_from_slice(extra);
        run_ok(&args);
        dir
    };
    let camera = ["--noise", "1.5", "--jitter", "0.03", "--jpeg", "92"];
    let clean = make("clean", &[]);
    let cam = make("cam", &camera);
    let again = make("again", &camera);
    let other = make("other", &[&camera[..], &["--seed", "2"]].concat());
    let manifest =
        |dir: &std::path::Path| std::fs::read_to_string(dir.join("bracket.json")).unwrap();
    // JPEG frames named in the manifest, the clean stack's PNGs gone from it.
    assert!(manifest(&clean).contains("f00_a00.png"));
    assert!(manifest(&cam).contains("f00_a00.jpg") && !manifest(&cam).contains("f00_a00.png"));
    assert!(!cam.join("f00_a00.png").exists());
    // Deterministic in the seed, and the seed matters.
    let bytes = |dir: &std::path::Path| std::fs::read(dir.join("f03_a01.jpg")).unwrap();
    assert_eq!(bytes(&cam), bytes(&again));
    assert_ne!(bytes(&cam), bytes(&other));
    // Noisier than the clean frame: the same frame's luma differs from it by about the
    // asked σ (1.5/255 at mid-grey, less in this frame's darker parts) and JPEG's error
    // (0.95/255 when written), not by nothing.
    let luma = |path: &std::path::Path| -> Vec<f64> {
        let mut frame =
            dualbracket_io::decode_frame(path, dualbracket_core::LoadRequest::new(false))
                .unwrap()
                .frame;
        let plane = frame.luma.make_plane();
        plane.data.iter().map(|&x| x as f64 * 255.0).collect()
    };
    let (a, b) = (
        luma(&clean.join("f03_a01.png")),
        luma(&cam.join("f03_a01.jpg")),
    );
    let rms = (a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
    eprintln!("camera-like light field: RMS difference to the clean frame {rms:.2}/255");
    assert!(rms > 0.5 && rms < 6.0, "RMS difference {rms}");
    // Bad values are refused.
    let bad = tmp.path().join("bad");
    let out = run(&["lightfield", s(&lf), "--out", s(&bad), "--noise", "-1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--noise"));
}
