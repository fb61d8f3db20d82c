//! The 3D exports read back by independent readers: `ply-rs-bw` for the PLY point cloud and
//! the `gltf` crate (validation, GLB import) for the mesh.

use std::path::Path;

use dualbracket_io::export::{srgb_to_linear, write_glb_mesh, write_ply_point_cloud, Intrinsics};
use dualbracket_io::IoError;
use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{DefaultElement, Property};

/// One PLY vertex as read back.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PlyPoint {
    p: [f32; 3],
    rgb: [u8; 3],
}

/// Parses a PLY with ply-rs-bw; returns the header length (bytes up to and including
/// `end_header\n`) and the vertices.
fn read_ply(path: &Path) -> (usize, Vec<PlyPoint>) {
    let bytes = std::fs::read(path).unwrap();
    let marker = b"end_header\n";
    let header_len = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .expect("end_header")
        + marker.len();
    let parser = Parser::<DefaultElement>::new();
    let ply = parser
        .read_ply(&mut bytes.as_slice())
        .expect("ply-rs-bw parses");
    assert_eq!(
        ply.header.encoding,
        ply_rs_bw::ply::Encoding::BinaryLittleEndian
    );
    let vertex_def = &ply.header.elements["vertex"];
    let names: Vec<&str> = vertex_def.properties.keys().map(|s| s.as_str()).collect();
    assert_eq!(names, ["x", "y", "z", "red", "green", "blue"]);
    let f = |e: &DefaultElement, k: &str| match e[k] {
        Property::Float(v) => v,
        ref other => panic!("{k} is {other:?}, expected float"),
    };
    let u = |e: &DefaultElement, k: &str| match e[k] {
        Property::UChar(v) => v,
        ref other => panic!("{k} is {other:?}, expected uchar"),
    };
    let points = ply
        .payload
        .get("vertex")
        .map(|v| {
            v.iter()
                .map(|e| PlyPoint {
                    p: [f(e, "x"), f(e, "y"), f(e, "z")],
                    rgb: [u(e, "red"), u(e, "green"), u(e, "blue")],
                })
                .collect()
        })
        .unwrap_or_default();
    (header_len, points)
}

/// The back-projection formula of the module documentation, computed here independently.
fn expected_point(k: &Intrinsics, x: usize, y: usize, z: f32) -> [f32; 3] {
    let z = z as f64;
    [
        ((x as f64 + 0.5 - k.cx) * z / k.fx) as f32,
        (-(y as f64 + 0.5 - k.cy) * z / k.fy) as f32,
        -(z as f32),
    ]
}

/// A colour per pixel that differs between neighbours.
fn test_rgb(width: usize, height: usize) -> Vec<u8> {
    let mut rgb = Vec::with_capacity(width * height * 3);
    for y in 0..height {
        for x in 0..width {
            rgb.extend_from_slice(&[
                (x * 37 % 256) as u8,
                (y * 59 % 256) as u8,
                ((x * 13 + y * 7) % 256) as u8,
            ]);
        }
    }
    rgb
}

fn test_intrinsics(width: usize, height: usize) -> Intrinsics {
    // An 18 mm lens on a 22.3 mm wide APS-C sensor.
    Intrinsics::from_focal_length(0.018, Some(0.0223), width, height).unwrap()
}

fn linear_to_srgb_byte(l: f32) -> u8 {
    let l = l as f64;
    let c = if l <= 0.0031308 {
        12.92 * l
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    };
    (c * 255.0).round().clamp(0.0, 255.0) as u8
}

struct Mesh {
    positions: Vec<[f32; 3]>,
    colours: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    indices: Vec<u32>,
    accessor_min: Vec<f32>,
    accessor_max: Vec<f32>,
}

