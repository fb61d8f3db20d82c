//! `ml/dualbracket.lua` run for real under an embedded Lua 5.3 against the Magic Lantern API
//! mock (`ml_mock`), backed by the simulated camera: the menu's "Start bracketing" with step
//! sizes 1–3 and ranges complete/half, the frame count, the f-numbers, the stop at the
//! hyperfocal distance (or the end stop without distance reports), the return to the start,
//! the CSV log on the card, the preconditions, a key press that stops the run, and the
//! mock's own API contract (errors, snapping, 32-bit numbers).

mod ml_mock;

use std::collections::HashMap;
use std::path::Path;

use dualbracket_capture::plan::snap_f_number;
use dualbracket_capture::{
    import_ml_card, plan, AperturePreset, FocusRange, FocusReport, ImportOptions, LensProfile,
    PlanConfig, SimCamera, SimCameraConfig,
};
use dualbracket_core::optics;
use ml_mock::{script_path, MlMock, MODE_M};

const MENU: &str = "Dual bracketing";
const CSV: &str = "ML/LOGS/DUALBRK.CSV";
const HEADER: &str = "focus_index,aperture_index,motor_position,focus_distance_mm,dof_near_mm,\
                      dof_far_mm,hyperfocal_mm,f_number,shutter_s,iso,focal_length_mm,file";

fn sim(report: FocusReport) -> SimCamera {
    let mut c = SimCameraConfig::small(48, 32);
    c.sim.effects.jpeg_quality = 85;
    c.lens.report = report;
    SimCamera::new(c).unwrap()
}

fn mock(report: FocusReport, card: &Path) -> MlMock {
    let m = MlMock::new(sim(report), card);
    m.load_script().unwrap();
    m
}

fn complete() -> Vec<f64> {
    AperturePreset::Complete.f_numbers()
}

fn half() -> Vec<f64> {
    AperturePreset::Half.f_numbers()
}

/// The CSV log: header and rows as maps.
fn read_csv(card: &Path) -> (Vec<String>, Vec<HashMap<String, String>>) {
    let text = std::fs::read_to_string(card.join(CSV)).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            assert_eq!(cells.len(), header.len(), "row {l:?}");
            header
                .iter()
                .cloned()
                .zip(cells.iter().map(|c| c.to_string()))
                .collect()
        })
        .collect();
    (header, rows)
}

fn f(row: &HashMap<String, String>, k: &str) -> f64 {
    row[k]
        .parse()
        .unwrap_or_else(|_| panic!("{k} = {:?}", row[k]))
}

/// Focus steps shot and the f-numbers of each, from what the camera wrote.
fn steps_and_apertures(m: &MlMock) -> Vec<(u32, Vec<f64>)> {
    let mut out: Vec<(u32, Vec<f64>)> = Vec::new();
    for s in m.shots() {
        match out.last_mut() {
            Some((u, fs)) if *u == s.motor_units => fs.push(s.f_number),
            _ => out.push((s.motor_units, vec![s.f_number])),
        }
    }
    out
}

