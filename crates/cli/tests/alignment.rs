//! Focus-breathing registration against the simulator's known magnification: the dual
//! method must recover each focus step's scale to within 0.05 %, and registering must make
//! depth better than not registering (the thesis's own alignment made it worse).

use dualbracket_core::{estimate_depth, DepthParams, DualParams, NoProgress};
use dualbracket_io::Stack;

/// A simulated 360×240 dual bracketing (12 focus steps × 3 apertures, breathing) written to
/// `dir`, opened.
fn breathing_stack(dir: &std::path::Path) -> Stack {
    let mut config = dualbracket_sim::SimConfig::default();
    config.camera.width = 360;
    config.camera.height = 240;
    config.bracket.n_focus = 12;
    config.bracket.f_numbers = dualbracket_sim::canon_f_numbers(3);
    dualbracket_sim::write_stack(dir, &config, None).unwrap();
    Stack::open(dir).unwrap()
}

#[test]
fn recovers_the_simulated_magnification_and_improves_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("stack");
    let stack = breathing_stack(&dir);
    let truth = stack
        .ground_truth
        .as_ref()
        .unwrap()
        .magnification
        .clone()
        .unwrap();
    let gt_index = dualbracket_io::decode::read_tiff_f32(&dir.join("gt_focus_index.tiff")).unwrap();

    let aligned = estimate_depth(&stack, &DepthParams::default(), &NoProgress).unwrap();
    let scales = aligned.alignment.as_ref().unwrap();
    let worst = scales
        .iter()
        .zip(&truth)
        .map(|(s, t)| (s.scale / t - 1.0).abs())
        .fold(0f64, f64::max);
    eprintln!(
        "largest relative scale error {:.5} % over {} steps (breathing {:.2} %)",
        100.0 * worst,
        truth.len(),
        100.0 * (1.0 - truth[truth.len() - 1])
    );
    assert!(worst < 5e-4, "scale error {worst}");

    let unaligned = estimate_depth(
        &stack,
        &DepthParams {
            dual: DualParams {
                align: false,
                ..DualParams::default()
            },
            ..DepthParams::default()
        },
        &NoProgress,
    )
    .unwrap();
    let mae = |r: &dualbracket_core::DepthResult| {
        dualbracket_core::metrics::step_metrics(&r.focus_index, &gt_index, None, 0).mae_steps
    };
    let (a, u) = (mae(&aligned), mae(&unaligned));
    eprintln!("mae with alignment {a:.3} steps, without {u:.3}");
    assert!(a < u, "alignment must improve depth: {a} vs {u}");
}

/// Following the focus curves on a coarser grid (DepthParams::measure_stride) while the
/// breathing is registered, both for a dual bracketing and for its widest aperture alone as
/// a plain stack (at f/22 alone nearly every pixel is unreliable, and filled): the grid's
/// warps put each block where the frame's own warp puts its pixels, every pixel of a block
/// takes the block's source frame and credibility, and depth stays within 0.05 steps of the
/// full grid's at stride 2 and within three times its error at stride 3, though this small
/// frame's window (r = 2) is the narrowest there is. (With
/// the grid's measures left unwarped the dual mean error is 0.239 steps against 0.170.)
#[test]
fn a_coarser_measure_grid_keeps_depth_under_breathing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("stack");
    let stack = breathing_stack(&dir);
    let gt_index = dualbracket_io::decode::read_tiff_f32(&dir.join("gt_focus_index.tiff")).unwrap();
    let plain = dualbracket_core::Subset {
        inner: &stack,
        focus: (0..stack.n_focus).collect(),
        apertures: vec![0],
    };
    let sources: [(&str, &dyn dualbracket_core::FrameSource); 2] =
        [("dual", &stack), ("plain", &plain)];
    for (what, source) in sources {
        let run = |stride| {
            let params = DepthParams {
                dual: DualParams {
                    measure_stride: Some(stride),
                    ..DualParams::default()
                },
                ..DepthParams::default()
            };
            estimate_depth(source, &params, &NoProgress).unwrap()
        };
        let mae = |r: &dualbracket_core::DepthResult| {
            dualbracket_core::metrics::step_metrics(&r.focus_index, &gt_index, None, 0).mae_steps
        };
        let full = run(1);
        assert!(full.alignment_px.unwrap() >= dualbracket_core::MIN_ALIGN_PX);
        for stride in [2usize, 3] {
            let coarse = run(stride);
            let (f, c) = (mae(&full), mae(&coarse));
            eprintln!("{what}: mae on every pixel {f:.3} steps, at stride {stride} {c:.3}");
            // Blocks of 3 × 3 against a window of radius 2 (a grid the default uses only
            // from a radius of 24) cost Tenengrad more than the squared Laplacian: its
            // response is itself 3 × 3 wide.
            let bound = if stride == 2 { f + 0.05 } else { 3.0 * f };
            assert!(c < bound, "{what}, stride {stride}: {c} against {f}");
            let w = coarse.width;
            for (i, &src) in coarse.source_frame.iter().enumerate() {
                let (x, y) = (i % w, i / w);
                let corner = (y / stride * stride) * w + x / stride * stride;
                assert_eq!(
                    src, coarse.source_frame[corner],
                    "{what} s {stride} ({x}, {y})"
                );
                assert_eq!(
                    coarse.credibility.data[i].to_bits(),
                    coarse.credibility.data[corner].to_bits()
                );
            }
        }
    }
}

