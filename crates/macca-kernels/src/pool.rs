//! Parallel loops for the fused kernels on libtorch's own OpenMP threads.
//!
//! libtorch runs its parallel ops on a GNU OpenMP team whose workers spin for a
//! while after each op. Threads of our own beside them competed with those
//! spinning workers for the cores: on 2 cores a second thread of ours made the
//! fused kernels no faster. Here the kernels' chunks run as an OpenMP parallel
//! region of the same library (`GOMP_parallel`, found in the process at run
//! time), so the workers that spin are the ones that take the work (LLVM's and
//! Intel's OpenMP runtimes export the same entry point). Where the process has
//! none, scoped threads do it. Each thread that calls in gets its own team, as
//! with any OpenMP region.
//!
//! Chunks are handed out in order from one counter, and each chunk's result is
//! its own: the numbers never depend on which thread ran a chunk.

use std::any::Any;
use std::ffi::{c_char, c_uint, c_void};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};

type GompParallel = unsafe extern "C" fn(extern "C" fn(*mut c_void), *mut c_void, c_uint, c_uint);

#[cfg(target_os = "linux")]
fn gomp_parallel() -> Option<GompParallel> {
    extern "C" {
        fn dlsym(handle: *mut c_void, symbol: *const c_char) -> *mut c_void;
    }
    static F: OnceLock<Option<GompParallel>> = OnceLock::new();
    *F.get_or_init(|| {
        // SAFETY: RTLD_DEFAULT (null on glibc) searches the loaded objects; the
        // name is NUL-terminated. The symbol, where present, is libgomp's
        // `void GOMP_parallel(void (*)(void *), void *, unsigned, unsigned)`.
        let p = unsafe { dlsym(std::ptr::null_mut(), c"GOMP_parallel".as_ptr()) };
        (!p.is_null()).then(|| unsafe { std::mem::transmute::<*mut c_void, GompParallel>(p) })
    })
}

#[cfg(not(target_os = "linux"))]
fn gomp_parallel() -> Option<GompParallel> {
    None
}

struct Region<'a, T> {
    next: AtomicUsize,
    n: usize,
    f: &'a (dyn Fn(usize) -> T + Sync),
    out: &'a [Mutex<Option<T>>],
    panicked: AtomicBool,
    /// The first chunk's panic, raised again on the calling thread.
    payload: Mutex<Option<Box<dyn Any + Send>>>,
}

impl<T> Region<'_, T> {
    /// Takes chunks until none is left (on every thread of the region).
    fn work(&self) {
        loop {
            let i = self.next.fetch_add(1, Ordering::Relaxed);
            if i >= self.n || self.panicked.load(Ordering::Relaxed) {
                return;
            }
            match catch_unwind(AssertUnwindSafe(|| (self.f)(i))) {
                Ok(v) => *self.out[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(v),
                Err(p) => {
                    self.panicked.store(true, Ordering::Relaxed);
                    self.payload.lock().unwrap_or_else(|e| e.into_inner()).get_or_insert(p);
                }
            }
        }
    }
}

extern "C" fn trampoline<T>(data: *mut c_void) {
    // SAFETY: `data` is the `Region<T>` that `parallel_map` passed, alive until
    // GOMP_parallel returns (it waits for every thread of the region).
    let region = unsafe { &*(data as *const Region<T>) };
    region.work();
}

/// `[f(0), f(1), ..., f(n - 1)]`, the calls spread over `threads` threads
/// (libtorch's OpenMP team where there is one; see the module docs).
pub(crate) fn parallel_map<T: Send>(n: usize, threads: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let t = threads.clamp(1, n.max(1));
    if t == 1 {
        return (0..n).map(f).collect();
    }
    let out: Vec<Mutex<Option<T>>> = (0..n).map(|_| Mutex::new(None)).collect();
    let region = Region {
        next: AtomicUsize::new(0),
        n,
        f: &f,
        out: &out,
        panicked: AtomicBool::new(false),
        payload: Mutex::new(None),
    };
    match gomp_parallel() {
        // SAFETY: the trampoline matches the region's type, and the region
        // outlives the call, which returns when every thread has finished.
        Some(par) => unsafe {
            par(
                trampoline::<T>,
                &region as *const Region<T> as *mut c_void,
                t as c_uint,
                0,
            )
        },
        None => std::thread::scope(|s| {
            for _ in 1..t {
                s.spawn(|| region.work());
            }
            region.work();
        }),
    }
    if let Some(p) = region.payload.into_inner().unwrap_or_else(|e| e.into_inner()) {
        std::panic::resume_unwind(p);
    }
    out.into_iter()
        .map(|m| {
            m.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .expect("every chunk ran")
        })
        .collect()
}

