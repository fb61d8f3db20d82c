//! An ordered, bounded pipeline over the rayon pool: `produce(i)` runs in parallel for the
//! items of `0..len`, `consume(i, value)` runs serially and strictly in order, and at most
//! `in_flight` items are produced but not yet consumed at any time (bounded memory).
//!
//! No thread waits on another. Each producing task stores its value and then tries to become
//! the consumer: whoever holds the consumer lock drains every value that is next in order,
//! and each task, once done, starts the items the bound now allows. So a slow item holds up
//! only the consumption behind it, not a whole batch, and the cores stay busy while one of
//! them consumes.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

struct Consumer<C, E> {
    consume: C,
    /// Items consumed so far (the next one to consume).
    next: usize,
    error: Option<E>,
}

struct Shared<'a, T, E, P, C> {
    len: usize,
    in_flight: usize,
    produce: &'a P,
    ready: Mutex<Vec<Option<Result<T, E>>>>,
    consumer: Mutex<Consumer<C, E>>,
    /// The next item to start, and the number consumed (published by the consumer).
    started: AtomicUsize,
    consumed: AtomicUsize,
    stop: AtomicBool,
}

impl<'a, T, E, P, C> Shared<'a, T, E, P, C>
where
    T: Send,
    E: Send,
    P: Fn(usize) -> Result<T, E> + Sync,
    C: FnMut(usize, T) -> Result<(), E> + Send,
{
    /// Starts every item the bound allows (each at most once).
    fn start_allowed<'s>(&'s self, scope: &rayon::ScopeFifo<'s>) {
        loop {
            let i = self.started.load(Ordering::Acquire);
            let limit = self.consumed.load(Ordering::Acquire) + self.in_flight;
            if self.stop.load(Ordering::Acquire) || i >= self.len || i >= limit {
                return;
            }
            if self
                .started
                .compare_exchange(i, i + 1, Ordering::AcqRel, Ordering::Acquire)
                .is_ok()
            {
                scope.spawn_fifo(move |s| self.run(i, s));
            }
        }
    }

    fn run<'s>(&'s self, i: usize, scope: &rayon::ScopeFifo<'s>) {
        if !self.stop.load(Ordering::Acquire) {
            let value = (self.produce)(i);
            self.ready.lock().unwrap()[i] = Some(value);
            self.drain();
        }
        self.start_allowed(scope);
    }

    fn head_ready(&self, head: usize) -> bool {
        head < self.len && self.ready.lock().unwrap()[head].is_some()
    }

    /// Consumes what is next in order, unless another thread is consuming (it will see this
    /// thread's value: it checks again after letting the lock go).
    fn drain(&self) {
        loop {
            let head = {
                let Ok(mut c) = self.consumer.try_lock() else {
                    return;
                };
                while c.error.is_none() && c.next < self.len {
                    let Some(value) = self.ready.lock().unwrap()[c.next].take() else {
                        break;
                    };
                    let i = c.next;
                    match value.and_then(|v| (c.consume)(i, v)) {
                        Ok(()) => {
                            c.next += 1;
                            self.consumed.store(c.next, Ordering::Release);
                        }
                        Err(e) => {
                            c.error = Some(e);
                            self.stop.store(true, Ordering::Release);
                        }
                    }
                }
                if c.error.is_some() {
                    return;
                }
                c.next
            };
            if !self.head_ready(head) {
                return;
            }
        }
    }
}

/// Runs `produce` on `0..len` in parallel and `consume` on the values in index order, with
/// at most `in_flight` (≥ 1) values produced but not consumed. The first error, in index
/// order, stops the stream and is returned; items after it are not consumed.
pub(crate) fn for_each_ordered<T, E, P, C>(
    len: usize,
    in_flight: usize,
    produce: P,
    consume: C,
) -> Result<(), E>
where
    T: Send,
    E: Send,
    P: Fn(usize) -> Result<T, E> + Sync,
    C: FnMut(usize, T) -> Result<(), E> + Send,
{
    let shared = Shared {
        len,
        in_flight: in_flight.max(1),
        produce: &produce,
        ready: Mutex::new((0..len).map(|_| None).collect()),
        consumer: Mutex::new(Consumer {
            consume,
            next: 0,
            error: None,
        }),
        started: AtomicUsize::new(0),
        consumed: AtomicUsize::new(0),
        stop: AtomicBool::new(false),
    };
    rayon::scope_fifo(|s| shared.start_allowed(s));
    let c = shared.consumer.into_inner().unwrap();
    match c.error {
        Some(e) => Err(e),
        None => {
            debug_assert_eq!(c.next, len);
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicIsize;

    /// A small deterministic pseudo-random delay, so that items finish out of order.
    fn busy(i: usize) {
        let spins = (i * 7919 % 13) * 2000;
        let mut x = i as u64;
        for _ in 0..spins {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
    }

    #[test]
    fn consumes_every_item_once_in_order_within_the_bound() {
        for &(len, in_flight) in &[(0usize, 3usize), (1, 1), (57, 1), (200, 4), (97, 16)] {
            let outstanding = AtomicIsize::new(0);
            let max_outstanding = AtomicIsize::new(0);
            let mut seen = Vec::new();
            for_each_ordered(
                len,
                in_flight,
                |i| {
                    let now = outstanding.fetch_add(1, Ordering::SeqCst) + 1;
                    max_outstanding.fetch_max(now, Ordering::SeqCst);
                    busy(i);
                    Ok::<_, String>(i * 3)
                },
                |i, v| {
                    assert_eq!(v, i * 3);
                    seen.push(i);
                    outstanding.fetch_sub(1, Ordering::SeqCst);
                    Ok(())
                },
            )
            .unwrap();
            assert_eq!(seen, (0..len).collect::<Vec<_>>(), "len {len}");
            assert!(
                max_outstanding.load(Ordering::SeqCst) <= in_flight as isize,
                "len {len}: {} in flight, bound {in_flight}",
                max_outstanding.load(Ordering::SeqCst)
            );
        }
    }

    #[test]
    fn the_first_error_in_order_stops_the_stream() {
        let mut seen = Vec::new();
        let err = for_each_ordered(
            100,
            4,
            |i| {
                busy(i);
                if i == 30 || i == 60 {
                    Err(format!("item {i}"))
                } else {
                    Ok(i)
                }
            },
            |i, _| {
                seen.push(i);
                Ok(())
            },
        )
        .unwrap_err();
        assert_eq!(err, "item 30");
        assert_eq!(seen, (0..30).collect::<Vec<_>>());
        // An error from the consumer stops it too.
        let mut seen = Vec::new();
        let err = for_each_ordered(50, 3, Ok::<usize, String>, |i, _| {
            seen.push(i);
            if i == 7 {
                Err("consumer".to_string())
            } else {
                Ok(())
            }
        })
        .unwrap_err();
        assert_eq!(err, "consumer");
        assert_eq!(seen, (0..8).collect::<Vec<_>>());
    }
}
