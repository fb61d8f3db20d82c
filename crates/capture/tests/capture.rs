//! End-to-end tests of the planner, the executor and the simulated camera: counts, durations
//! and snapping of the plan; a captured stack that `Stack::open` accepts with ground truth;
//! every injected fault followed by a resume; end stop, hyperfocal stop, preconditions,
//! backlash, reversed motors and coarse or missing focus reports.

use std::collections::BTreeSet;
use std::path::Path;

use dualbracket_capture::executor::{manifest_focus_distances, LOG};
use dualbracket_capture::plan::{snap_f_number, ApertureOrder};
use dualbracket_capture::*;
use dualbracket_core::LoadRequest;

fn lens_profile(lens: &SimLens) -> LensProfile {
    LensProfile {
        name: lens.name.clone(),
        dioptres_per_call: lens.dioptres_per_call(),
        reversed: lens.reversed,
        ..LensProfile::default()
    }
}

fn small_plan(steps: usize, f: &[f64]) -> PlanConfig {
    PlanConfig {
        focus: FocusRange::Steps(steps),
        apertures: ApertureSpec::List(f.to_vec()),
        ..PlanConfig::default()
    }
}

fn camera(mutate: impl FnOnce(&mut SimCameraConfig)) -> SimCamera {
    let mut c = SimCameraConfig::small(64, 48);
    c.sim.effects.jpeg_quality = 90;
    mutate(&mut c);
    SimCamera::new(c).unwrap()
}

/// Frame files in the folder (not temporaries, not ground truth).
fn frame_files(dir: &Path) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('f') && n.ends_with(".jpg"))
        .collect()
}

fn leftover_temporaries(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".tmp")
        })
        .count()
}

/// The manifest lists every planned frame exactly once, the folder holds exactly those
/// frames, and the stack opens.
fn assert_stack_matches_plan(dir: &Path, plan: &Plan, n_focus: usize) {
    let m = CaptureManifest::read(dir).unwrap().unwrap();
    let listed: Vec<String> = m.manifest.frames.iter().map(|f| f.file.clone()).collect();
    let unique: BTreeSet<String> = listed.iter().cloned().collect();
    assert_eq!(unique.len(), listed.len(), "duplicate manifest entries");
    let planned: BTreeSet<String> = plan
        .frames
        .iter()
        .filter(|f| f.focus_index < n_focus)
        .map(|f| f.file.clone())
        .collect();
    assert_eq!(unique, planned, "manifest vs plan");
    assert_eq!(frame_files(dir), planned, "files vs plan");
    assert_eq!(leftover_temporaries(dir), 0);
    let stack = dualbracket_io::Stack::open(dir).unwrap();
    assert_eq!(stack.n_focus, n_focus);
    assert_eq!(stack.n_apertures, plan.f_numbers.len());
    assert_eq!(stack.origin, dualbracket_io::StackOrigin::Manifest);
}

#[test]
fn presets_are_the_thesis_ranges() {
    let lens = LensProfile::default();
    let c = ApertureSpec::Preset(AperturePreset::Complete)
        .resolve(&lens)
        .unwrap();
    assert_eq!(
        c,
        vec![3.5, 4.5, 5.6, 6.3, 8.0, 10.0, 13.0, 14.0, 18.0, 22.0]
    );
    let h = ApertureSpec::Preset(AperturePreset::Half)
        .resolve(&lens)
        .unwrap();
    assert_eq!(h, vec![3.5, 5.6, 9.0, 14.0, 22.0]);
}

