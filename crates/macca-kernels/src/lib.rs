//! # macca-kernels
//!
//! The fused CPU kernels of the critics' many-action passes, in plain Rust
//! (no libtorch): a two-hidden-layer value head evaluated on many action rows
//! per observation while they sit in registers and cache ([`fused`]), its
//! log-sum-exp over the rows with the gradients CQL needs ([`fused_grad`]),
//! OMAR's zeroth-order search in one parallel pass per iteration
//! ([`fused_search`]), the shapes and parameters they share ([`head`]), the
//! thread pool that runs them beside other work ([`pool`]), and a probe of the
//! code paths' speed ([`probe`]). Each kernel has a portable path, an AVX2 +
//! FMA path for 64 hidden units (`avx2`) and an AVX-512 one, chosen per
//! process ([`fused::KernelPath`]); the paths agree to rounding, and a
//! kernel's numbers do not depend on the thread count.
//!
//! `macca-nn`'s critics call these on their tensors' memory.

#[cfg(target_arch = "x86_64")]
mod avx2;
pub mod fused;
pub mod fused_grad;
pub mod fused_search;
pub mod head;
pub mod pool;
pub mod probe;
