//! What `depth` writes for people (issue 6) against known answers: the valid-range mask on a
//! scene that reaches past both ends of the bracketing, the source-frame map against the
//! frames themselves, the point cloud and mesh read back by independent readers, and
//! `dualbracket view`.

mod common;

use common::*;
use dualbracket_core::{
    estimate_depth, luma_with_chroma, DepthParams, LoadRequest, Method, NoProgress, BEYOND,
    IN_RANGE, NEARER,
};
use dualbracket_io::Stack;
use dualbracket_sim::{SceneKind, SimConfig};

fn steps_config(near_m: f64, far_m: f64) -> SimConfig {
    let mut c = SimConfig {
        scene: SceneKind::Steps,
        ..SimConfig::default()
    };
    // A 50 mm lens: at 18 mm one focus step of this short range blurs by a tenth of a pixel.
    c.camera.focal_length_mm = 50.0;
    c.camera.width = 240;
    c.camera.height = 160;
    c.bracket.n_focus = 9;
    c.bracket.near_focus_m = near_m;
    c.bracket.far_focus_m = Some(far_m);
    c.bracket.f_numbers = dualbracket_sim::canon_f_numbers(3);
    c
}

fn truth_depth(stack: &Stack) -> Vec<f32> {
    let name = stack
        .ground_truth
        .as_ref()
        .and_then(|g| g.depth_m.clone())
        .expect("simulated stacks carry a depth ground truth");
    read_f32_tiff(&stack.dir.join(name)).2
}

#[test]
fn range_mask_marks_depth_nearer_than_the_nearest_focus_and_beyond_the_last() {
    // Bands at 0.55, 0.9 and 1.5 m in view of the 50 mm lens; the bracketing covers 0.7..1.2 m.
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("stack");
    dualbracket_sim::write_stack(&dir, &steps_config(0.7, 1.2), None).unwrap();
    let stack = Stack::open(&dir).unwrap();
    let r = estimate_depth(&stack, &DepthParams::default(), &NoProgress).unwrap();
    let truth = truth_depth(&stack);
    let depth_m = r.depth_m.as_ref().expect("focus distances are known");
    let share = |pred: &dyn Fn(f32) -> bool, class: u8| {
        let idx: Vec<usize> = (0..truth.len()).filter(|&i| pred(truth[i])).collect();
        assert!(!idx.is_empty());
        idx.iter().filter(|&&i| r.range[i] == class).count() as f64 / idx.len() as f64
    };
    let near = share(&|z| z < 0.6, NEARER);
    let far = share(&|z| z > 1.4, BEYOND);
    let inside = share(&|z| (0.8..=1.0).contains(&z), IN_RANGE);
    eprintln!("nearer {near:.3}, beyond {far:.3}, in range {inside:.3}");
    assert!(
        near >= 0.8,
        "only {near:.3} of the 0.55 m band is marked nearer"
    );
    assert!(
        far >= 0.8,
        "only {far:.3} of the 1.5 m band is marked beyond"
    );
    assert!(inside >= 0.98, "{inside:.3} of the 0.9 m band is in range");
    // Marked, not clamped: no metric value out of range.
    for (i, &c) in r.range.iter().enumerate() {
        assert_eq!(c != IN_RANGE, depth_m.data[i].is_nan(), "pixel {i}");
    }
}

