//! The tethered backend's logic against the fake EOS body: the exact command trace of a
//! 3 focus × 2 aperture bracketing in both libgphoto2 generations (golden files under
//! tests/golden/, rewritten with `REGENERATE=1`), "device busy" retried with a bounded,
//! doubling wait, the errors of a wrong mode dial and a lens at MF, aperture snapping to the
//! body's own choices, fresh `manualfocusdrive` widgets, release-name detection, the new-file
//! wait, and a tethered capture rendered by the simulator that opens as a stack.

use std::path::{Path, PathBuf};

use dualbracket_capture::gphoto::fake::{
    FakeEosConfig, FakeWidgetLayer, CURRENT_RELEASE_CHOICES, LEGACY_RELEASE_CHOICES,
};
use dualbracket_capture::gphoto::{
    detect_release_choices, nearest_aperture_choice, GphotoCamera, GphotoOptions,
    ReleaseGeneration, WidgetLayer,
};
use dualbracket_capture::*;
use dualbracket_core::LoadRequest;

fn golden(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(name)
}

/// The golden plan: 3 focus steps of step size 2, f/3.5 and f/8, settle 0.5 s.
fn plan_3x2() -> Plan {
    plan(&PlanConfig {
        focus: FocusRange::Steps(3),
        step_size: 2,
        apertures: ApertureSpec::List(vec![3.5, 8.0]),
        settle_s: 0.5,
        lens: LensProfile {
            dioptres_per_call: [None; 3],
            ..LensProfile::default()
        },
        ..PlanConfig::default()
    })
    .unwrap()
}

fn opts() -> GphotoOptions {
    GphotoOptions {
        homing_calls: 3,
        ..GphotoOptions::default()
    }
}

fn camera(config: FakeEosConfig) -> GphotoCamera<FakeWidgetLayer> {
    GphotoCamera::connect(FakeWidgetLayer::new(config), opts()).unwrap()
}

fn run(
    cam: &mut GphotoCamera<FakeWidgetLayer>,
    plan: &Plan,
    dir: &Path,
) -> Result<CaptureReport, CaptureError> {
    execute(
        cam,
        plan,
        dir,
        &ExecuteOptions {
            busy_retries: 0,
            ..ExecuteOptions::default()
        },
    )
}

fn check_golden(name: &str, actual: &str) {
    let path = golden(name);
    if std::env::var_os("REGENERATE").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, actual).unwrap();
    }
    let expected = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (REGENERATE=1 writes it)", path.display()));
    if expected != actual {
        let line = expected
            .lines()
            .zip(actual.lines())
            .position(|(a, b)| a != b)
            .unwrap_or(expected.lines().count().min(actual.lines().count()));
        panic!(
            "{} differs from the trace at line {}: expected {:?}, got {:?} ({} vs {} lines)",
            path.display(),
            line + 1,
            expected.lines().nth(line),
            actual.lines().nth(line),
            expected.lines().count(),
            actual.lines().count()
        );
    }
}

fn golden_run(generation: ReleaseGeneration, file: &str) {
    let mut cam = camera(FakeEosConfig::eos_600d(generation));
    let dir = tempfile::tempdir().unwrap();
    let plan = plan_3x2();
    let report = run(&mut cam, &plan, dir.path()).unwrap();
    assert_eq!(report.status, CaptureStatus::Complete);
    assert_eq!(report.frames_shot, 6);
    let fake = cam.layer();
    assert_eq!(fake.shots, 6);
    assert_eq!(fake.autofocus_presses, 0, "a release autofocused");
    assert_eq!(fake.config.capturetarget, "Memory card");
    check_golden(file, &fake.trace_text());
    let stack = dualbracket_io::Stack::open(dir.path()).unwrap();
    assert_eq!((stack.n_focus, stack.n_apertures), (3, 2));
    assert_eq!(stack.f_numbers, Some(vec![3.5, 8.0]));
}

#[test]
fn golden_trace_libgphoto2_before_2_5_34() {
    golden_run(ReleaseGeneration::Legacy, "gphoto_legacy_3x2.trace");
}

#[test]
fn golden_trace_libgphoto2_2_5_34_and_later() {
    golden_run(ReleaseGeneration::Current, "gphoto_current_3x2.trace");
}