#[test]
fn f_numbers_snap_to_third_stops() {
    let lens = LensProfile::default();
    let l = ApertureSpec::List(vec![8.2, 5.7, 3.4])
        .resolve(&lens)
        .unwrap();
    assert_eq!(l, vec![3.5, 5.6, 8.0]);
    let r = ApertureSpec::Range {
        from: 4.0,
        to: 11.0,
        increment_stops: 1.0,
    }
    .resolve(&lens)
    .unwrap();
    assert_eq!(r, vec![4.0, 5.6, 8.0, 11.0]);
    let thirds = ApertureSpec::Range {
        from: 3.5,
        to: 22.0,
        increment_stops: 1.0 / 3.0,
    }
    .resolve(&lens)
    .unwrap();
    assert_eq!(thirds.len(), 17);
    assert!(ApertureSpec::List(vec![5.6, 5.7]).resolve(&lens).is_err());
    assert!(ApertureSpec::List(vec![2.8]).resolve(&lens).is_err());
    assert!(ApertureSpec::List(vec![]).resolve(&lens).is_err());
    assert_eq!(snap_f_number(7.0), Some(7.1));
}

#[test]
fn plan_counts_order_and_names() {
    let mut c = small_plan(5, &[3.5, 8.0, 22.0]);
    let p = plan(&c).unwrap();
    assert_eq!(p.frames.len(), 15);
    assert_eq!(p.frames[0].file, "f00_a00.jpg");
    assert_eq!(p.frames[4].file, "f01_a01.jpg");
    assert_eq!(p.frames[14].file, "f04_a02.jpg");
    assert_eq!(p.frames[7].motor_position, 2);
    assert!(p
        .frames
        .windows(2)
        .all(|w| w[0].focus_index <= w[1].focus_index));
    // Expected distances increase (near → far).
    let d: Vec<f64> = p
        .steps
        .iter()
        .map(|s| s.expected_focus_distance_m.unwrap())
        .collect();
    assert!((d[0] - 0.25).abs() < 1e-12);
    assert!(d.windows(2).all(|w| w[1] > w[0]));
    c.order = ApertureOrder::Serpentine;
    let s = plan(&c).unwrap();
    assert_eq!(s.frames[3].aperture_index, 2);
    assert_eq!(s.frames[5].aperture_index, 0);
    c.steps_per_shot = 3;
    assert_eq!(plan(&c).unwrap().frames[3].motor_position, 3);
    c.resume_from = 10;
    assert_eq!(plan(&c).unwrap().frames_to_shoot().len(), 5);
    for bad in [0u8, 4] {
        c.step_size = bad;
        assert!(matches!(plan(&c), Err(CaptureError::Plan(_))));
    }
}

#[test]
fn until_hyperfocal_plans_to_the_first_step_beyond_it() {
    let lens = SimLens::default();
    for step_size in 1..=3u8 {
        let c = PlanConfig {
            focus: FocusRange::UntilHyperfocal { max_steps: 500 },
            step_size,
            ..PlanConfig::default()
        };
        let p = plan(&c).unwrap();
        let h = p.hyperfocal_m;
        assert!((h - 0.018f64.powi(2) / (3.5 * 0.019e-3)).abs() < 1e-9);
        let d: Vec<f64> = p
            .steps
            .iter()
            .map(|s| s.expected_focus_distance_m.unwrap())
            .collect();
        let n = d.len();
        assert!(
            d[n - 1] >= h - 1e-9 && d[n - 2] < h,
            "step size {step_size}: {d:?}"
        );
        let per_call = lens.dioptres_per_call()[step_size as usize - 1].unwrap();
        let expect = ((4.0 - 1.0 / h) / per_call).ceil() as usize + 1;
        assert_eq!(n, expect);
    }
    // Thesis table 2: step size 2 → 330–350 images with the complete range, 3 → 60–80.
    let count = |s: u8| {
        plan(&PlanConfig {
            step_size: s,
            ..PlanConfig::default()
        })
        .unwrap()
        .frames
        .len()
    };
    assert!((330..=360).contains(&count(2)), "{}", count(2));
    assert!((60..=80).contains(&count(3)), "{}", count(3));
}