/// Validates the GLB with the gltf crate (`Gltf::from_slice` and `import_slice`) and reads its
/// one mesh; `None` when the file holds no mesh.
fn read_glb(path: &Path) -> Option<Mesh> {
    let bytes = std::fs::read(path).unwrap();
    // The GLB container: header length = file length, chunks 4-byte aligned.
    assert_eq!(&bytes[0..4], b"glTF");
    assert_eq!(u32::from_le_bytes(bytes[4..8].try_into().unwrap()), 2);
    assert_eq!(
        u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
        bytes.len()
    );
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    assert_eq!(json_len % 4, 0);
    if bytes.len() > 20 + json_len {
        let bin_len =
            u32::from_le_bytes(bytes[20 + json_len..24 + json_len].try_into().unwrap()) as usize;
        assert_eq!(bin_len % 4, 0);
        assert_eq!(20 + json_len + 8 + bin_len, bytes.len());
    }
    let glb = gltf::Glb::from_slice(&bytes).expect("GLB container");
    assert_eq!(glb.json.len() % 4, 0);

    let gltf = gltf::Gltf::from_slice(&bytes).expect("gltf validates the file");
    let (doc, buffers, _images) = gltf::import_slice(&bytes).expect("gltf imports the GLB");
    assert_eq!(gltf.document.meshes().count(), doc.meshes().count());
    assert_eq!(doc.scenes().count(), 1);
    let mesh = doc.meshes().next()?;
    assert_eq!(mesh.primitives().count(), 1);
    let prim = mesh.primitives().next().unwrap();
    assert_eq!(prim.mode(), gltf::mesh::Mode::Triangles);
    let material = prim.material();
    assert!(material.unlit());
    assert!(material.double_sided());
    assert_eq!(material.pbr_metallic_roughness().metallic_factor(), 0.0);
    for view in doc.views() {
        assert_eq!(
            view.offset() % 4,
            0,
            "buffer view offsets are 4-byte aligned"
        );
    }
    let reader = prim.reader(|b| Some(buffers[b.index()].0.as_slice()));
    let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let colours: Vec<[f32; 3]> = reader.read_colors(0).unwrap().into_rgb_f32().collect();
    let uvs: Vec<[f32; 2]> = reader.read_tex_coords(0).unwrap().into_f32().collect();
    let indices: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
    let acc = prim.get(&gltf::Semantic::Positions).unwrap();
    let to_vec = |v: gltf::json::Value| -> Vec<f32> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    };
    let accessor_min = to_vec(acc.min().expect("POSITION min"));
    let accessor_max = to_vec(acc.max().expect("POSITION max"));
    let bb = prim.bounding_box();
    assert_eq!(bb.min.to_vec(), accessor_min);
    assert_eq!(bb.max.to_vec(), accessor_max);
    Some(Mesh {
        positions,
        colours,
        uvs,
        indices,
        accessor_min,
        accessor_max,
    })
}