#[test]
fn step_size_2_complete_stops_at_the_hyperfocal_distance_and_returns() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    m.set(MENU, "Step size", 2);
    m.set(MENU, "Aperture bracket range", "complete");
    m.select(MENU, "Start bracketing").unwrap();

    let lens = m.state.borrow().sim.config.lens.clone();
    // Expected: the first step whose reported distance (cm, in mm) reaches the hyperfocal
    // distance at the widest f-number is the last one shot; the planner agrees.
    let h_mm = (optics::hyperfocal_m(18e-3, 3.5, optics::COC_APS_C_M) * 1000.0).round();
    let per_call = lens.units_per_call[1];
    let reported_mm = |k: u32| (lens.distance_at_m(k * per_call) * 100.0).round() * 10.0;
    let expected = (0..).find(|&k| reported_mm(k) >= h_mm).unwrap() as usize + 1;
    let planned = plan(&PlanConfig {
        focus: FocusRange::UntilHyperfocal { max_steps: 200 },
        step_size: 2,
        lens: LensProfile {
            dioptres_per_call: lens.dioptres_per_call(),
            ..LensProfile::default()
        },
        ..PlanConfig::default()
    })
    .unwrap();
    assert_eq!(planned.steps.len(), expected, "planner vs lens geometry");

    let steps = steps_and_apertures(&m);
    assert_eq!(steps.len(), expected, "focus steps shot");
    assert_eq!(m.shots().len(), expected * 10);
    for (k, (units, fs)) in steps.iter().enumerate() {
        assert_eq!(*units, k as u32 * per_call);
        assert_eq!(fs, &complete(), "step {k}");
    }
    let st = m.state.borrow();
    assert_eq!(st.sim.motor_units(), 0, "focus returned to the start");
    assert_eq!(st.autofocus_shots, 0);
    let last = m.notifications().pop().unwrap();
    assert!(last.contains("hyperfocal distance"), "{last}");
    assert!(
        last.contains(&format!("{} frames", expected * 10)),
        "{last}"
    );
    drop(st);

    // The CSV: one row per frame, every column right.
    let (header, rows) = read_csv(card.path());
    assert_eq!(header.join(","), HEADER);
    assert_eq!(rows.len(), expected * 10);
    for (i, (row, shot)) in rows.iter().zip(m.shots()).enumerate() {
        let (k, a) = (i / 10, i % 10);
        assert_eq!(f(row, "focus_index"), k as f64);
        assert_eq!(f(row, "aperture_index"), a as f64);
        assert_eq!(f(row, "motor_position"), k as f64);
        let d = f(row, "focus_distance_mm");
        assert_eq!(d, reported_mm(k as u32), "row {i}");
        assert!(
            f(row, "dof_near_mm") < d && d < f(row, "dof_far_mm"),
            "row {i}"
        );
        let n = complete()[a];
        assert_eq!(f(row, "f_number"), n);
        assert_eq!(f(row, "f_number"), shot.f_number);
        let h = (optics::hyperfocal_m(18e-3, n, optics::COC_APS_C_M) * 1000.0).round();
        assert_eq!(f(row, "hyperfocal_mm"), h);
        assert!((f(row, "shutter_s") - shot.exposure_time_s).abs() < 1e-4);
        assert_eq!(f(row, "iso"), 100.0);
        assert_eq!(f(row, "focal_length_mm"), 18.0);
        assert_eq!(row["file"], shot.file);
        assert!(card.path().join("DCIM/100CANON").join(&shot.file).is_file());
    }
}

#[test]
fn step_size_3_half_without_distance_reports_runs_to_the_end_stop() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Missing, card.path());
    m.set(MENU, "Step size", 3);
    m.set(MENU, "Aperture bracket range", "half");
    m.select(MENU, "Start bracketing").unwrap();
    let lens = m.state.borrow().sim.config.lens.clone();
    let per_call = lens.units_per_call[2];
    let expected = (lens.motor_units / per_call) as usize + 1;
    let steps = steps_and_apertures(&m);
    assert_eq!(steps.len(), expected);
    for (k, (units, fs)) in steps.iter().enumerate() {
        assert_eq!(*units, k as u32 * per_call);
        assert_eq!(fs, &half());
    }
    assert!(m.notifications().last().unwrap().contains("end stop"));
    assert_eq!(m.state.borrow().sim.motor_units(), 0);
    let (_, rows) = read_csv(card.path());
    assert_eq!(rows.len(), expected * 5);
    assert!(rows.iter().all(|r| f(r, "focus_distance_mm") == 0.0));
}

#[test]
fn step_size_1_with_a_fixed_step_count_and_no_return() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    m.set(MENU, "Step size", 1);
    m.set(MENU, "Aperture bracket range", "half");
    m.set(MENU, "Focus steps", 4);
    m.set(MENU, "Motor steps per shot", 2);
    m.set(MENU, "Return to start", "OFF");
    m.select(MENU, "Start bracketing").unwrap();
    let per_call = m.state.borrow().sim.config.lens.units_per_call[0];
    let steps = steps_and_apertures(&m);
    let units: Vec<u32> = steps.iter().map(|s| s.0).collect();
    assert_eq!(units, [0, 2, 4, 6].map(|c| c * per_call));
    assert!(steps.iter().all(|s| s.1 == half()));
    assert_eq!(m.shots().len(), 20);
    // Focus stays at the last step shot.
    assert_eq!(m.state.borrow().sim.motor_units(), 6 * per_call);
    let (_, rows) = read_csv(card.path());
    let motor: Vec<f64> = rows
        .iter()
        .step_by(5)
        .map(|r| f(r, "motor_position"))
        .collect();
    assert_eq!(motor, [0.0, 2.0, 4.0, 6.0]);
}

#[test]
fn an_explicit_f_number_list_is_read_back_snapped() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    m.set(MENU, "Aperture bracket range", "list");
    m.set(MENU, "f-number list", "3.5 5.6 8 11 16 22");
    m.set(MENU, "Focus steps", 2);
    m.select(MENU, "Start bracketing").unwrap();
    let steps = steps_and_apertures(&m);
    assert_eq!(steps.len(), 2);
    assert_eq!(steps[0].1, [3.5, 5.6, 8.0, 11.0, 16.0, 22.0]);
    for n in &steps[0].1 {
        assert_eq!(snap_f_number(*n), Some(*n));
    }
}