#[test]
fn duration_estimate_adds_up() {
    let c = PlanConfig {
        between_frames_s: 0.5,
        settle_s: 1.0,
        ..small_plan(2, &[3.5, 7.1])
    };
    let p = plan(&c).unwrap();
    let t = TimingModel::default();
    let e1 = t.base_exposure_s;
    let e2 = t.base_exposure_s * (7.1f64 / 3.5).powi(2);
    let step = |calls: f64| calls * 0.1 + 1.0 + 0.05 + e1 + 0.6 + 0.5 + 0.05 + e2 + 0.6;
    let expect = 3.0 + step(0.0) + step(1.0) + 3.0;
    assert!((p.estimated_duration_s - expect).abs() < 1e-9);
    let text = dry_run_text(&p);
    assert!(
        text.contains("2 focus steps x 2 f-numbers = 4 frames"),
        "{text}"
    );
    assert!(text.contains("3.5 7.1"), "{text}");
    assert!(text.contains("estimated duration"), "{text}");
}

#[test]
fn sim_capture_produces_a_stack_with_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let mut cam = camera(|_| {});
    let c = small_plan(4, &[3.5, 8.0, 22.0]);
    let p = plan(&c).unwrap();
    let r = execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).unwrap();
    assert_eq!(r.status, CaptureStatus::Complete);
    assert_eq!(r.frames_shot, 12);
    assert_stack_matches_plan(dir.path(), &p, 4);
    let stack = dualbracket_io::Stack::open(dir.path()).unwrap();
    let d = stack.focus_distances_m.clone().unwrap();
    let want: Vec<f64> = p
        .steps
        .iter()
        .map(|s| s.expected_focus_distance_m.unwrap())
        .collect();
    for (a, b) in d.iter().zip(&want) {
        assert!((a / b - 1.0).abs() < 0.02, "{d:?} vs {want:?}");
    }
    assert_eq!(stack.f_numbers.clone().unwrap(), vec![3.5, 8.0, 22.0]);
    let gt = stack.ground_truth.clone().unwrap();
    for f in [&gt.depth_m, &gt.focus_index, &gt.sharp, &gt.low_texture] {
        assert!(stack.resolve(f.as_ref().unwrap()).unwrap().exists());
    }
    assert_eq!(gt.magnification.unwrap().len(), 4);
    let frame = stack.load_frame(3, 2, LoadRequest::new(true)).unwrap();
    assert_eq!(
        (frame.luma.plane().width, frame.luma.plane().height),
        (64, 48)
    );
    // The log has one frame line per frame.
    let log = std::fs::read_to_string(dir.path().join(LOG)).unwrap();
    assert_eq!(log.lines().filter(|l| l.contains("\"frame\"")).count(), 12);
    // Simulated time follows the estimate (homing differs: the estimate is a constant).
    assert!(
        (r.duration_s - p.estimated_duration_s).abs() < 2.0 * 3.0 + 1.5,
        "{} vs {}",
        r.duration_s,
        p.estimated_duration_s
    );
    // Return to start: the motor is back at the near end stop.
    assert_eq!(cam.motor_units(), 0);
    // Rerunning a finished capture shoots nothing.
    let again = execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).unwrap();
    assert_eq!(again.frames_shot, 0);
    assert_eq!(cam.frames_taken(), 12);
}

/// Runs `plan` with a fault, fixes it with `recover`, resumes until done and checks the
/// stack; returns the camera for further checks.
fn fault_then_resume(
    fault: impl FnOnce(&mut SimCameraConfig),
    opts: ExecuteOptions,
    recover: impl Fn(&mut SimCamera),
    expect_error: bool,
) -> (SimCamera, CaptureReport) {
    let dir = tempfile::tempdir().unwrap();
    let mut cam = camera(fault);
    let p = plan(&small_plan(4, &[3.5, 8.0, 22.0])).unwrap();
    let first = execute(&mut cam, &p, dir.path(), &opts);
    assert_eq!(first.is_err(), expect_error, "{first:?}");
    if expect_error {
        // The manifest never names a frame that is not on disk.
        if let Some(m) = CaptureManifest::read(dir.path()).unwrap() {
            for f in &m.manifest.frames {
                assert!(dir.path().join(&f.file).exists(), "{} missing", f.file);
            }
            assert_eq!(m.capture.status, CaptureStatus::InProgress);
        }
        recover(&mut cam);
    }
    let r = match first {
        Ok(r) => r,
        Err(_) => execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).unwrap(),
    };
    assert_eq!(r.status, CaptureStatus::Complete);
    assert_stack_matches_plan(dir.path(), &p, 4);
    (cam, r)
}