fn min_max(points: &[[f32; 3]]) -> (Vec<f32>, Vec<f32>) {
    let mut lo = vec![f32::INFINITY; 3];
    let mut hi = vec![f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

#[test]
fn export_intrinsics_from_focal_length_and_fov() {
    let k = Intrinsics::from_focal_length(0.018, Some(0.0223), 720, 480).unwrap();
    assert!((k.fx - 0.018 * 720.0 / 0.0223).abs() < 1e-9);
    assert_eq!(k.fx, k.fy);
    assert_eq!((k.cx, k.cy), (360.0, 240.0));
    // Unknown sensor width: no silent assumption.
    assert_eq!(Intrinsics::from_focal_length(0.018, None, 720, 480), None);
    assert_eq!(
        Intrinsics::from_focal_length(0.0, Some(0.0223), 720, 480),
        None
    );
    assert_eq!(
        Intrinsics::from_focal_length(0.018, Some(-1.0), 720, 480),
        None
    );
    assert_eq!(
        Intrinsics::from_focal_length(f64::NAN, Some(0.0223), 720, 480),
        None
    );
    assert_eq!(
        Intrinsics::from_focal_length(0.018, Some(0.0223), 0, 480),
        None
    );
    // 90° horizontal field of view: fx = width / 2.
    let k90 = Intrinsics::from_fov(std::f64::consts::FRAC_PI_2, 720, 480).unwrap();
    assert!((k90.fx - 360.0).abs() < 1e-9);
    assert_eq!((k90.cx, k90.cy), (360.0, 240.0));
    // The field of view of the 18 mm / 22.3 mm pair gives the same intrinsics.
    let fov = 2.0 * (0.0223f64 / 2.0 / 0.018).atan();
    let kf = Intrinsics::from_fov(fov, 720, 480).unwrap();
    assert!((kf.fx - k.fx).abs() < 1e-9);
    for bad in [0.0, std::f64::consts::PI, -1.0, f64::INFINITY] {
        assert_eq!(Intrinsics::from_fov(bad, 720, 480), None);
    }
    // The principal point projects to the optical axis.
    let c = Intrinsics::centred(100.0, 4, 2);
    let p = c.back_project(1, 0, 3.0);
    assert!(
        (p[0] + 0.015).abs() < 1e-7 && (p[1] - 0.015).abs() < 1e-7,
        "{p:?}"
    );
    assert_eq!(p[2], -3.0);
}

#[test]
fn export_ply_plane_at_2m_back_projects_exactly() {
    let (w, h) = (8, 6);
    let k = test_intrinsics(w, h);
    let depth = vec![2.0f32; w * h];
    let rgb = test_rgb(w, h);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("points.ply");
    let n = write_ply_point_cloud(&path, &depth, w, h, &rgb, &k, 1).unwrap();
    assert_eq!(n, w * h);
    let (header_len, points) = read_ply(&path);
    assert_eq!(points.len(), w * h);
    assert_eq!(
        std::fs::metadata(&path).unwrap().len() as usize,
        header_len + 15 * n
    );
    // Row-major order; check chosen pixels and then all of them.
    for (x, y) in [(0, 0), (7, 5), (3, 2), (4, 3)] {
        let pt = points[y * w + x];
        assert_eq!(pt.p[2], -2.0);
        assert_eq!(pt.p, expected_point(&k, x, y, 2.0));
        assert_eq!(pt.rgb, rgb[3 * (y * w + x)..3 * (y * w + x) + 3]);
    }
    // Pixel (4, 3) lies half a pixel right of and below the centre: X > 0, Y < 0.
    let p = points[3 * w + 4].p;
    assert!(p[0] > 0.0 && p[1] < 0.0);
    assert!((p[0] as f64 - 0.5 * 2.0 / k.fx).abs() < 1e-7);
    for y in 0..h {
        for x in 0..w {
            let pt = points[y * w + x];
            assert_eq!(pt.p, expected_point(&k, x, y, 2.0));
            assert_eq!(pt.rgb, rgb[3 * (y * w + x)..3 * (y * w + x) + 3]);
        }
    }
    // Left pixels have negative X, top pixels positive Y (Y up).
    assert!(points[0].p[0] < 0.0 && points[0].p[1] > 0.0);
}

#[test]
fn export_ply_skips_invalid_pixels_and_respects_stride() {
    let (w, h) = (6, 5);
    let k = test_intrinsics(w, h);
    let mut depth: Vec<f32> = (0..w * h).map(|i| 1.0 + i as f32 * 0.01).collect();
    let invalid = [
        (0, 0, f32::NAN),
        (2, 0, f32::INFINITY),
        (1, 1, 0.0),
        (3, 2, -1.0),
        (5, 4, f32::NEG_INFINITY),
    ];
    for &(x, y, v) in &invalid {
        depth[y * w + x] = v;
    }
    let rgb = test_rgb(w, h);
    let dir = tempfile::tempdir().unwrap();

    let path = dir.path().join("all.ply");
    let n = write_ply_point_cloud(&path, &depth, w, h, &rgb, &k, 1).unwrap();
    assert_eq!(n, w * h - invalid.len());
    let (header_len, points) = read_ply(&path);
    let expected: Vec<PlyPoint> = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .filter(|&(x, y)| !invalid.iter().any(|&(ix, iy, _)| (ix, iy) == (x, y)))
        .map(|(x, y)| PlyPoint {
            p: expected_point(&k, x, y, depth[y * w + x]),
            rgb: rgb[3 * (y * w + x)..3 * (y * w + x) + 3]
                .try_into()
                .unwrap(),
        })
        .collect();
    assert_eq!(points, expected);
    assert!(points.iter().all(|p| p.p.iter().all(|c| c.is_finite())));
    assert_eq!(
        std::fs::metadata(&path).unwrap().len() as usize,
        header_len + 15 * n
    );

    // Stride 2: columns 0, 2, 4 and rows 0, 2, 4; (0, 0), (2, 0) are invalid, (3, 2) and
    // (5, 4) are not sampled.
    let path = dir.path().join("stride2.ply");
    let n = write_ply_point_cloud(&path, &depth, w, h, &rgb, &k, 2).unwrap();
    assert_eq!(n, 9 - 2);
    let (_, points) = read_ply(&path);
    assert_eq!(points.len(), 7);
    assert_eq!(points[0].p, expected_point(&k, 4, 0, depth[4]));
    assert_eq!(points[1].p, expected_point(&k, 0, 2, depth[2 * w]));
    assert_eq!(points[6].p, expected_point(&k, 4, 4, depth[4 * w + 4]));
}

#[test]
fn export_ply_all_invalid_is_a_valid_empty_file() {
    let (w, h) = (4, 3);
    let k = test_intrinsics(w, h);
    let depth = vec![f32::NAN; w * h];
    let rgb = vec![0u8; w * h * 3];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.ply");
    assert_eq!(
        write_ply_point_cloud(&path, &depth, w, h, &rgb, &k, 1).unwrap(),
        0
    );
    let (header_len, points) = read_ply(&path);
    assert!(points.is_empty());
    assert_eq!(std::fs::metadata(&path).unwrap().len() as usize, header_len);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("element vertex 0\n"));
}

#[test]
fn export_mismatched_inputs_are_refused_and_nothing_is_written() {
    let (w, h) = (4, 3);
    let k = test_intrinsics(w, h);
    let depth = vec![1.0f32; w * h];
    let rgb = vec![0u8; w * h * 3];
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("bad.ply");
    let glb = dir.path().join("bad.glb");
    let bad_k = Intrinsics { fx: 0.0, ..k };
    let nan_k = Intrinsics { cx: f64::NAN, ..k };
    // (depth, rgb, intrinsics, stride, what the message names)
    type Case<'a> = (&'a [f32], &'a [u8], Intrinsics, usize, &'a str);
    let cases: Vec<Case> = vec![
        (&depth[1..], &rgb, k, 1, "depth map has 11 values"),
        (&depth, &rgb[3..], k, 1, "colour image has 33 bytes"),
        (&depth, &rgb[..w * h], k, 1, "colour image has 12 bytes"),
        (&depth, &rgb, k, 0, "stride"),
        (&depth, &rgb, bad_k, 1, "intrinsics"),
        (&depth, &rgb, nan_k, 1, "intrinsics"),
    ];
    for (d, c, kk, s, needle) in cases {
        let e = write_ply_point_cloud(&ply, d, w, h, c, &kk, s).unwrap_err();
        assert!(matches!(e, IoError::Encode { .. }), "{e}");
        assert!(e.to_string().contains(needle), "{e}");
        assert!(e.to_string().contains("bad.ply"), "{e}");
        let e = write_glb_mesh(&glb, d, w, h, c, &kk, s, 0.05).unwrap_err();
        assert!(matches!(e, IoError::Encode { .. }), "{e}");
        assert!(e.to_string().contains(needle), "{e}");
    }
    for jump in [f32::NAN, -0.1] {
        let e = write_glb_mesh(&glb, &depth, w, h, &rgb, &k, 1, jump).unwrap_err();
        assert!(e.to_string().contains("max_rel_jump"), "{e}");
    }
    assert!(!ply.exists() && !glb.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn export_glb_plane_validates_and_round_trips() {
    let (w, h) = (9, 7);
    let k = test_intrinsics(w, h);
    let depth = vec![2.0f32; w * h];
    let rgb = test_rgb(w, h);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mesh.glb");
    let (v, t) = write_glb_mesh(&path, &depth, w, h, &rgb, &k, 1, 0.05).unwrap();
    assert_eq!(v, w * h);
    assert_eq!(t, 2 * (w - 1) * (h - 1));
    let mesh = read_glb(&path).expect("a mesh");
    assert_eq!(mesh.positions.len(), v);
    assert_eq!(mesh.indices.len(), 3 * t);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            assert_eq!(mesh.positions[i], expected_point(&k, x, y, 2.0));
            assert_eq!(mesh.positions[i][2], -2.0);
            let back: Vec<u8> = mesh.colours[i]
                .iter()
                .map(|&l| linear_to_srgb_byte(l))
                .collect();
            assert_eq!(back, rgb[3 * i..3 * i + 3], "colour of ({x}, {y})");
            assert_eq!(mesh.colours[i][0], srgb_to_linear(rgb[3 * i]));
            assert_eq!(
                mesh.uvs[i],
                [(x as f32 + 0.5) / w as f32, (y as f32 + 0.5) / h as f32]
            );
        }
    }
    let (lo, hi) = min_max(&mesh.positions);
    assert_eq!(mesh.accessor_min, lo);
    assert_eq!(mesh.accessor_max, hi);
    assert_eq!(lo[2], -2.0);
    assert_eq!(hi[2], -2.0);
    assert_eq!(lo[0], expected_point(&k, 0, 0, 2.0)[0]);
    assert_eq!(hi[1], expected_point(&k, 0, 0, 2.0)[1]);
    // Every triangle faces the camera (+Z normal, counter-clockwise seen from the origin).
    for tri in mesh.indices.chunks(3) {
        let [a, b, c] = [0, 1, 2].map(|j| mesh.positions[tri[j] as usize]);
        let e1 = [b[0] - a[0], b[1] - a[1]];
        let e2 = [c[0] - a[0], c[1] - a[1]];
        assert!(e1[0] * e2[1] - e1[1] * e2[0] > 0.0, "triangle {tri:?}");
    }
    // Each cell is covered by exactly two triangles: every interior edge is shared by two.
    let mut edges = std::collections::HashMap::new();
    for tri in mesh.indices.chunks(3) {
        for (p, q) in [(tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])] {
            *edges.entry((p.min(q), p.max(q))).or_insert(0) += 1;
        }
    }
    assert!(edges.values().all(|&n| n == 1 || n == 2));
    let boundary = edges.values().filter(|&&n| n == 1).count();
    assert_eq!(boundary, 2 * (w - 1) + 2 * (h - 1));
}