#[test]
fn source_frame_map_names_the_frame_each_all_in_focus_pixel_came_from() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("stack");
    let mut c = steps_config(0.3, 3.0);
    c.effects.breathing_factor = 0.0;
    c.effects.lossless = true;
    dualbracket_sim::write_stack(&dir, &c, None).unwrap();
    let stack = Stack::open(&dir).unwrap();
    let truth_index = {
        let name = stack
            .ground_truth
            .as_ref()
            .unwrap()
            .focus_index
            .clone()
            .unwrap();
        read_f32_tiff(&stack.dir.join(name)).2
    };
    for params in [DepthParams::thesis(), DepthParams::default()] {
        let r = estimate_depth(&stack, &params, &NoProgress).unwrap();
        let m = r.n_apertures;
        let (frames, lumas): (Vec<_>, Vec<_>) = (0..r.n_focus * m)
            .map(|id| {
                let fr = stack
                    .load_frame(id / m, id % m, LoadRequest::new(true))
                    .unwrap();
                (fr.rgb.unwrap(), fr.luma.into_plane())
            })
            .unzip();
        let mut near_truth = 0;
        for i in 0..r.width * r.height {
            let id = r.source_frame[i] as usize;
            assert!(id < r.n_focus * m);
            let rgb =
                |id: usize| -> [u8; 3] { frames[id].data[3 * i..3 * i + 3].try_into().unwrap() };
            let expected = match params.method {
                // The thesis: exactly that frame's pixel.
                Method::Thesis => rgb(id),
                // The dual method: that frame's normalised luma, with the chroma of the same
                // step's narrowest aperture (no breathing here, so no resampling).
                Method::Dual => {
                    let narrow = id / m * m + m - 1;
                    let f = &r.exposure_factors;
                    luma_with_chroma(lumas[id].data[i] * f[id], rgb(narrow), f[narrow])
                }
            };
            assert_eq!(
                &r.all_in_focus.data[3 * i..3 * i + 3],
                &expected,
                "{:?} pixel {i}",
                params.method
            );
            if ((id / m) as f32 - truth_index[i]).abs() <= 1.0 {
                near_truth += 1;
            }
        }
        let share = near_truth as f64 / (r.width * r.height) as f64;
        eprintln!(
            "{:?}: source step within 1 of the truth at {share:.3}",
            params.method
        );
        assert!(share > 0.7, "{:?}: {share:.3}", params.method);
    }
}

#[test]
fn point_cloud_and_mesh_read_back_with_independent_readers() {
    let tmp = tempfile::tempdir().unwrap();
    let stack = tmp.path().join("stack");
    let out = tmp.path().join("out");
    simulate_small("desk", &stack, (240, 160), (9, 3));
    let stdout = run(&["depth", s(&stack), "--out", s(&out)]);
    assert!(stdout.status.success());
    let (w, h, depth) = read_f32_tiff(&out.join("depth_m.tiff"));
    let valid: Vec<usize> = (0..w * h)
        .filter(|&i| depth[i].is_finite() && depth[i] > 0.0)
        .collect();

    // PLY through ply-rs-bw: one point per valid pixel, z = −depth, colour = all-in-focus.
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::{DefaultElement, Property};
    let mut f = std::io::BufReader::new(std::fs::File::open(out.join("point_cloud.ply")).unwrap());
    let ply = Parser::<DefaultElement>::new().read_ply(&mut f).unwrap();
    let vertices = &ply.payload["vertex"];
    assert_eq!(vertices.len(), valid.len());
    let get = |v: &DefaultElement, k: &str| match v[k] {
        Property::Float(x) => x,
        _ => panic!("{k} is not a float"),
    };
    for (n, &i) in valid.iter().enumerate().step_by(997) {
        let z = get(&vertices[n], "z");
        assert!(
            (z + depth[i]).abs() < 1e-4 * depth[i],
            "point {n}: z {z} vs depth {}",
            depth[i]
        );
    }

    // GLB through the gltf crate: valid, triangulated over most of the grid.
    let bytes = std::fs::read(out.join("mesh.glb")).unwrap();
    let (doc, buffers, _) = gltf::import_slice(&bytes).unwrap();
    let mesh = doc.meshes().next().expect("a mesh");
    let prim = mesh.primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let tris = reader.read_indices().unwrap().into_u32().count() / 3;
    let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    assert!(
        positions.iter().all(|p| p[2] < 0.0),
        "every vertex in front of the camera"
    );
    let cells = (w - 1) * (h - 1) * 2;
    eprintln!(
        "mesh: {} vertices, {tris} triangles of at most {cells}",
        positions.len()
    );
    assert!(tris as f64 > 0.5 * cells as f64, "{tris} triangles");
}

#[test]
fn view_prints_the_report_location_or_says_what_is_missing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = run(&["view", s(tmp.path()), "--print"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("report.html") && err.contains(s(tmp.path())),
        "{err}"
    );
    std::fs::write(tmp.path().join("report.html"), "<!doctype html>").unwrap();
    let ok = run_ok(&["view", s(tmp.path()), "--print"]);
    let url = String::from_utf8_lossy(&ok.stdout);
    assert!(
        url.trim().starts_with("file://") && url.trim().ends_with("report.html"),
        "{url}"
    );
}
