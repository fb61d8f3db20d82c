//! `dualbracket realism` on two small simulated stacks (noise-free and noisy) and one real
//! stack from ../shared/data: every statistic is finite and in its range, the noisy stack
//! reads more noise than the noise-free one, and the summary compares real with simulated.

mod common;

use common::*;

fn simulate(stack: &std::path::Path, noise: &str) {
    run_ok(&[
        "simulate",
        "desk",
        "--out",
        s(stack),
        "--width",
        "240",
        "--height",
        "160",
        "--focus-steps",
        "5",
        "--apertures",
        "1",
        "--noise",
        noise,
        "--jpeg",
        "95",
        // Smooth textures: the flattest blocks then hold noise rather than texture.
        "--textures",
        "photolike",
    ]);
}

#[test]
fn realism_statistics_are_sane_and_see_the_noise() {
    let tmp = tempfile::tempdir().unwrap();
    let clean = tmp.path().join("clean");
    let noisy = tmp.path().join("noisy");
    simulate(&clean, "0");
    simulate(&noisy, "6");
    let mut args = vec![s(&clean).to_string(), s(&noisy).to_string()];
    let real = shared_data().map(|d| d.join("phone-balls-unaligned"));
    match &real {
        Some(r) if r.is_dir() => args.push(s(r).to_string()),
        _ => {
            eprintln!("note: ../shared/data/phone-balls-unaligned is absent; simulated stacks only")
        }
    }
    let json = tmp.path().join("realism.json");
    let mut call: Vec<&str> = vec!["realism"];
    call.extend(args.iter().map(|a| a.as_str()));
    call.extend(["--json", s(&json)]);
    let out = run_ok(&call);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("brackets:"), "{text}");

    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), args.len());
    for r in rows {
        let name = r["name"].as_str().unwrap();
        let num = |k: &str| {
            let x = r[k]
                .as_f64()
                .unwrap_or_else(|| panic!("{name}: {k} is {}", r[k]));
            assert!(x.is_finite(), "{name}: {k} = {x}");
            x
        };
        assert!(num("noise_sigma") >= 0.0 && num("noise_sigma_native") >= 0.0);
        let share = num("high_freq_share");
        assert!((0.0..=1.0).contains(&share), "{name}: share {share}");
        let (p10, p50, p90) = (
            num("peak_to_floor_p10"),
            num("peak_to_floor_median"),
            num("peak_to_floor_p90"),
        );
        assert!(
            1.0 <= p10 && p10 <= p50 && p50 <= p90,
            "{name}: {p10} {p50} {p90}"
        );
        assert!(r["curve_pixels"].as_u64().unwrap() > 0, "{name}");
        assert!(num("width_reduced") <= 720.0 + 360.0, "{name}");
    }
    let row = |i: usize| &rows[i];
    assert_eq!(row(0)["kind"], "sim");
    assert_eq!(row(1)["kind"], "sim");
    let (s0, s1) = (
        row(0)["noise_sigma"].as_f64().unwrap(),
        row(1)["noise_sigma"].as_f64().unwrap(),
    );
    assert!(
        s1 > 1.5 * s0,
        "noisy σ {s1} not clearly above noise-free σ {s0}"
    );
    if rows.len() == 3 {
        assert_eq!(row(2)["kind"], "real");
        assert_eq!(row(2)["camera"], true);
        // Reduced to about 720 px wide by an integer box factor (1280 → 640).
        assert_eq!(row(2)["factor"], 2);
        assert_eq!(row(2)["width_reduced"], 640);
        for b in v["brackets"].as_array().unwrap() {
            assert!(b["brackets"].is_boolean(), "{b}");
        }
    }
}

/// The camera stacks under ../shared/data that the default presets must bracket.
const CAMERA_STACKS: [&str; 3] = ["focus-stack-pcb", "phone-balls-unaligned", "pixel5-metric"];

/// The default run (the stacks under ../shared/data and every simulated preset) brackets the
/// camera stacks on every statistic. Release builds only: the presets take about half a
/// minute there, many times that in a debug build.
#[test]
fn default_presets_bracket_the_camera_stacks() {
    if cfg!(debug_assertions) {
        eprintln!("note: the default realism run is checked in release builds only");
        return;
    }
    let Some(data) = shared_data() else {
        eprintln!("note: ../shared/data is absent; the default realism run is not checked");
        return;
    };
    if let Some(missing) = CAMERA_STACKS.iter().find(|n| !data.join(n).is_dir()) {
        eprintln!(
            "note: ../shared/data/{missing} is absent; the default realism run is not checked"
        );
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("realism.json");
    let out = run_ok(&["realism", "--data", s(&data), "--json", s(&json)]);
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let cameras: Vec<&str> = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["camera"] == true)
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(cameras, CAMERA_STACKS, "{text}");
    let brackets = v["brackets"].as_array().unwrap();
    assert_eq!(brackets.len(), 6, "{text}");
    for b in brackets {
        assert_eq!(
            b["brackets_cameras"], true,
            "{}: cameras {}, sim {}\n{text}",
            b["statistic"], b["cameras"], b["sim"]
        );
    }
}

#[test]
fn realism_names_the_folder_it_cannot_open() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("no-such-stack");
    let out = run(&["realism", s(&missing)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-stack"), "{err}");
}