#[test]
fn disconnect_at_any_frame_then_resume_loses_and_duplicates_nothing() {
    // A handful of "random" frames from a fixed LCG, plus the ends.
    let mut x = 12345u64;
    let mut frames = vec![0usize, 11];
    for _ in 0..3 {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        frames.push((x >> 33) as usize % 12);
    }
    for i in frames {
        let (cam, r) = fault_then_resume(
            |c| c.faults.disconnect_at_frame = Some(i),
            ExecuteOptions::default(),
            |c| c.reconnect(),
            true,
        );
        assert_eq!(cam.frames_taken(), 12, "disconnect at {i}");
        assert_eq!(r.frames_skipped, i);
        assert_eq!(r.frames_shot, 12 - i);
    }
}

#[test]
fn card_full_then_resume() {
    let (cam, _) = fault_then_resume(
        |c| c.faults.card_full_at_frame = Some(7),
        ExecuteOptions::default(),
        |c| c.free_card(),
        true,
    );
    assert_eq!(cam.frames_taken(), 12);
}

#[test]
fn power_loss_between_frame_and_manifest_reshoots_that_frame() {
    let (cam, r) = fault_then_resume(
        |_| {},
        ExecuteOptions {
            power_loss_after_frame: Some(5),
            ..ExecuteOptions::default()
        },
        |_| {},
        true,
    );
    // Frame 5 was on disk but not in the manifest: shot again, once more in total.
    assert_eq!(cam.frames_taken(), 13);
    assert_eq!(r.frames_skipped, 5);
}

#[test]
fn busy_is_retried() {
    let (cam, r) = fault_then_resume(
        |c| {
            c.faults.busy_at_frame = Some((2, 3));
            c.faults.busy_on_aperture = 1;
        },
        ExecuteOptions::default(),
        |_| {},
        false,
    );
    assert_eq!(cam.frames_taken(), 12);
    // 3 at the release + one per aperture change (every frame changes it).
    assert_eq!(r.retries, 3 + 12);
    // Busy forever is an error that names the action.
    let dir = tempfile::tempdir().unwrap();
    let mut cam = camera(|c| c.faults.busy_at_frame = Some((0, 1000)));
    let p = plan(&small_plan(2, &[3.5])).unwrap();
    let e = execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("capture f00_a00.jpg") && msg.contains("busy"),
        "{msg}"
    );
}

#[test]
fn early_end_stop_ends_cleanly_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    // Step size 2 moves 11 units: steps at 0, 11, 22, 33; the 5th (44) is past the stop.
    let mut cam = camera(|c| c.faults.end_stop_at_units = Some(40));
    let p = plan(&small_plan(8, &[3.5, 11.0])).unwrap();
    let r = execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).unwrap();
    assert_eq!(r.status, CaptureStatus::EndStop);
    assert_eq!(r.focus_steps_shot, 4);
    assert!(r.message.contains("4 of 8"), "{}", r.message);
    assert_stack_matches_plan(dir.path(), &p, 4);
    let m = CaptureManifest::read(dir.path()).unwrap().unwrap();
    assert_eq!(m.capture.status, CaptureStatus::EndStop);
    assert_eq!(m.capture.focus_steps_shot, 4);
    let text = std::fs::read_to_string(dir.path().join("bracket.json")).unwrap();
    assert!(text.contains("\"end_stop\""));
}

