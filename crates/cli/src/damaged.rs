//! Frames that decoded with errors (`depth`): data our JPEG decoder found damaged (corrupt
//! entropy-coded data, a marker inside the scan, restart markers out of order, a scan cut
//! short and padded) that zune-jpeg still made a frame of. Each is named on stderr and counted
//! in the run's summary (and so on the report page); with `--strict` the run is refused
//! instead. A frame that does not decode at all is an error of the run, as always.

use anyhow::{bail, Result};
use dualbracket_io::Stack;

/// "1 frame" / "N frames".
fn frames(n: usize) -> String {
    if n == 1 {
        "1 frame".into()
    } else {
        format!("{n} frames")
    }
}

/// Once the pipeline has loaded the frames: prints `warning: FILE: WHAT` for each frame that
/// decoded with errors and returns the summary's line for them (`N frames decoded with
/// errors: a.jpg, b.jpg`), `None` where there are none; with `strict`, an error naming them.
pub fn frames_with_errors(stack: &Stack, strict: bool) -> Result<Option<String>> {
    let damaged = stack.damaged_frames();
    if damaged.is_empty() {
        return Ok(None);
    }
    if strict {
        let each: Vec<String> = damaged
            .iter()
            .map(|(file, what)| {
                let what = what.strip_prefix("decoded with errors: ").unwrap_or(what);
                format!("{} ({what})", stack.dir.join(file).display())
            })
            .collect();
        bail!(
            "--strict: {} decoded with errors: {}",
            frames(damaged.len()),
            each.join(", ")
        );
    }
    for (file, what) in &damaged {
        eprintln!("warning: {}: {what}", stack.dir.join(file).display());
    }
    let names: Vec<&str> = damaged.iter().map(|(file, _)| file.as_str()).collect();
    Ok(Some(format!(
        "{} decoded with errors: {}",
        frames(damaged.len()),
        names.join(", ")
    )))
}