#[test]
fn the_two_generations_differ_only_in_the_release_names() {
    let legacy = std::fs::read_to_string(golden("gphoto_legacy_3x2.trace")).unwrap();
    let current = std::fs::read_to_string(golden("gphoto_current_3x2.trace")).unwrap();
    assert_eq!(legacy.lines().count(), current.lines().count());
    for (a, b) in legacy.lines().zip(current.lines()) {
        if a != b {
            assert!(
                a.contains("eosremoterelease") && b.contains("eosremoterelease"),
                "{a:?} vs {b:?}"
            );
        }
    }
    assert!(legacy.contains("set eosremoterelease = Immediate\n"));
    assert!(legacy.contains("set eosremoterelease = Release Full\n"));
    assert!(current.contains("set eosremoterelease = Instant-Press no AF\n"));
    assert!(current.contains("set eosremoterelease = Full-Release\n"));
}

#[test]
fn busy_is_retried_with_a_doubling_bounded_wait() {
    let mut config = FakeEosConfig::eos_600d(ReleaseGeneration::Legacy);
    config.busy_sets = vec![
        ("manualfocusdrive".into(), 3),
        ("eosremoterelease".into(), 1),
        ("aperture".into(), 1),
    ];
    let mut cam = camera(config);
    let dir = tempfile::tempdir().unwrap();
    let report = run(&mut cam, &plan_3x2(), dir.path()).unwrap();
    assert_eq!(report.frames_shot, 6);
    let trace = cam.layer().trace_text();
    // Three busy drives: waits of 50, 100, 200 ms, each followed by a fresh fetch.
    let expect = "set manualfocusdrive = Near 3 -> busy\nsleep 0.050 s\nget manualfocusdrive -> None (7 choices)\n\
                  set manualfocusdrive = Near 3 -> busy\nsleep 0.100 s\nget manualfocusdrive -> None (7 choices)\n\
                  set manualfocusdrive = Near 3 -> busy\nsleep 0.200 s\nget manualfocusdrive -> None (7 choices)\n\
                  set manualfocusdrive = Near 3\n";
    assert!(trace.contains(expect), "{trace}");
    assert!(trace.contains("set eosremoterelease = Immediate -> busy\nsleep 0.050 s\n"));
    assert!(trace.contains("set aperture = 3.5 -> busy\nsleep 0.050 s\nget aperture"));

    // Bounded: a body that stays busy ends in "device busy" after the retries.
    let mut config = FakeEosConfig::eos_600d(ReleaseGeneration::Legacy);
    config.busy_sets = vec![("aperture".into(), 1000)];
    let mut cam = camera(config);
    let err = cam.set_aperture(8.0).unwrap_err();
    assert_eq!(err, CameraError::Busy);
    let waits: Vec<String> = cam
        .layer()
        .trace
        .iter()
        .filter(|l| l.starts_with("sleep"))
        .cloned()
        .collect();
    assert_eq!(
        waits,
        [
            "sleep 0.050 s",
            "sleep 0.100 s",
            "sleep 0.200 s",
            "sleep 0.400 s",
            "sleep 0.800 s",
            "sleep 1.000 s"
        ]
    );
}

#[test]
fn a_wrong_mode_dial_names_the_widget_and_its_value() {
    let mut config = FakeEosConfig::eos_600d(ReleaseGeneration::Legacy);
    config.autoexposuremode = "Manual".into();
    let mut cam = camera(config);
    let dir = tempfile::tempdir().unwrap();
    let err = run(&mut cam, &plan_3x2(), dir.path()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, CaptureError::Precondition { .. }), "{msg}");
    assert!(msg.contains("autoexposuremode = \"Manual\""), "{msg}");
    assert!(msg.contains("set the mode dial to Av"), "{msg}");
    assert_eq!(cam.layer().shots, 0);
    assert!(
        !cam.layer().trace_text().contains("set "),
        "nothing was set"
    );
}