#[test]
fn export_glb_step_edge_is_cut_and_flat_regions_are_whole() {
    // Left half at 1 m, right half at 2 m: columns 0..5 and 5..10.
    let (w, h) = (10, 6);
    let k = test_intrinsics(w, h);
    let depth: Vec<f32> = (0..w * h)
        .map(|i| if i % w < 5 { 1.0 } else { 2.0 })
        .collect();
    let rgb = test_rgb(w, h);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("step.glb");
    let (v, t) = write_glb_mesh(&path, &depth, w, h, &rgb, &k, 1, 0.05).unwrap();
    // Cells 0..4 (left) and 5..9 (right) of each of the 5 cell rows survive; the 5 cells
    // spanning columns 4–5 are cut. Every vertex is still used.
    assert_eq!(t, 2 * (4 + 4) * (h - 1));
    assert_eq!(v, w * h);
    let mesh = read_glb(&path).unwrap();
    assert_eq!(mesh.indices.len(), 3 * t);
    for tri in mesh.indices.chunks(3) {
        let zs: Vec<f32> = tri.iter().map(|&i| mesh.positions[i as usize][2]).collect();
        assert!(
            zs.iter().all(|&z| z == zs[0]),
            "triangle {tri:?} spans the edge: {zs:?}"
        );
    }
    let near = mesh
        .indices
        .chunks(3)
        .filter(|t| mesh.positions[t[0] as usize][2] == -1.0)
        .count();
    assert_eq!(near, 2 * 4 * (h - 1));
    let (lo, hi) = min_max(&mesh.positions);
    assert_eq!(
        (mesh.accessor_min.clone(), mesh.accessor_max.clone()),
        (lo, hi)
    );
    assert_eq!((mesh.accessor_min[2], mesh.accessor_max[2]), (-2.0, -1.0));

    // The threshold is on max/min − 1 (here exactly 1): kept at 1, cut just below.
    let (_, t_keep) = write_glb_mesh(&path, &depth, w, h, &rgb, &k, 1, 1.0).unwrap();
    assert_eq!(t_keep, 2 * (w - 1) * (h - 1));
    let (_, t_cut) = write_glb_mesh(&path, &depth, w, h, &rgb, &k, 1, 0.99).unwrap();
    assert_eq!(t_cut, t);
    let (_, t_inf) = write_glb_mesh(&path, &depth, w, h, &rgb, &k, 1, f32::INFINITY).unwrap();
    assert_eq!(t_inf, 2 * (w - 1) * (h - 1));
    read_glb(&path).unwrap();
}

