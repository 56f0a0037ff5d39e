//! Signals that ask a long job to checkpoint and stop instead of killing it.

extern "C" fn on_stop_signal(_: i32) {
    macca_learn::run::request_stop();
}

extern "C" {
    fn signal(signum: i32, handler: extern "C" fn(i32)) -> usize;
}

/// From now on the given signals ask the running job to checkpoint and stop
/// (`macca_learn::run::request_stop`) instead of killing the process.
pub(crate) fn stop_on_signals(signals: &[i32]) {
    for &s in signals {
        // SAFETY: the handler only stores an atomic (async-signal-safe).
        unsafe {
            signal(s, on_stop_signal);
        }
    }
}

pub(crate) const SIGINT: i32 = 2;
pub(crate) const SIGUSR1: i32 = 10;
pub(crate) const SIGTERM: i32 = 15;