#[test]
fn until_hyperfocal_stops_there() {
    let dir = tempfile::tempdir().unwrap();
    let mut cam = camera(|_| {});
    let c = PlanConfig {
        focus: FocusRange::UntilHyperfocal { max_steps: 100 },
        step_size: 3,
        apertures: ApertureSpec::List(vec![3.5, 16.0]),
        ..PlanConfig::default()
    };
    let p = plan(&c).unwrap();
    let r = execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).unwrap();
    assert_eq!(r.status, CaptureStatus::Hyperfocal);
    assert_eq!(r.focus_steps_shot, p.steps.len());
    let stack = dualbracket_io::Stack::open(dir.path()).unwrap();
    let d = stack.focus_distances_m.unwrap();
    assert!(*d.last().unwrap() >= p.hyperfocal_m - 0.01);
    assert!(d[d.len() - 2] < p.hyperfocal_m);
    // Without a calibration the plan is an upper bound; the camera's report stops it.
    let dir2 = tempfile::tempdir().unwrap();
    let mut c2 = c.clone();
    c2.lens.dioptres_per_call = [None; 3];
    let p2 = plan(&c2).unwrap();
    assert_eq!(p2.steps.len(), 100);
    let mut cam2 = camera(|_| {});
    let r2 = execute(&mut cam2, &p2, dir2.path(), &ExecuteOptions::default()).unwrap();
    assert_eq!(r2.status, CaptureStatus::Hyperfocal);
    assert_eq!(r2.focus_steps_shot, p.steps.len());
}

#[test]
fn preconditions_give_the_body_errors() {
    let p = plan(&small_plan(2, &[3.5])).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut cam = camera(|c| {
        c.body.mode = "M".into();
        c.body.af_switch = false;
    });
    let e = execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).unwrap_err();
    match &e {
        CaptureError::Precondition { problems, .. } => {
            assert_eq!(problems.len(), 2);
            assert!(problems[0].contains("M mode") && problems[0].contains("Av"));
            assert!(problems[1].contains("MF"));
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(cam.frames_taken(), 0);
    // Live View off is fixed by the executor; focus moves without it are refused.
    let mut cam = camera(|c| c.body.live_view = false);
    assert_eq!(
        cam.move_focus(FocusDirection::Far, 1, 1),
        Err(CameraError::NotInLiveView)
    );
    execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).unwrap();
    assert!(cam.trace.iter().any(|t| t == "lv.start"));
    let mut cam = camera(|c| {
        c.body.live_view = true;
        c.body.af_switch = false;
    });
    assert_eq!(
        cam.move_focus(FocusDirection::Far, 1, 1),
        Err(CameraError::LensInManualFocus)
    );
    assert!(matches!(
        cam.set_aperture(2.0),
        Err(CameraError::ApertureOutOfRange { .. })
    ));
    assert_eq!(cam.set_aperture(5.4), Ok(5.6));
}

fn truth_units(dir: &Path) -> Vec<u32> {
    let m = CaptureManifest::read(dir).unwrap().unwrap();
    m.capture
        .steps
        .iter()
        .map(|s| s.truth.unwrap().motor_units)
        .collect()
}

#[test]
fn backlash_is_taken_up_when_the_profile_knows_it() {
    let p_with = {
        let mut c = small_plan(3, &[3.5]);
        c.lens.backlash_calls = 1;
        plan(&c).unwrap()
    };
    let p_without = plan(&small_plan(3, &[3.5])).unwrap();
    let lash = |c: &mut SimCameraConfig| c.lens.backlash_units = 11;
    let d1 = tempfile::tempdir().unwrap();
    execute(
        &mut camera(lash),
        &p_with,
        d1.path(),
        &ExecuteOptions::default(),
    )
    .unwrap();
    assert_eq!(truth_units(d1.path()), vec![0, 11, 22]);
    let d2 = tempfile::tempdir().unwrap();
    execute(
        &mut camera(lash),
        &p_without,
        d2.path(),
        &ExecuteOptions::default(),
    )
    .unwrap();
    // Without take-up the first step is swallowed: two frames at the same focus.
    assert_eq!(truth_units(d2.path()), vec![0, 0, 11]);
}

#[test]
fn reversed_motor_is_driven_through_the_profile() {
    let dir = tempfile::tempdir().unwrap();
    let mut cam = camera(|c| c.lens.reversed = true);
    let mut c = small_plan(3, &[3.5]);
    c.lens = lens_profile(&cam.config.lens);
    let p = plan(&c).unwrap();
    execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).unwrap();
    assert_eq!(truth_units(dir.path()), vec![0, 11, 22]);
    assert_eq!(cam.motor_units(), 0);
}