#[test]
fn export_glb_drops_invalid_cells_and_compacts_unused_vertices() {
    // Column 1 is masked: cells touching it go, and column 0 is left with no triangle.
    let (w, h) = (7, 5);
    let k = test_intrinsics(w, h);
    let mut depth = vec![1.5f32; w * h];
    for y in 0..h {
        depth[y * w + 1] = if y % 2 == 0 { f32::NAN } else { 0.0 };
    }
    let rgb = test_rgb(w, h);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("masked.glb");
    let (v, t) = write_glb_mesh(&path, &depth, w, h, &rgb, &k, 1, 0.05).unwrap();
    assert_eq!(t, 2 * 4 * (h - 1));
    assert_eq!(v, 5 * h);
    let mesh = read_glb(&path).unwrap();
    assert_eq!(mesh.positions.len(), v);
    assert!(mesh.indices.iter().all(|&i| (i as usize) < v));
    // The compacted vertices are columns 2..7 in row-major order.
    let expected: Vec<[f32; 3]> = (0..h)
        .flat_map(|y| (2..w).map(move |x| (x, y)))
        .map(|(x, y)| expected_point(&k, x, y, 1.5))
        .collect();
    assert_eq!(mesh.positions, expected);
    let (lo, _) = min_max(&mesh.positions);
    assert_eq!(mesh.accessor_min, lo);
    assert!(lo[0] > expected_point(&k, 1, 0, 1.5)[0]);
    // Each vertex is referenced.
    let mut used = vec![false; v];
    for &i in &mesh.indices {
        used[i as usize] = true;
    }
    assert!(used.iter().all(|&u| u));
}

