//! The pipeline's progress ([`Progress`]) handed to a Python callable
//! `progress(stage, done, total)`, called at each stage's start (done = 0), at most every
//! [`INTERVAL`] while it advances, and at its end (done = total).
//!
//! The pipeline runs with the GIL released, on its own threads; each call takes the GIL for
//! the callback only, and the calls are spaced so that a busy Python thread and the pipeline
//! do not hand the GIL back and forth on every frame. An exception in the callback, or a
//! Ctrl-C (checked at the same moments, with or without a callback), stops further calls;
//! a run over an [`interruptible`] source then stops at its next frame, and the exception is
//! raised when the run returns.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use pyo3::prelude::*;

use dualbracket_core::{FrameSource, Hooked, Progress};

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
    /// The first exception the callback raised (or a Ctrl-C); no call is made after it.
    error: Mutex<Option<PyErr>>,
    /// Set with `error`: the run is to stop.
    stop: AtomicBool,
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
            stop: AtomicBool::new(false),
        }
    }

    /// Whether the run should stop (the callback raised, or Ctrl-C was pressed).
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// The callback's exception, if it raised one (to raise after the run).
    pub fn take_error(&self) -> Option<PyErr> {
        self.error.lock().unwrap_or_else(|p| p.into_inner()).take()
    }

    fn call(&self, stage: &str, done: u64, total: u64) {
        let mut error = self.error.lock().unwrap_or_else(|p| p.into_inner());
        if error.is_some() {
            return;
        }
        Python::attach(|py| {
            // Signals are only seen on the main thread (where a run usually is called from).
            let outcome = match &self.callback {
                Some(cb) => cb.call1(py, (stage, done, total)).map(|_| ()),
                None => Ok(()),
            }
            .and_then(|_| py.check_signals());
            if let Err(e) = outcome {
                *error = Some(e);
                self.stop.store(true, Ordering::Relaxed);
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

/// `inner` as a source that stops giving frames once `progress` says stop: the pipeline then
/// fails at its next frame instead of running to the end after a Ctrl-C.
pub fn interruptible<'a>(
    inner: &'a dyn FrameSource,
    progress: &'a PyProgress,
) -> impl FrameSource + 'a {
    Hooked::new(inner, move |inner, k, a, request| {
        if progress.stopped() {
            Err("interrupted".into())
        } else {
            inner.load(k, a, request)
        }
    })
}
