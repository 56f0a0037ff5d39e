//! # macca-nn
//!
//! The neural parts of macca on tch (libtorch 2.11): networks batched over agents,
//! behaviour policies and their online trainer.

pub mod actors;
pub mod behaviour;
pub mod matd3;
pub mod nets;
pub mod optim;

/// Errors of the neural-network crate; each is a one-line message.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// Input the user supplied is wrong (exit code 2 at the CLI).
    #[error("{0}")]
    BadInput(String),
    #[error("{0}")]
    Io(String),
    #[error(transparent)]
    Env(#[from] macca_envs::EnvError),
    #[error("{0}")]
    Diverged(String),
}

/// Sets libtorch's intra-op thread count (call once, early).
pub fn set_threads(threads: usize) {
    tch::set_num_threads(threads.max(1) as i32);
}

extern "C" {
    fn mallopt(param: i32, value: i32) -> i32;
}

/// Keeps freed memory in the process (glibc: no `mmap` for blocks under 1 GiB,
/// no trimming): the learners allocate and free the same large tensors every
/// update, and fresh pages from the kernel cost about 8% of an update round.
pub fn tune_allocator() {
    const M_TRIM_THRESHOLD: i32 = -1;
    const M_MMAP_THRESHOLD: i32 = -3;
    // SAFETY: mallopt only changes allocator parameters; called before threads start.
    unsafe {
        mallopt(M_MMAP_THRESHOLD, 1 << 30);
        mallopt(M_TRIM_THRESHOLD, i32::MAX);
    }
}