#[test]
fn export_glb_stride_samples_every_nth_pixel() {
    let (w, h) = (10, 7);
    let k = test_intrinsics(w, h);
    let depth: Vec<f32> = (0..w * h).map(|i| 2.0 + 0.001 * (i % w) as f32).collect();
    let rgb = test_rgb(w, h);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("stride.glb");
    // Columns 0, 3, 6, 9 and rows 0, 3, 6: 4 × 3 vertices, 3 × 2 cells.
    let (v, t) = write_glb_mesh(&path, &depth, w, h, &rgb, &k, 3, 0.05).unwrap();
    assert_eq!((v, t), (12, 12));
    let mesh = read_glb(&path).unwrap();
    let expected: Vec<[f32; 3]> = [0, 3, 6]
        .iter()
        .flat_map(|&y| [0, 3, 6, 9].map(|x| (x, y)))
        .map(|(x, y)| expected_point(&k, x, y, depth[y * w + x]))
        .collect();
    assert_eq!(mesh.positions, expected);
    assert_eq!(mesh.uvs[1], [3.5 / w as f32, 0.5 / h as f32]);
    // A stride larger than the image leaves one vertex and no cell.
    let (v, t) = write_glb_mesh(&path, &depth, w, h, &rgb, &k, 50, 0.05).unwrap();
    assert_eq!((v, t), (0, 0));
}

