//! The pipeline's progress ([`Progress`]) handed to a Python callable
//! `progress(stage, done, total)`, called at each stage's start (done = 0), at most every
//! [`INTERVAL`] while it advances, and at its end (done = total).
//!
//! The pipeline runs with the GIL released, on its own threads; each call takes the GIL for
//! the callback only, and the calls are spaced so that a busy Python thread and the pipeline
//! do not hand the GIL back and forth on every frame. An exception in the callback (or a
//! Ctrl-C seen while in it) stops further calls and is raised once the run returns.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use pyo3::prelude::*;

use dualbracket_core::Progress;

/// Shortest time between two calls within a stage.
const INTERVAL: Duration = Duration::from_millis(100);

struct State {
    stage: String,
    done: u64,
    total: u64,
    last_call: Option<Instant>,
}

pub struct PyProgress {
    callback: Option<Py<PyAny>>,
    state: Mutex<State>,
    /// The first exception the callback raised; no call is made after it.
    error: Mutex<Option<PyErr>>,
}

impl PyProgress {
    /// `callback`: a callable, or `None` for no progress.
    pub fn new(callback: Option<Py<PyAny>>) -> Self {
        PyProgress {
            callback,
            state: Mutex::new(State {
                stage: String::new(),
                done: 0,
                total: 0,
                last_call: None,
            }),
            error: Mutex::new(None),
        }
    }

    /// The callback's exception, if it raised one (to raise after the run).
    pub fn take_error(&self) -> Option<PyErr> {
        self.error.lock().unwrap_or_else(|p| p.into_inner()).take()
    }

    fn call(&self, stage: &str, done: u64, total: u64) {
        let Some(cb) = &self.callback else { return };
        let mut error = self.error.lock().unwrap_or_else(|p| p.into_inner());
        if error.is_some() {
            return;
        }
        Python::attach(|py| {
            let outcome = cb
                .call1(py, (stage, done, total))
                .and_then(|_| py.check_signals());
            if let Err(e) = outcome {
                *error = Some(e);
            }
        });
    }

    /// What the state says now, when a call is due (`force` at a stage's start and end).
    fn due(&self, force: bool) -> Option<(String, u64, u64)> {
        let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        if force
            || s.last_call
                .is_none_or(|t| now.duration_since(t) >= INTERVAL)
        {
            s.last_call = Some(now);
            Some((s.stage.clone(), s.done, s.total))
        } else {
            None
        }
    }
}

impl Progress for PyProgress {
    fn stage(&self, name: &str, total: u64) {
        {
            let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
            s.stage = name.to_string();
            s.done = 0;
            s.total = total;
        }
        if let Some((stage, done, total)) = self.due(true) {
            self.call(&stage, done, total);
        }
    }

    fn advance(&self, n: u64) {
        {
            let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
            s.done += n;
        }
        if let Some((stage, done, total)) = self.due(false) {
            self.call(&stage, done, total);
        }
    }

    fn finish_stage(&self) {
        {
            let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
            s.done = s.total;
        }
        if let Some((stage, done, total)) = self.due(true) {
            self.call(&stage, done, total);
        }
    }
}