#[test]
fn a_lens_at_mf_is_refused_before_any_drive() {
    let mut config = FakeEosConfig::eos_600d(ReleaseGeneration::Current);
    config.focusmode = "Manual".into();
    let mut cam = camera(config.clone());
    let dir = tempfile::tempdir().unwrap();
    let msg = run(&mut cam, &plan_3x2(), dir.path())
        .unwrap_err()
        .to_string();
    assert!(msg.contains("focusmode = \"Manual\""), "{msg}");
    assert!(msg.contains("set the lens switch to AF"), "{msg}");
    assert!(!cam.layer().trace_text().contains("manualfocusdrive"));

    // Driven anyway, the body's refusal names the widget and the value.
    config.viewfinder = true;
    let mut cam = camera(config);
    let err = cam.move_focus(FocusDirection::Far, 2, 1).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("set manualfocusdrive = \"Far 2\""), "{msg}");
    assert!(msg.contains("0x8002"), "{msg}");
}

#[test]
fn apertures_snap_to_the_bodys_own_choices() {
    let lens: Vec<String> = FakeEosConfig::eos_600d(ReleaseGeneration::Legacy).apertures;
    let pick = |n: f64| nearest_aperture_choice(&lens, n).map(|c| c.0);
    assert_eq!(pick(5.7).unwrap(), "5.6");
    assert_eq!(pick(6.0).unwrap(), "6.3");
    assert_eq!(pick(7.0).unwrap(), "7.1");
    assert_eq!(
        pick(3.2).unwrap(),
        "3.5",
        "within a third of a stop of the widest"
    );
    assert!(matches!(
        pick(2.8),
        Err(CameraError::ApertureOutOfRange { widest, narrowest, .. }) if widest == 3.5 && narrowest == 22.0
    ));
    assert!(pick(32.0).is_err());
    // A lens in half stops: the plan's thirds go to the nearest half stop.
    let halves: Vec<String> = [
        "f/4",
        "f/4.5",
        "f/4.8",
        "f/5.6",
        "f/6.7",
        "f/8",
        "implicit auto",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    assert_eq!(nearest_aperture_choice(&halves, 6.3).unwrap().0, "f/6.7");
    assert_eq!(nearest_aperture_choice(&halves, 5.0).unwrap().0, "f/4.8");
    assert!(nearest_aperture_choice(&["implicit auto".to_string()], 5.6).is_err());

    let mut cam = camera(FakeEosConfig::eos_600d(ReleaseGeneration::Legacy));
    assert_eq!(cam.set_aperture(7.0).unwrap(), 7.1);
    assert_eq!(cam.layer().config.aperture, "7.1");
    // The current value is not set again.
    cam.layer_mut().trace.clear();
    assert_eq!(cam.set_aperture(7.1).unwrap(), 7.1);
    assert!(!cam.layer().trace_text().contains("set aperture"));
}

#[test]
fn every_motor_call_uses_a_fresh_manualfocusdrive_widget() {
    // What the backend avoids: libgphoto2 drops a repeated value on one widget object.
    let mut fake = FakeWidgetLayer::new(FakeEosConfig {
        viewfinder: true,
        ..FakeEosConfig::eos_600d(ReleaseGeneration::Legacy)
    });
    let start = fake.motor_units();
    let mut w = fake.get_widget("manualfocusdrive").unwrap();
    fake.set_widget(&mut w, "Far 2").unwrap();
    fake.set_widget(&mut w, "Far 2").unwrap();
    assert_eq!(
        fake.motor_units(),
        start + 11,
        "the second set was not sent"
    );
    assert!(fake.trace_text().contains("(unchanged: not sent)"));

    let mut cam = GphotoCamera::connect(fake, opts()).unwrap();
    cam.layer_mut().trace.clear();
    assert_eq!(
        cam.move_focus(FocusDirection::Far, 2, 3).unwrap(),
        FocusOutcome::Moved
    );
    assert_eq!(cam.layer().motor_units(), start + 11 + 33);
    let trace = cam.layer().trace_text();
    assert_eq!(trace.matches("get manualfocusdrive").count(), 3);
    assert_eq!(trace.matches("set manualfocusdrive = Far 2\n").count(), 3);
    assert_eq!(trace.matches("set manualfocusdrive = None\n").count(), 3);
    assert!(!trace.contains("not sent"));
}

#[test]
fn the_release_generation_comes_from_the_choices() {
    let v = |l: &[&str]| l.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let (legacy, note) = detect_release_choices(&v(&LEGACY_RELEASE_CHOICES), "2.5.30").unwrap();
    assert_eq!(legacy.generation, ReleaseGeneration::Legacy);
    assert_eq!(
        (legacy.press.as_str(), legacy.release.as_str()),
        ("Immediate", "Release Full")
    );
    assert_eq!(note, None);
    let (current, note) = detect_release_choices(&v(&CURRENT_RELEASE_CHOICES), "2.5.34").unwrap();
    assert_eq!(current.generation, ReleaseGeneration::Current);
    assert_eq!(current.press, "Instant-Press no AF");
    assert_eq!(current.release, "Full-Release");
    assert_eq!(note, None);
    // A version string that disagrees only adds a note: the choices decide.
    let (r, note) = detect_release_choices(&v(&LEGACY_RELEASE_CHOICES), "2.5.34").unwrap();
    assert_eq!(r.generation, ReleaseGeneration::Legacy);
    assert!(note.unwrap().contains("pre-2.5.34 names"));
    let mut config = FakeEosConfig::eos_600d(ReleaseGeneration::Current);
    config.version = "2.5.33".into();
    let mut cam = camera(config);
    assert!(cam
        .check_preconditions()
        .unwrap()
        .contains(&Precondition::LiveViewOff));
    assert_eq!(
        cam.release_choices().unwrap().generation,
        ReleaseGeneration::Current
    );
    assert!(cam.notes[0].contains("2.5.33"), "{:?}", cam.notes);
}

#[test]
fn a_missing_file_times_out_with_a_clear_error_and_raw_files_are_skipped() {
    let mut config = FakeEosConfig::eos_600d(ReleaseGeneration::Legacy);
    config.files_appear = false;
    config.viewfinder = true;
    let mut cam = camera(config);
    let msg = cam.capture().unwrap_err().to_string();
    assert!(msg.contains("FILE_ADDED") && msg.contains("10 s"), "{msg}");
    assert!(msg.contains("\"Immediate\""), "{msg}");
    assert!(cam.now_s() >= 10.0);

    let mut config = FakeEosConfig::eos_600d(ReleaseGeneration::Legacy);
    config.raw_plus_jpeg = true;
    let mut cam = camera(config);
    let frame = cam.capture().unwrap();
    assert_eq!(&frame.bytes[..2], &[0xff, 0xd8], "the JPEG was downloaded");
    assert!(cam.notes.iter().any(|n| n.contains("IMG_0001.CR2")));
    // Av at f/5.6: the fake meters 1/80 s at f/3.5, scaled by N².
    assert_eq!(frame.exposure_time_s, Some(1.0 / 31.0));
    assert_eq!(frame.iso, Some(100.0));
}

#[test]
fn a_tethered_capture_rendered_by_the_simulator_is_a_stack() {
    let mut sim_config = SimCameraConfig::small(64, 48);
    sim_config.sim.effects.jpeg_quality = 90;
    let sim = SimCamera::new(sim_config).unwrap();
    let fake = FakeWidgetLayer::with_sim(FakeEosConfig::eos_600d(ReleaseGeneration::Current), sim);
    let mut cam = GphotoCamera::connect(
        fake,
        GphotoOptions {
            homing_calls: 10,
            ..GphotoOptions::default()
        },
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let report = run(&mut cam, &plan_3x2(), dir.path()).unwrap();
    assert_eq!(report.frames_shot, 6);
    let sim = cam.layer().sim().unwrap();
    // 10 coarse near drives reach the stop from 120 units; focus returned to it.
    assert_eq!(sim.motor_units(), 0);
    assert_eq!(sim.frames_taken(), 6);
    let stack = dualbracket_io::Stack::open(dir.path()).unwrap();
    assert_eq!((stack.width, stack.height), (64, 48));
    assert_eq!((stack.n_focus, stack.n_apertures), (3, 2));
    let a = stack.load_frame(0, 0, LoadRequest::new(false)).unwrap();
    let b = stack.load_frame(2, 1, LoadRequest::new(false)).unwrap();
    assert_ne!(
        a.luma.plane().data,
        b.luma.plane().data,
        "frames differ in focus and aperture"
    );
}