#[test]
fn export_glb_all_invalid_is_a_valid_empty_scene() {
    let (w, h) = (5, 4);
    let k = test_intrinsics(w, h);
    let rgb = test_rgb(w, h);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.glb");
    for depth in [vec![f32::NAN; w * h], vec![0.0f32; w * h]] {
        let (v, t) = write_glb_mesh(&path, &depth, w, h, &rgb, &k, 1, 0.05).unwrap();
        assert_eq!((v, t), (0, 0));
        assert!(read_glb(&path).is_none());
    }
    // Empty image too.
    let (v, t) = write_glb_mesh(&path, &[], 0, 0, &[], &k, 1, 0.05).unwrap();
    assert_eq!((v, t), (0, 0));
    assert!(read_glb(&path).is_none());
    let path = dir.path().join("empty.ply");
    assert_eq!(
        write_ply_point_cloud(&path, &[], 0, 0, &[], &k, 1).unwrap(),
        0
    );
}

#[test]
fn export_large_grid_1000x800_sizes_are_as_expected() {
    let (w, h) = (1000, 800);
    let k = test_intrinsics(w, h);
    // A slanted plane with a masked rectangle x ∈ [100, 200), y ∈ [100, 150).
    let mut depth: Vec<f32> = (0..w * h)
        .map(|i| 1.5 + 0.0005 * (i % w) as f32 + 0.0002 * (i / w) as f32)
        .collect();
    for y in 100..150 {
        for x in 100..200 {
            depth[y * w + x] = f32::NAN;
        }
    }
    let rgb = test_rgb(w, h);
    let dir = tempfile::tempdir().unwrap();

    let ply = dir.path().join("large.ply");
    let n = write_ply_point_cloud(&ply, &depth, w, h, &rgb, &k, 1).unwrap();
    assert_eq!(n, w * h - 100 * 50);
    let (header_len, points) = read_ply(&ply);
    assert_eq!(points.len(), n);
    assert_eq!(
        std::fs::metadata(&ply).unwrap().len() as usize,
        header_len + 15 * n
    );
    let last = points[n - 1];
    assert_eq!(last.p, expected_point(&k, w - 1, h - 1, depth[w * h - 1]));
    assert_eq!(last.rgb[..], rgb[3 * (w * h - 1)..]);

    let glb = dir.path().join("large.glb");
    let (v, t) = write_glb_mesh(&glb, &depth, w, h, &rgb, &k, 1, 0.05).unwrap();
    // Cells with a corner in the mask: corner columns 99..=199, rows 99..=149.
    let cut_cells = 101 * 51;
    assert_eq!(t, 2 * ((w - 1) * (h - 1) - cut_cells));
    assert_eq!(v, w * h - 100 * 50);
    let bytes = std::fs::metadata(&glb).unwrap().len() as usize;
    let raw = std::fs::read(&glb).unwrap();
    let json_len = u32::from_le_bytes(raw[12..16].try_into().unwrap()) as usize;
    // POSITION 12 + COLOR_0 12 + TEXCOORD_0 8 bytes per vertex, 3 × 4 bytes per triangle.
    let bin_len = 32 * v + 12 * t;
    assert_eq!(bytes, 12 + 8 + json_len + 8 + bin_len);
    let mesh = read_glb(&glb).unwrap();
    assert_eq!(mesh.positions.len(), v);
    assert_eq!(mesh.indices.len(), 3 * t);
    let (lo, hi) = min_max(&mesh.positions);
    assert_eq!((mesh.accessor_min, mesh.accessor_max), (lo, hi));
}
