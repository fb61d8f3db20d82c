//! A pool of frame-sized buffers, so that streaming large frames does not map, fault and
//! zero fresh memory for every frame.
//!
//! A large frame passes through several frame-sized planes (decoded colour, luma, the focus
//! measure and its intermediate, the step's curve). Allocations that large bypass the heap
//! and are mapped anew each time, and the page faults (with the zeroing and cgroup
//! accounting behind them) were a large share of the CPU time at 24 MP. The stages that own
//! such buffers hand them back here when done; the next frame takes them again. A buffer the
//! pool does not hold yet, and the state `filled` writes, are faulted in by one call each
//! (`populate`) rather than a page at a time (docs/performance.md#allocator).
//!
//! The pool only keeps buffers of at least `MIN_POOLED_BYTES`, at most `MAX_POOLED` of
//! each element type and `MAX_POOLED_BYTES` in all, so it never holds more than the
//! pipeline had in use at once, and [`estimate_depth`](crate::pipeline::estimate_depth)
//! empties it when it returns. A taken buffer holds arbitrary (initialised) values unless
//! taken zeroed.
//!
//! Public because the other crates share the pool: `dualbracket-io`'s decoders take their
//! planes and colour from it ([`take_f32`], [`take_u8`]) and hand back what they no longer
//! need ([`give_f32`], [`give_u8`]); the CLI's bench and the benches return the planes they
//! are done with and [`clear`] the pool, and io's tests count the buffers it holds
//! ([`held`]).
//! [`take_f32_zeroed`] is public for the core's own tests. The sizes and the rest are the
//! crate's own.

use std::sync::Mutex;

/// Smaller buffers come and go through the allocator as usual. (A 720×480 luma-only decode
/// is 338 KB: fresh from the allocator, zeroed, every frame.)
pub(crate) const MIN_POOLED_BYTES: usize = 128 << 10;
/// Buffers kept per element type.
pub(crate) const MAX_POOLED: usize = 24;
/// Bytes kept per element type.
pub(crate) const MAX_POOLED_BYTES: usize = 1536 << 20;

struct Pool<T> {
    free: Mutex<Vec<Vec<T>>>,
}

impl<T: Copy + Default> Pool<T> {
    const fn new() -> Self {
        Pool {
            free: Mutex::new(Vec::new()),
        }
    }

    fn take(&self, len: usize) -> Vec<T> {
        if len * std::mem::size_of::<T>() >= MIN_POOLED_BYTES {
            let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
            // The smallest buffer that holds `len` without being more than twice as large
            // (partial decodes ask for fewer rows than a whole frame).
            let fit = free
                .iter()
                .enumerate()
                .filter(|(_, v)| (len..=2 * len).contains(&v.capacity()))
                .min_by_key(|(_, v)| v.capacity())
                .map(|(i, _)| i);
            if let Some(i) = fit {
                let mut v = free.swap_remove(i);
                drop(free);
                v.resize(len, T::default());
                return v;
            }
        }
        fresh(len)
    }

    fn give(&self, v: Vec<T>) {
        let bytes = |v: &Vec<T>| v.capacity() * std::mem::size_of::<T>();
        if bytes(&v) < MIN_POOLED_BYTES {
            return;
        }
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        let held = capacity_bytes(&free);
        if free.len() < MAX_POOLED && held + bytes(&v) <= MAX_POOLED_BYTES {
            free.push(v);
        }
    }

    /// Empties the pool, handing back what it held.
    fn take_all(&self) -> Vec<Vec<T>> {
        std::mem::take(&mut *self.free.lock().unwrap_or_else(|e| e.into_inner()))
    }

