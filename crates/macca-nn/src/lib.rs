//! # macca-nn
//!
//! macca's networks on tch (libtorch 2.11), and nothing else: groups of MLPs
//! batched over agents with their BatchNorm ([`nets`]), per-agent actors
//! ([`actors`]) and twin critics ([`critic`]), whose many-action passes run in
//! `macca-kernels`' fused kernels, Adam and RMSprop ([`optim`]), the discrete
//! learners' recurrent agent and QMIX mixer ([`qnets`]) and the Shapley-value
//! credit learners' networks ([`shapley`]), and the one
//! checkpoint format ([`checkpoint`]): named tensors and a JSON meta.
//! It knows nothing of environments or datasets; saving and loading report
//! libtorch's errors, which the callers put in context.

pub mod actors;
pub mod checkpoint;
pub mod critic;
pub mod nets;
pub mod optim;
pub mod qnets;
pub mod shapley;

/// Sets libtorch's intra-op thread count (call once, early).
pub fn set_threads(threads: usize) {
    tch::set_num_threads(threads.max(1) as i32);
}

/// Seeds libtorch's generator for step `k` of a job with seed `seed` (an update
/// round of a learner, a step of the causal model), so that a job resumed at step
/// `k` draws what the uninterrupted one draws.
pub fn seed_step(seed: u64, k: usize) {
    let mut z = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (k as u64).wrapping_add(0x632B_E59B_D9B4_E019);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    tch::manual_seed((z ^ (z >> 31)) as i64 & i64::MAX);
}

extern "C" {
    fn mallopt(param: i32, value: i32) -> i32;
    fn malloc_trim(pad: usize) -> i32;
}

const M_TRIM_THRESHOLD: i32 = -1;
const M_MMAP_THRESHOLD: i32 = -3;

/// Whether [`tune_allocator`] has run (a [`TunedAllocator`] then leaves the
/// setting in place when dropped), and how many [`TunedAllocator`]s are alive.
static TUNED_FOREVER: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
static SCOPES: std::sync::Mutex<usize> = std::sync::Mutex::new(0);

fn set_kept_memory() {
    // SAFETY: mallopt only changes allocator parameters (under glibc's arena lock).
    unsafe {
        mallopt(M_MMAP_THRESHOLD, 1 << 30);
        mallopt(M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// Asks Intel MKL, libtorch's matrix library, for its strict reproducibility
/// mode (`MKL_CBWR=AUTO,STRICT`), in which its matrix products give the same
/// bits on any thread count: without it a product with a long inner dimension
/// (a layer's weight gradient over a batch of episodes) is split across the
/// threads and summed in another order. It must come before the first tensor
/// operation, and a user's own `MKL_CBWR` is kept. The offline learners'
/// commands (`macca train`, `sweep`, `bench`) call it; behaviour training does
/// not, so a Medium-Replay re-run of a shipped QMIX or MATD3 run keeps the
/// numbers the shipped policies were trained with.
pub fn strict_blas() {
    if std::env::var_os("MKL_CBWR").is_none() {
        std::env::set_var("MKL_CBWR", "AUTO,STRICT");
    }
}

/// Keeps freed memory in the process (glibc: no `mmap` for blocks under 1 GiB,
/// no trimming): the learners allocate and free the same large tensors every
/// update, and fresh pages from the kernel cost about 8% of an update round.
/// Call it once a job's dataset is in tensors, not before: with glibc's default
/// thresholds the dataset's arrays are mapped and unmapped whole, so that
/// turning them into tensors one by one holds at most one array twice; under
/// this setting their freed blocks, one alignment short of the next tensor's,
/// would stay in the heap beside the tensors (a 1M-transition CN run peaked at
/// 2.1 GB of resident memory that way, 1.0 GB on the settings of this
/// function alone). It lasts for the rest of the process; [`TunedAllocator`]
/// is the same for a stretch of a job.
pub fn tune_allocator() {
    TUNED_FOREVER.store(true, std::sync::atomic::Ordering::SeqCst);
    set_kept_memory();
}

/// [`tune_allocator`]'s setting while the guard lives: for a stretch of a job
/// that allocates the same large tensors again and again and is followed by
/// work that must get its memory back (QMIX's training: each update's padded
/// batch and activations, hundreds of MB on the large maps, were mapped and
/// unmapped every update, a fifth to a quarter of the CPU time in page faults,
/// docs/speed.md; a Medium-Replay dataset is then built from its buffer). When the last guard is dropped,
/// glibc's default thresholds (128 KiB) come back and the freed memory the heap
/// kept is returned to the system (`malloc_trim`), unless [`tune_allocator`]
/// made the setting permanent. The setting changes where memory comes from,
/// never a number.
#[must_use = "the setting lasts only while the guard lives"]
pub struct TunedAllocator(());

impl TunedAllocator {
    pub fn new() -> TunedAllocator {
        let mut n = SCOPES.lock().unwrap_or_else(|e| e.into_inner());
        *n += 1;
        set_kept_memory();
        TunedAllocator(())
    }
}

impl Default for TunedAllocator {
    fn default() -> Self {
        TunedAllocator::new()
    }
}

impl Drop for TunedAllocator {
    fn drop(&mut self) {
        let mut n = SCOPES.lock().unwrap_or_else(|e| e.into_inner());
        *n -= 1;
        if *n == 0 && !TUNED_FOREVER.load(std::sync::atomic::Ordering::SeqCst) {
            // SAFETY: as in `set_kept_memory`; malloc_trim only returns free memory.
            unsafe {
                mallopt(M_MMAP_THRESHOLD, 128 * 1024);
                mallopt(M_TRIM_THRESHOLD, 128 * 1024);
                malloc_trim(0);
            }
        }
    }
}
