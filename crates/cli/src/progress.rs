//! Terminal progress bars (indicatif) for the pipeline's stages; silent when stderr is not
//! a terminal or `--quiet` is given.

use std::io::IsTerminal;
use std::sync::Mutex;

use dualbracket_core::Progress;
use indicatif::{ProgressBar, ProgressStyle};

pub struct Bars {
    enabled: bool,
    bar: Mutex<Option<ProgressBar>>,
}

impl Bars {
    pub fn new(quiet: bool) -> Self {
        Bars {
            enabled: !quiet && std::io::stderr().is_terminal(),
            bar: Mutex::new(None),
        }
    }

    /// A bar for work outside the pipeline (simulation, light-field refocusing).
    pub fn simple(&self, name: &str, total: u64) -> Option<ProgressBar> {
        self.enabled.then(|| make_bar(name, total))
    }
}

fn make_bar(name: &str, total: u64) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>18} [{bar:40}] {pos}/{len} {elapsed_precise} eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix(name.to_string());
    bar
}

impl Progress for Bars {
    fn stage(&self, name: &str, total: u64) {
        if !self.enabled {
            return;
        }
        if let Ok(mut b) = self.bar.lock() {
            *b = Some(make_bar(name, total));
        }
    }
    fn advance(&self, n: u64) {
        if let Ok(b) = self.bar.lock() {
            if let Some(b) = b.as_ref() {
                b.inc(n);
            }
        }
    }
    fn finish_stage(&self) {
        if let Ok(mut b) = self.bar.lock() {
            if let Some(b) = b.take() {
                b.finish();
            }
        }
    }
}
