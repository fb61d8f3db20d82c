//! The Magic Lantern script: a syntax check with a Lua 5.3 compiler when one is installed
//! (`luac5.3 -p`, else `luac -p`; skipped with a note otherwise), and checks of the API
//! forms it must and must not use.

use std::path::PathBuf;
use std::process::Command;

fn script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("ml/dualbracket.lua")
}

#[test]
fn script_compiles_under_lua_5_3() {
    let path = script();
    for (tool, args) in [("luac5.3", vec!["-p"]), ("luac", vec!["-p"])] {
        match Command::new(tool).args(&args).arg(&path).output() {
            Ok(out) => {
                assert!(
                    out.status.success(),
                    "{tool} rejects {}: {}",
                    path.display(),
                    String::from_utf8_lossy(&out.stderr)
                );
                return;
            }
            Err(_) => continue,
        }
    }
    eprintln!("note: no luac5.3/luac installed; Lua syntax check of dualbracket.lua skipped");
}

#[test]
fn script_uses_the_current_magic_lantern_api() {
    let text = std::fs::read_to_string(script()).unwrap();
    let code: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("--"))
        .collect::<Vec<_>>()
        .join("\n");
    for needed in [
        "camera.shoot(false)",
        "lens.focus(direction, step_size, true)",
        "camera.aperture.value = stops[a]",
        "lv.start()",
        "task.create(",
        "menu.new",
        "parent = \"Shoot\"",
        "\"Start bracketing\"",
        "\"Step size\"",
        "\"Aperture bracket range\"",
        "lens.hyperfocal",
        "MODE.AV",
        "lens.af",
    ] {
        assert!(code.contains(needed), "script lacks {needed:?}");
    }
    // The pre-2020 form autofocuses on current builds.
    assert!(
        !code.contains("camera.shoot(64"),
        "script uses camera.shoot(64, ...)"
    );
    // Presets match the planner's.
    use dualbracket_capture::{AperturePreset, ApertureSpec, LensProfile};
    let lens = LensProfile::default();
    for (preset, lua) in [
        (
            AperturePreset::Complete,
            "local COMPLETE = { 3.5, 4.5, 5.6, 6.3, 8, 10, 13, 14, 18, 22 }",
        ),
        (AperturePreset::Half, "local HALF = { 3.5, 5.6, 9, 14, 22 }"),
    ] {
        assert!(code.contains(lua), "{lua}");
        let f = ApertureSpec::Preset(preset).resolve(&lens).unwrap();
        let listed: Vec<f64> = lua
            .split('{')
            .nth(1)
            .unwrap()
            .trim_end_matches('}')
            .split(',')
            .map(|t| t.trim().parse().unwrap())
            .collect();
        assert_eq!(f, listed);
    }
}