/// Holding focus steps' frames past their step (`DepthParams::held_steps_budget`: none, one
/// step, four) and gathering the all-in-focus colour and luma only where a pixel's source
/// still is one of the held step's frames gives what gathering at every new peak gives, bit
/// for bit, with the steps warped against breathing, on the full grid and a coarser one; and
/// so does a source without codes (each step's lumas held as planes rather than as codes).
#[test]
fn held_steps_gather_what_every_new_peak_gathers() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("stack");
    let stack = breathing_stack(&dir);
    let (w, h) = (stack.width, stack.height);
    let one_step = ((stack.n_apertures - 1) * 4 + 3) * w * h;
    for stride in [1usize, 2] {
        let run_on = |source: &dyn dualbracket_core::FrameSource, budget| {
            let params = DepthParams {
                dual: DualParams {
                    measure_stride: Some(stride),
                    held_steps_budget: budget,
                    ..DualParams::default()
                },
                ..DepthParams::default()
            };
            estimate_depth(source, &params, &NoProgress).unwrap()
        };
        let run = |budget| run_on(&stack, budget);
        let every = run(0);
        assert!(every.alignment_px.unwrap() >= dualbracket_core::MIN_ALIGN_PX);
        // The sources spread over the steps and apertures, so that gathers overlap.
        let mut frames = every.source_frame.clone();
        frames.sort_unstable();
        frames.dedup();
        assert!(
            frames.len() >= 12,
            "stride {stride}: {} source frames",
            frames.len()
        );
        // The stack with its luma as planes only: each frame's luma converted from its codes
        // at once, as a source without codes hands it over.
        let planes = run_on(&dualbracket_core::testing::planes_only(&stack), one_step);
        for (label, held) in [
            ("one step held", run(one_step)),
            ("four steps held", run(usize::MAX)),
            ("planes, one step held", planes),
        ] {
            let what = format!("stride {stride}, {label}");
            assert_eq!(every.source_frame, held.source_frame, "{what}");
            assert!(
                every.all_in_focus.data == held.all_in_focus.data,
                "{what}: colour"
            );
            let bits = |p: &dualbracket_core::Plane| {
                p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            };
            assert_eq!(bits(&every.focus_index), bits(&held.focus_index), "{what}");
        }
    }
}

/// A plain focus stack (8 steps, one aperture) rendered with `breathing` and copied into a
/// folder without its manifest, its files named so that the file order is `far_to_near` or
/// not; opened as a user's folder of frames is.
fn unlabelled_plain_stack(root: &std::path::Path, breathing: f64, far_to_near: bool) -> Stack {
    let mut config = dualbracket_sim::SimConfig::default();
    config.camera.width = 360;
    config.camera.height = 240;
    config.bracket.n_focus = 8;
    config.bracket.f_numbers = vec![8.0];
    config.effects.breathing_factor = breathing;
    let rendered = root.join("rendered");
    dualbracket_sim::write_stack(&rendered, &config, None).unwrap();
    let plain = root.join("plain");
    std::fs::create_dir_all(&plain).unwrap();
    for k in 0..8 {
        let position = if far_to_near { 7 - k } else { k };
        std::fs::copy(
            rendered.join(format!("f{k:02}_a00.jpg")),
            plain.join(format!("img_{position:02}.jpg")),
        )
        .unwrap();
    }
    Stack::open(&plain).unwrap()
}

#[test]
fn an_unlabelled_stack_is_ordered_by_its_focus_breathing() {
    for far_to_near in [true, false] {
        let tmp = tempfile::tempdir().unwrap();
        let stack = unlabelled_plain_stack(tmp.path(), 1.0, far_to_near);
        let said = stack.assumptions.join("\n");
        // Focus index 0 is the nearest step, the rendered f00, whatever the file order.
        let nearest = if far_to_near {
            "img_07.jpg"
        } else {
            "img_00.jpg"
        };
        assert_eq!(stack.frame(0, 0).unwrap().entry.file, nearest, "{said}");
        let expected = if far_to_near {
            "shot far → near: focus order reversed"
        } else {
            "shot near → far: file order kept"
        };
        assert!(said.contains(expected), "{said}");
    }
}

#[test]
fn an_unlabelled_stack_without_breathing_keeps_its_file_order_and_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    let stack = unlabelled_plain_stack(tmp.path(), 0.0, true);
    let said = stack.assumptions.join("\n");
    assert_eq!(
        stack.frame(0, 0).unwrap().entry.file,
        "img_00.jpg",
        "{said}"
    );
    assert!(
        said.contains("no focus breathing to tell the order by"),
        "{said}"
    );
}