#[test]
fn preconditions_stop_before_any_frame() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    m.state.borrow_mut().mode = MODE_M;
    assert_eq!(m.warning(MENU).as_deref(), Some("Set the mode dial to Av."));
    m.select(MENU, "Start bracketing").unwrap();
    assert!(m.shots().is_empty());
    assert!(m.notifications()[0].contains("not in Av mode"));

    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    m.state.borrow_mut().sim.config.body.af_switch = false;
    assert_eq!(
        m.warning(MENU).as_deref(),
        Some("Set the lens switch to AF.")
    );
    m.select(MENU, "Start bracketing").unwrap();
    assert!(m.shots().is_empty());
    assert!(m.notifications()[0].contains("lens is in MF"));
    assert_eq!(m.state.borrow().focus_calls, 0);
}

#[test]
fn a_key_press_stops_after_the_current_frame() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    m.set(MENU, "Aperture bracket range", "half");
    m.state.borrow_mut().key_after_shots = Some(7);
    m.select(MENU, "Start bracketing").unwrap();
    let shots = m.shots().len();
    assert!((7..=8).contains(&shots), "{shots} frames");
    assert!(m
        .notifications()
        .last()
        .unwrap()
        .contains("stopped by a key"));
    let (_, rows) = read_csv(card.path());
    assert_eq!(rows.len(), shots, "every frame shot is logged");
    assert_eq!(
        m.state.borrow().sim.motor_units(),
        0,
        "returned to the start"
    );
}

#[test]
fn a_second_run_appends_rows_under_one_header() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    m.set(MENU, "Focus steps", 1);
    m.set(MENU, "Aperture bracket range", "half");
    m.select(MENU, "Start bracketing").unwrap();
    m.select(MENU, "Start bracketing").unwrap();
    let text = std::fs::read_to_string(card.path().join(CSV)).unwrap();
    assert_eq!(text.matches("focus_index,").count(), 1, "{text}");
    assert_eq!(text.lines().count(), 1 + 10);
}

#[test]
fn the_mock_follows_the_documented_api() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    let run = |code: &str| m.lua.load(code).exec();
    let err = |code: &str| run(code).unwrap_err().to_string();
    assert!(err("lens.focus(1, 2, true)").contains("lens.focus() only works in LiveView."));
    run("lv.start() msleep(600)").unwrap();
    assert!(m
        .lua
        .load("return lens.focus(1, 2, true)")
        .eval::<bool>()
        .unwrap());
    assert!(err("lens.focus(2^40, 2, true)").contains("32-bit"));
    assert!(err("msleep(1.5)").contains("no integer representation"));
    assert!(err("lens.af = false").contains("'af' is readonly!"));
    // The f-number goes through Canon's raw code and reads back nominal.
    let set = |n: f64| {
        m.lua
            .load(format!(
                "camera.aperture.value = {n}; return camera.aperture.value"
            ))
            .eval::<f64>()
    };
    assert_eq!(set(7.0).unwrap(), 7.1);
    assert_eq!(set(6.2).unwrap(), 6.3);
    assert_eq!(set(5.7).unwrap(), 5.6);
    assert!(set(2.8)
        .unwrap_err()
        .to_string()
        .contains("set 'camera.aperture.value' failed"));
    // Releases that autofocus are flagged: no argument, true, and the pre-2020 form.
    for call in [
        "camera.shoot()",
        "camera.shoot(true)",
        "camera.shoot(64, false)",
    ] {
        assert!(err(call).contains("autofocuses"), "{call}");
    }
    assert_eq!(m.state.borrow().autofocus_shots, 3);
    assert!(m.shots().is_empty());
    assert_eq!(
        m.lua
            .load("return camera.shoot(false)")
            .eval::<i64>()
            .unwrap(),
        0
    );
    assert_eq!(m.shots().len(), 1);
    // Live View pauses after a shot, so focus cannot be driven at once.
    assert!(err("lens.focus(1, 2, true)").contains("only works in LiveView"));
    // The end stop: lens.focus returns false.
    run("msleep(1000)").unwrap();
    assert!(!m
        .lua
        .load("return lens.focus(100, 3, true)")
        .eval::<bool>()
        .unwrap());
    m.state.borrow_mut().sim.config.body.af_switch = false;
    assert!(err("lens.focus(-1, 2, true)").contains("requires autofocus enabled"));
}