    fn held(&self) -> usize {
        self.free.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

/// A new buffer of `len` defaults (zeros, for the pooled types), faulted in by
/// [`populate`] when large. Below [`MMAP_MIN_BYTES`] the allocator may hand back heap memory
/// that calloc zeroes with a memset, which would fault the pages one by one before any
/// populate: such buffers are populated first and zeroed after. Larger ones are mapped
/// fresh (zero already, no memset), so they are populated as they are.
fn fresh<T: Copy + Default>(len: usize) -> Vec<T> {
    let bytes = len.saturating_mul(std::mem::size_of::<T>());
    if bytes < MIN_POOLED_BYTES {
        return vec![T::default(); len];
    }
    if bytes >= MMAP_MIN_BYTES {
        let mut v = vec![T::default(); len];
        populate_across_the_cores(v.as_mut_ptr(), len);
        return v;
    }
    let mut v = Vec::with_capacity(len);
    populate(v.spare_capacity_mut().as_mut_ptr(), len);
    v.resize(len, T::default());
    v
}

/// glibc's largest threshold for mapping an allocation rather than taking it from the heap
/// (`DEFAULT_MMAP_THRESHOLD_MAX` on 64-bit systems): allocations at least this large are
/// always mapped.
const MMAP_MIN_BYTES: usize = 32 << 20;

static F32: Pool<f32> = Pool::new();
static U8: Pool<u8> = Pool::new();

/// A buffer of `len` f32 with arbitrary contents: for outputs written in full.
pub fn take_f32(len: usize) -> Vec<f32> {
    F32.take(len)
}

/// A buffer of `len` zeros.
pub fn take_f32_zeroed(len: usize) -> Vec<f32> {
    let mut v = F32.take(len);
    v.fill(0.0);
    v
}

/// Hands a buffer back for reuse (dropped if small or the pool is full).
pub fn give_f32(v: Vec<f32>) {
    F32.give(v)
}

/// A buffer of `len` bytes with arbitrary contents.
pub fn take_u8(len: usize) -> Vec<u8> {
    U8.take(len)
}

/// Hands a byte buffer back for reuse.
pub fn give_u8(v: Vec<u8>) {
    U8.give(v)
}

/// `len` copies of `value`, every element written now, for state that is read before it
/// is written. A zeroed `vec!` is calloc'd: its pages map the shared zero page on their first
/// read and are copied on their first write, two faults a page and a TLB shootdown across
/// the threads (a measurable share of the CPU at 24 MP for the curve tracker alone:
/// docs/performance.md#allocator); written here, each page faults once. From
/// [`PARALLEL_FILL_BYTES`] on, pieces are written across the cores: the faults of a run's
/// state (40 MB for 34 × 10 frames of 720×480) would otherwise hold up its start on one core.
pub(crate) fn filled<T: Copy + Send + Sync>(len: usize, value: T) -> Vec<T> {
    let mut v = Vec::with_capacity(len);
    let size = std::mem::size_of::<T>().max(1);
    if len.saturating_mul(size) < PARALLEL_FILL_BYTES {
        v.resize(len, value);
        return v;
    }
    use rayon::prelude::*;
    v.spare_capacity_mut()[..len]
        .par_chunks_mut((PARALLEL_FILL_BYTES / 4 / size).max(1))
        .for_each(|piece| {
            populate(piece.as_mut_ptr(), piece.len());
            for e in piece {
                e.write(value);
            }
        });
    // SAFETY: the first `len` elements were all written just above.
    unsafe { v.set_len(len) };
    v
}

/// See [`filled`].
pub(crate) const PARALLEL_FILL_BYTES: usize = 256 << 10;

/// Faults in the whole pages of the `len` elements at `ptr` (memory the caller owns, not yet
/// touched) with one `madvise(MADV_POPULATE_WRITE)`, rather than one page fault a page as
/// they are first written. The contents do not change (fresh pages are zero either way).
/// The kernel still maps and zeroes every page; what it saves is the exception a page, a
/// sizeable part of first-touching fresh memory in this VM (docs/performance.md#allocator).
/// Kernels without the call (before Linux 5.14) refuse it, and the pages fault as before.
fn populate<T>(ptr: *mut T, len: usize) {
    #[cfg(target_os = "linux")]
    {
        const PAGE: usize = 4096;
        let bytes = len.saturating_mul(std::mem::size_of::<T>());
        let start = (ptr as usize).next_multiple_of(PAGE);
        let end = (ptr as usize + bytes) / PAGE * PAGE;
        if end > start {
            // SAFETY: [start, end) lies within the caller's allocation, and populating its
            // pages for writing leaves their contents as they are.
            unsafe {
                libc::madvise(
                    start as *mut libc::c_void,
                    end - start,
                    libc::MADV_POPULATE_WRITE,
                );
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (ptr, len);
}

/// [`populate`] in pieces of [`POPULATE_PIECE_BYTES`] across the cores: the kernel maps and
/// zeroes each piece's pages on the thread that asks, so a large fresh buffer does not hold up
/// the one thread that takes it (docs/performance.md#allocator).
fn populate_across_the_cores<T>(ptr: *mut T, len: usize) {
    use rayon::prelude::*;
    let piece = (POPULATE_PIECE_BYTES / std::mem::size_of::<T>().max(1)).max(1);
    // Addresses, not pointers, cross the threads; each piece lies within the allocation.
    let start = ptr as usize;
    (0..len.div_ceil(piece)).into_par_iter().for_each(|p| {
        let first = p * piece;
        let n = piece.min(len - first);
        populate((start + first * std::mem::size_of::<T>()) as *mut T, n);
    });
}

/// See [`populate_across_the_cores`].
const POPULATE_PIECE_BYTES: usize = 4 << 20;

thread_local! {
    static SCRATCH: std::cell::Cell<(Vec<f32>, Vec<f32>)> = const {
        std::cell::Cell::new((Vec::new(), Vec::new()))
    };
}

/// Runs `f` with two scratch vectors of this thread, kept from one call to the next (their
/// lengths and contents are what the last user left: resize, and write before reading), so
/// that a kernel's per-task scratch is not allocated, zeroed and faulted in anew at every
/// call. A nested call (a task stolen while `f` waits) gets new empty ones.
pub(crate) fn with_scratch<R>(f: impl FnOnce(&mut Vec<f32>, &mut Vec<f32>) -> R) -> R {
    let (mut a, mut b) = SCRATCH.with(|s| s.take());
    let r = f(&mut a, &mut b);
    SCRATCH.with(|s| s.set((a, b)));
    r
}

/// Frees every pooled buffer (the pool is empty when this returns; at 24 MP the unmapping is
/// done on a thread of its own, see `drop_large`).
pub fn clear() {
    let (f, u) = (F32.take_all(), U8.take_all());
    let bytes = capacity_bytes(&f) + capacity_bytes(&u);
    drop_large((f, u), bytes);
}

/// The bytes that `buffers` hold.
fn capacity_bytes<T>(buffers: &[Vec<T>]) -> usize {
    buffers
        .iter()
        .map(|v| v.capacity() * std::mem::size_of::<T>())
        .sum()
}

/// Frees the pooled byte buffers alone (decoded colour), as [`clear`] does: for when the
/// frames have been decoded but the run goes on with float planes.
pub(crate) fn clear_u8() {
    let u = U8.take_all();
    let bytes = capacity_bytes(&u);
    drop_large(u, bytes);
}

/// From this size a value is dropped by [`drop_large`] on a thread of its own.
pub(crate) const BACKGROUND_DROP_BYTES: usize = 64 << 20;

/// Drops `value`, which holds `bytes` of memory: from [`BACKGROUND_DROP_BYTES`] on a thread
/// of its own, so that the work after it goes on meanwhile. Unmapping memory costs the kernel
/// about as much as mapping it, for a large run's curve state and again for the pool at the
/// end of the run (docs/performance.md#24mp). (If no thread can be started, it is dropped
/// here.)
pub(crate) fn drop_large<T: Send + 'static>(value: T, bytes: usize) {
    if bytes < BACKGROUND_DROP_BYTES {
        drop(value);
        return;
    }
    // A failed spawn drops the closure, and the value with it.
    let _ = std::thread::Builder::new()
        .name("dualbracket-free".into())
        .spawn(move || drop(value));
}

/// Buffers held now (f32, u8).
pub fn held() -> (usize, usize) {
    (F32.held(), U8.held())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filled_across_the_cores_equals_a_plain_fill() {
        for len in [
            0,
            1,
            1000,
            PARALLEL_FILL_BYTES / 4 - 1,
            3 * PARALLEL_FILL_BYTES + 7,
        ] {
            assert_eq!(filled(len, -2.5f32), vec![-2.5f32; len], "{len}");
            assert_eq!(filled(len, [1u16, 9]), vec![[1u16, 9]; len], "{len}");
        }
    }

    #[test]
    fn populating_leaves_the_contents_as_they_are() {
        // Touched pages, an unaligned start and end, fresh zeroed pages, a tiny range.
        let mut v: Vec<u32> = (0..(3 << 18) + 5).map(|i| i as u32 ^ 0xa5a5).collect();
        populate(v[3..].as_mut_ptr(), v.len() - 7);
        assert!(v.iter().enumerate().all(|(i, &x)| x == i as u32 ^ 0xa5a5));
        let mut z = vec![0f32; 5 << 20];
        populate(z.as_mut_ptr(), z.len());
        assert!(z.iter().all(|&x| x == 0.0));
        let mut one = [7u8; 3];
        populate(one.as_mut_ptr(), 3);
        assert_eq!(one, [7; 3]);
    }

    // One test touches the global pools, so parallel tests cannot race on them.
    #[test]
    fn reuses_large_buffers_of_the_same_length_and_bounds_what_it_keeps() {
        // A length no other test's planes come near (the pools are shared with them).
        let n = (7 << 20) / 4 + 3;
        let mut a = take_f32(n);
        a[0] = 42.0;
        let ptr = a.as_ptr();
        give_f32(a);
        let b = take_f32(n);
        assert_eq!(b.as_ptr(), ptr, "the same allocation comes back");
        assert_eq!(b.len(), n);
        give_f32(b);
        let z = take_f32_zeroed(n);
        assert_eq!(z.as_ptr(), ptr);
        assert!(z.iter().all(|&v| v == 0.0));
        // A longer one is a fresh buffer; small ones are never kept.
        let other = take_f32(n + 1);
        assert_ne!(other.as_ptr(), ptr);
        give_f32(other);
        give_f32(z);
        // A shorter one (down to half) is served by the smallest buffer that holds it.
        let short = take_f32(n / 2 + 1);
        assert_eq!(short.len(), n / 2 + 1);
        assert_eq!(short.as_ptr(), ptr, "the best fit, not the larger n + 1");
        give_f32(short);
        let again = take_f32(n);
        assert_eq!((again.as_ptr(), again.len()), (ptr, n), "grown back to n");
        give_f32(again);
        let tiny = take_f32(n / 2 - 1);
        assert!(
            tiny.as_ptr() != ptr,
            "more than twice the length is not lent"
        );
        drop(tiny);
        give_f32(vec![1.0; 10]);
        give_u8(vec![1; 10]);
        assert_eq!(held(), (2, 0));
        for _ in 0..MAX_POOLED + 5 {
            give_f32(vec![0.0; n]);
        }
        assert_eq!(held().0, MAX_POOLED);
        let big = MAX_POOLED_BYTES / 2 + 1;
        clear();
        give_u8(vec![0; big]);
        give_u8(vec![0; big]);
        assert_eq!(held(), (0, 1), "the byte cap holds");
        clear();
        assert_eq!(held(), (0, 0));
    }
}