/// `(side(), [f(0), ..., f(n - 1)])`: [`parallel_map`] with one more task,
/// `side`, taken like a chunk (first in order) by whichever thread of the team
/// comes first, so that work which would leave the second thread idle (a serial
/// run of small libtorch ops) runs while the other thread takes chunks. On one
/// thread, `side` runs first, then the chunks. `side` may run on either thread:
/// it must be `Send` and must not rely on the calling thread's thread-local
/// state (libtorch's ops inside it run serially).
pub(crate) fn parallel_map_beside<S: Send, T: Send>(
    n: usize,
    threads: usize,
    side: impl FnOnce() -> S + Send,
    f: impl Fn(usize) -> T + Sync,
) -> (S, Vec<T>) {
    enum Task<S, T> {
        Side(S),
        Chunk(T),
    }
    let side = Mutex::new(Some(side));
    let mut out = parallel_map(n + 1, threads, |i| {
        if i == 0 {
            Task::Side(once(&side)())
        } else {
            Task::Chunk(f(i - 1))
        }
    })
    .into_iter();
    let Some(Task::Side(s)) = out.next() else {
        unreachable!("parallel_map returns its chunks in order")
    };
    let chunks = out
        .map(|t| match t {
            Task::Chunk(v) => v,
            Task::Side(_) => unreachable!("one side task"),
        })
        .collect();
    (s, chunks)
}

/// The closure in `m`, taken out (each chunk runs once).
fn once<F>(m: &Mutex<Option<F>>) -> F {
    m.lock()
        .unwrap_or_else(|e| e.into_inner())
        .take()
        .expect("each chunk runs once")
}

/// `(a(), b())` with the two run at once on two threads of the team (see the
/// module docs) when `threads` is at least 2, else one after the other on
/// this thread. Either may run on either thread: both must be `Send`, and
/// neither may rely on the calling thread's thread-local state.
pub fn join<A: Send, B: Send>(threads: usize, a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
    let fb = Mutex::new(Some(b));
    let (x, mut y) = parallel_map_beside(1, threads, a, |_| once(&fb)());
    (x, y.pop().expect("one chunk"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_chunk_runs_once_in_order() {
        for t in [1, 2, 3, 8] {
            let v = parallel_map(37, t, |i| i * i);
            assert_eq!(v, (0..37).map(|i| i * i).collect::<Vec<_>>(), "{t} threads");
        }
        assert!(parallel_map(0, 4, |i| i).is_empty());
    }

    #[test]
    fn join_runs_both_on_two_threads() {
        for t in [1, 2] {
            let (x, y) = join(
                t,
                || (std::thread::current().id(), 3),
                || (std::thread::current().id(), "b"),
            );
            assert_eq!((x.1, y.1), (3, "b"), "{t} threads");
            if t == 1 {
                assert_eq!(x.0, y.0, "one thread runs both");
            }
        }
        // Both at once: each waits for the other to start (one thread alone would deadlock).
        let started = [AtomicBool::new(false), AtomicBool::new(false)];
        let meet = |i: usize| {
            started[i].store(true, Ordering::SeqCst);
            let t0 = std::time::Instant::now();
            while !started[1 - i].load(Ordering::SeqCst) {
                assert!(t0.elapsed().as_secs() < 20, "the other half never started");
                std::hint::spin_loop();
            }
            i
        };
        assert_eq!(join(2, || meet(0), || meet(1)), (0, 1));
    }

    #[test]
    fn the_side_task_runs_once_beside_the_chunks() {
        for t in [1, 2, 3] {
            let (s, v) = parallel_map_beside(9, t, || "side", |i| i + 1);
            assert_eq!((s, v), ("side", (1..10).collect::<Vec<_>>()), "{t} threads");
        }
        let (s, v) = parallel_map_beside(0, 2, || 7, |i| i);
        assert_eq!((s, v.len()), (7, 0));
        // On two threads the side task and the chunks run at once: the side
        // waits for a chunk to start (one thread alone would deadlock).
        let chunk_started = AtomicBool::new(false);
        let (s, v) = parallel_map_beside(
            4,
            2,
            || {
                let t0 = std::time::Instant::now();
                while !chunk_started.load(Ordering::SeqCst) {
                    assert!(t0.elapsed().as_secs() < 20, "no chunk started beside the side task");
                    std::hint::spin_loop();
                }
                1
            },
            |i| {
                chunk_started.store(true, Ordering::SeqCst);
                i
            },
        );
        assert_eq!((s, v), (1, vec![0, 1, 2, 3]));
    }

    #[test]
    fn a_panicking_chunk_panics_the_caller() {
        let r = std::panic::catch_unwind(|| parallel_map(8, 2, |i| assert!(i != 5, "chunk 5")));
        let msg = r.expect_err("it panics");
        let msg = (msg.downcast_ref::<String>().map(String::as_str))
            .or_else(|| msg.downcast_ref::<&str>().copied())
            .unwrap_or_default();
        assert!(msg.contains("chunk 5"), "{msg}");
    }
}