#[test]
fn the_script_stays_within_32_bit_numbers() {
    let text = std::fs::read_to_string(script_path()).unwrap();
    let code: String = text
        .lines()
        .map(|l| l.split("--").next().unwrap())
        .collect::<Vec<_>>()
        .join("\n");
    let mut literal = String::new();
    for c in code.chars().chain(std::iter::once(' ')) {
        if c.is_ascii_digit() || (c == '.' && !literal.is_empty()) {
            literal.push(c);
        } else if !literal.is_empty() {
            let v: f64 = literal.trim_end_matches('.').parse().unwrap();
            assert!(
                v.abs() < i32::MAX as f64,
                "literal {literal} exceeds 32 bits"
            );
            if literal.contains('.') {
                // Single precision keeps the f-numbers' printed form ("5.6").
                assert_eq!(format!("{}", v as f32), format!("{v}"), "{literal}");
            }
            literal.clear();
        }
    }
    // The integer columns of a real run fit 32 bits too.
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    m.set(MENU, "Focus steps", 2);
    m.select(MENU, "Start bracketing").unwrap();
    let (_, rows) = read_csv(card.path());
    for r in &rows {
        for k in [
            "focus_distance_mm",
            "dof_near_mm",
            "dof_far_mm",
            "hyperfocal_mm",
        ] {
            let v = f(r, k);
            assert!(v.fract() == 0.0 && v.abs() <= i32::MAX as f64, "{k} = {v}");
        }
    }
}

#[test]
fn the_card_imports_to_a_stack_with_the_right_grid() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Exact, card.path());
    m.set(MENU, "Aperture bracket range", "half");
    m.set(MENU, "Focus steps", 4);
    m.select(MENU, "Start bracketing").unwrap();
    let out = tempfile::tempdir().unwrap();
    let stack_dir = out.path().join("stack");
    let report = import_ml_card(card.path(), &stack_dir, &ImportOptions::default()).unwrap();
    assert_eq!((report.n_focus, report.n_apertures), (4, 5));
    let stack = dualbracket_io::Stack::open(&stack_dir).unwrap();
    assert_eq!((stack.n_focus, stack.n_apertures), (4, 5));
    assert_eq!(stack.origin, dualbracket_io::StackOrigin::Manifest);
    assert_eq!((stack.width, stack.height), (48, 32));
    assert_eq!(stack.f_numbers, Some(half()));
    let lens = m.state.borrow().sim.config.lens.clone();
    let d = stack.focus_distances_m.clone().unwrap();
    for (k, dk) in d.iter().enumerate() {
        let want = (lens.distance_at_m(k as u32 * lens.units_per_call[1]) * 100.0).round() / 100.0;
        assert!((dk - want).abs() < 1e-9, "step {k}: {dk} vs {want}");
    }
    assert_eq!(stack.focal_length_mm, Some(18.0));
    // Frames are copies: the card still has every one, byte for byte.
    for (i, shot) in m.shots().iter().enumerate() {
        let src = card.path().join("DCIM/100CANON").join(&shot.file);
        let dst = stack_dir.join(format!("f{:02}_a{:02}.jpg", i / 5, i % 5));
        assert_eq!(std::fs::read(&src).unwrap(), std::fs::read(&dst).unwrap());
    }
    // A second import refuses to replace the stack without force.
    let err = import_ml_card(card.path(), &stack_dir, &ImportOptions::default()).unwrap_err();
    assert!(err.to_string().contains("--force"), "{err}");
}

#[test]
fn an_interrupted_run_imports_its_complete_steps_and_missing_frames_are_named() {
    let card = tempfile::tempdir().unwrap();
    let m = mock(FocusReport::Missing, card.path());
    m.set(MENU, "Aperture bracket range", "half");
    m.state.borrow_mut().key_after_shots = Some(12);
    m.select(MENU, "Start bracketing").unwrap();
    let shots = m.shots().len();
    assert!(shots % 5 != 0, "{shots}: the run stopped mid-step");
    let out = tempfile::tempdir().unwrap();
    let report = import_ml_card(card.path(), out.path(), &ImportOptions::default()).unwrap();
    assert_eq!(report.n_focus, shots / 5);
    assert!(report.notes.iter().any(|n| n.contains("incomplete")));
    let stack = dualbracket_io::Stack::open(out.path()).unwrap();
    assert_eq!(
        stack.focus_distances_m, None,
        "the lens reported no distance"
    );

    let gone = &m.shots()[3].file;
    std::fs::remove_file(card.path().join("DCIM/100CANON").join(gone)).unwrap();
    let out = tempfile::tempdir().unwrap();
    let err = import_ml_card(card.path(), out.path(), &ImportOptions::default()).unwrap_err();
    assert!(err.to_string().contains(gone.as_str()), "{err}");
    assert!(!out.path().join("bracket.json").exists());
}
