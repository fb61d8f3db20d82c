//! Focus-breathing registration against the simulator's known magnification: the dual
//! method must recover each focus step's scale to within 0.05 %, and registering must make
//! depth better than not registering (the thesis's own alignment made it worse).

use dualbracket_core::{estimate_depth, DepthParams, NoProgress};
use dualbracket_io::Stack;

#[test]
fn recovers_the_simulated_magnification_and_improves_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("stack");
    let mut config = dualbracket_sim::SimConfig::default();
    config.camera.width = 360;
    config.camera.height = 240;
    config.bracket.n_focus = 12;
    config.bracket.f_numbers = dualbracket_sim::canon_f_numbers(3);
    dualbracket_sim::write_stack(&dir, &config, None).unwrap();
    let stack = Stack::open(&dir).unwrap();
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
            align: false,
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
