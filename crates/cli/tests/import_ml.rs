//! `dualbracket import-ml` through the binary: a card laid out as the Magic Lantern script
//! leaves it (frames under DCIM/100CANON, the CSV log under ML/LOGS) becomes a stack that
//! `depth` accepts; the card is left as it was; a missing frame fails naming it; and
//! `capture --camera gphoto2` in a build without the feature says how to build it.

mod common;

use common::{run, run_ok, s};

#[test]
fn a_magic_lantern_card_imports_and_computes_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let shot = tmp.path().join("shot");
    run_ok(&[
        "capture",
        "--camera",
        "sim",
        "--out",
        s(&shot),
        "--focus-steps",
        "4",
        "--apertures",
        "3.5,8",
        "--width",
        "64",
        "--height",
        "48",
        "--settle",
        "0",
    ]);
    // The card: IMG_0001.JPG.. in shooting order, and the script's CSV.
    let card = tmp.path().join("card");
    let dcim = card.join("DCIM/100CANON");
    std::fs::create_dir_all(&dcim).unwrap();
    std::fs::create_dir_all(card.join("ML/LOGS")).unwrap();
    let mut csv = String::from(
        "focus_index,aperture_index,motor_position,focus_distance_mm,dof_near_mm,dof_far_mm,\
         hyperfocal_mm,f_number,shutter_s,iso,focal_length_mm,file\n",
    );
    let mut n = 0;
    for k in 0..4 {
        for (a, f) in [3.5, 8.0].iter().enumerate() {
            n += 1;
            let name = format!("IMG_{n:04}.JPG");
            std::fs::copy(shot.join(format!("f{k:02}_a{a:02}.jpg")), dcim.join(&name)).unwrap();
            let d = 250 + 40 * k;
            csv.push_str(&format!(
                "{k},{a},{k},{d},{},{},4870,{f},0.0125,100,18,{name}\n",
                d - 5,
                d + 5
            ));
        }
    }
    std::fs::write(card.join("ML/LOGS/DUALBRK.CSV"), &csv).unwrap();
    let before: Vec<_> = std::fs::read_dir(&dcim)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();

    let stack = tmp.path().join("stack");
    let out = run_ok(&["import-ml", s(&card), "--out", s(&stack)]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("4 focus steps x 2 f-numbers = 8 frames"),
        "{text}"
    );
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(stack.join("bracket.json")).unwrap())
            .unwrap();
    let frames = m["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 8);
    assert_eq!(frames[3]["file"], "f01_a01.jpg");
    assert_eq!(frames[3]["f_number"], 8.0);
    assert_eq!(frames[3]["focus_distance_m"], 0.29);
    assert_eq!(m["focal_length_mm"], 18.0);
    let after: Vec<_> = std::fs::read_dir(&dcim)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(before.len(), after.len(), "the card's frames stay");

    let depth = tmp.path().join("depth");
    run_ok(&["depth", s(&stack), "--out", s(&depth), "--no-sheet"]);
    assert!(depth.join("focus_index.tiff").is_file());

    // A missing frame is named; nothing is written.
    std::fs::remove_file(dcim.join("IMG_0005.JPG")).unwrap();
    let again = tmp.path().join("again");
    let out = run(&["import-ml", s(&card), "--out", s(&again)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("IMG_0005.JPG"), "{err}");
    assert!(!again.join("bracket.json").exists());
}

#[cfg(not(feature = "gphoto2"))]
#[test]
fn capture_with_gphoto2_says_how_to_build_the_backend() {
    let tmp = tempfile::tempdir().unwrap();
    let out = run(&[
        "capture",
        "--camera",
        "gphoto2",
        "--out",
        s(tmp.path()),
        "--focus-steps",
        "2",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--features gphoto2"), "{err}");
    assert!(err.contains("libgphoto2-dev"), "{err}");
}
