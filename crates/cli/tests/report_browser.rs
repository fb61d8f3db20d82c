//! `report.html` in a real browser (Debian's `chromium`, headless, software WebGL): the page
//! loads without a single console message, a click on a pixel draws its focus surface and
//! curves, the 3D canvas draws non-blank pixels. Screenshots are kept under
//! `target/test-artifacts/`. `.ci/run` installs chromium and sets
//! `DUALBRACKET_REQUIRE_BROWSER=1`, so CI fails rather than skips without it.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;

fn chromium() -> Option<PathBuf> {
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        if let Ok(out) = Command::new("which").arg(name).output() {
            if out.status.success() {
                let p = String::from_utf8_lossy(&out.stdout).trim().to_string();
                if !p.is_empty() {
                    return Some(PathBuf::from(p));
                }
            }
        }
    }
    if std::env::var_os("DUALBRACKET_REQUIRE_BROWSER").is_some() {
        panic!("DUALBRACKET_REQUIRE_BROWSER is set but no chromium is installed");
    }
    eprintln!("note: no chromium installed; browser tests of report.html skipped");
    None
}

fn headless(browser: &Path, profile: &Path) -> Command {
    let mut c = Command::new(browser);
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu-sandbox",
        "--no-first-run",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--virtual-time-budget=15000",
        "--window-size=1100,2200",
    ])
    .arg(format!("--user-data-dir={}", profile.display()));
    c
}

fn artifacts() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/test-artifacts");
    std::fs::create_dir_all(&p).unwrap();
    p
}

/// Loads `report` with `#selftest`, checks what the page reports about itself and the
/// browser's console, and keeps a screenshot named `name`.
fn check_report(browser: &Path, report: &Path, name: &str, expect_metric: bool) {
    let profile = tempfile::tempdir().unwrap();
    let url = format!(
        "file://{}#selftest",
        report.canonicalize().unwrap().display()
    );
    let out = headless(browser, profile.path())
        .args(["--enable-logging=stderr", "--v=0", "--dump-dom"])
        .arg(&url)
        .output()
        .expect("chromium runs");
    let dom = String::from_utf8_lossy(&out.stdout);
    let log = String::from_utf8_lossy(&out.stderr);
    let console: Vec<&str> = log.lines().filter(|l| l.contains(":CONSOLE")).collect();
    assert!(
        console.is_empty(),
        "{name}: console output:\n{}",
        console.join("\n")
    );
    let start = dom
        .find("<pre id=\"selftest-result\">")
        .unwrap_or_else(|| panic!("{name}: the page did not run its self-test\n{log}"));
    let json_start = dom[start..].find('>').unwrap() + start + 1;
    let json_end = dom[json_start..].find("</pre>").unwrap() + json_start;
    let text = dom[json_start..json_end]
        .replace("&quot;", "\"")
        .replace("&amp;", "&");
    let t: serde_json::Value = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{name}: self-test output {text:?}: {e}"));
    eprintln!("{name}: {t}");
    assert_eq!(t["errors"].as_array().unwrap().len(), 0, "{name}: {t}");
    assert_eq!(t["layers"], 8, "{name}: every map has a tab");
    assert!(
        t["selected"].as_i64().unwrap() >= 0,
        "{name}: the click selected no pixel"
    );
    assert_eq!(t["info_rows"], 6, "{name}: the pixel table");
    // The surface heat map fills most of its 520 × 280 canvas; the curves draw lines.
    assert!(
        t["surface_nonblank"].as_u64().unwrap() > 520 * 280 / 2,
        "{name}: {t}"
    );
    assert!(t["curves_nonblank"].as_u64().unwrap() > 2000, "{name}: {t}");
    assert_eq!(
        t["webgl"], true,
        "{name}: WebGL is available in headless chromium"
    );
    assert!(t["triangles"].as_u64().unwrap() > 1000, "{name}: {t}");
    // The mesh covers a visible share of the 900 × 560 canvas.
    assert!(
        t["gl_nonblank"].as_u64().unwrap() > 900 * 560 / 50,
        "{name}: {t}"
    );
    let html = std::fs::read_to_string(report).unwrap();
    assert!(
        !html.contains("http://") && !html.contains("https://"),
        "{name}: no network"
    );
    if expect_metric {
        assert!(html.contains("\"metric\":true"), "{name}: a metric 3D view");
    }

    let shot = artifacts().join(format!("report-{name}.png"));
    let _ = std::fs::remove_file(&shot);
    let status = headless(browser, profile.path())
        .arg(format!("--screenshot={}", shot.display()))
        .arg(&url)
        .output()
        .expect("chromium runs");
    assert!(
        status.status.success() && shot.is_file(),
        "{name}: no screenshot"
    );
    eprintln!("{name}: screenshot {}", shot.display());
}

#[test]
fn demo_report_works_in_a_browser() {
    let Some(browser) = chromium() else { return };
    let tmp = tempfile::tempdir().unwrap();
    run_ok(&[
        "demo",
        "--out",
        s(tmp.path()),
        "--width",
        "360",
        "--height",
        "240",
        "--focus-steps",
        "17",
        "--apertures",
        "5",
    ]);
    check_report(
        &browser,
        &tmp.path().join("depth/report.html"),
        "demo",
        true,
    );
}

#[test]
fn pcb_report_works_in_a_browser() {
    let Some(browser) = chromium() else { return };
    let Some(data) = shared_data() else {
        eprintln!("note: ../shared/data is absent; pcb report test skipped");
        return;
    };
    let stack = data.join("focus-stack-pcb");
    if !stack.is_dir() {
        eprintln!("note: {} is absent; skipped", stack.display());
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    run_ok(&["depth", s(&stack), "--out", s(&out)]);
    check_report(&browser, &out.join("report.html"), "pcb", false);
}