#[test]
fn coarse_reports_are_fitted_and_missing_ones_use_the_calibration() {
    let p = plan(&small_plan(6, &[3.5])).unwrap();
    let d = tempfile::tempdir().unwrap();
    let mut cam = camera(|c| c.lens.report = FocusReport::Coarse);
    execute(&mut cam, &p, d.path(), &ExecuteOptions::default()).unwrap();
    let m = CaptureManifest::read(d.path()).unwrap().unwrap();
    let reports: Vec<f64> = m
        .capture
        .steps
        .iter()
        .map(|s| s.reported_focus_distance_m.unwrap())
        .collect();
    assert!(reports.windows(2).any(|w| w[0] == w[1]), "{reports:?}");
    let fitted = manifest_focus_distances(&p, &m.capture.steps);
    for (s, f) in m.capture.steps.iter().zip(&fitted) {
        let truth = s.truth.unwrap().focus_distance_m;
        assert!((f.unwrap() / truth - 1.0).abs() < 0.1, "{f:?} vs {truth}");
    }
    dualbracket_io::Stack::open(d.path()).unwrap();
    let d2 = tempfile::tempdir().unwrap();
    let mut cam = camera(|c| c.lens.report = FocusReport::Missing);
    execute(&mut cam, &p, d2.path(), &ExecuteOptions::default()).unwrap();
    let s = dualbracket_io::Stack::open(d2.path()).unwrap();
    let got = s.focus_distances_m.unwrap();
    for (g, st) in got.iter().zip(&p.steps) {
        assert!((g - st.expected_focus_distance_m.unwrap()).abs() < 1e-9);
    }
}

#[test]
fn resume_refuses_another_plan() {
    let dir = tempfile::tempdir().unwrap();
    let mut cam = camera(|c| c.faults.disconnect_at_frame = Some(1));
    let p = plan(&small_plan(2, &[3.5, 8.0])).unwrap();
    assert!(execute(&mut cam, &p, dir.path(), &ExecuteOptions::default()).is_err());
    cam.reconnect();
    let other = plan(&small_plan(3, &[3.5, 8.0])).unwrap();
    let e = execute(&mut cam, &other, dir.path(), &ExecuteOptions::default()).unwrap_err();
    assert!(matches!(e, CaptureError::Resume { .. }), "{e}");
}

#[test]
fn command_dry_run_and_sim_capture() {
    let args = CaptureArgs {
        dry_run: true,
        apertures: "half".into(),
        ..CaptureArgs::default()
    };
    let out = run_capture_command(&args).unwrap();
    assert!(out.report.is_none());
    assert!(out.text.contains("3.5 5.6 9 14 22"), "{}", out.text);
    let dir = tempfile::tempdir().unwrap();
    let args = CaptureArgs {
        out: Some(dir.path().to_path_buf()),
        focus_steps: Some(3),
        apertures: "3.5,f/11".into(),
        width: 48,
        height: 32,
        settle_s: 0.2,
        ..CaptureArgs::default()
    };
    let out = run_capture_command(&args).unwrap();
    assert_eq!(out.report.unwrap().frames_shot, 6);
    dualbracket_io::Stack::open(dir.path()).unwrap();
    let bad = CaptureArgs {
        apertures: "3.5,wide".into(),
        dry_run: true,
        ..CaptureArgs::default()
    };
    assert!(run_capture_command(&bad).is_err());
    let gp = CaptureArgs {
        camera: CameraKind::Gphoto2,
        out: Some(dir.path().join("g")),
        ..CaptureArgs::default()
    };
    let err = run_capture_command(&gp).unwrap_err().to_string();
    // Without the feature the message says how to build it; with it, no camera is found.
    #[cfg(not(feature = "gphoto2"))]
    assert!(err.contains("--features gphoto2"), "{err}");
    assert!(!err.is_empty());
}
