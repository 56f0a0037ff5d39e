//! Where an update round's time goes: wall time accumulated per phase on the
//! calling thread (libtorch's CPU ops return when done, so a phase's wall time
//! is its cost). `macca bench train` prints the split; the cost is two clock
//! reads per phase per round.

use std::cell::RefCell;
use std::time::Instant;

/// The phases of a round, in the order they run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Drawing the batch's rows and gathering them.
    Sample,
    /// MACCA's causal-model step and its reward assignment (TCPA), or the
    /// stored assignment's lookup.
    Causal,
    /// The critics' TD targets (target actors and critics, no gradient).
    Target,
    /// The critics' forward pass on the batch's own actions and the TD loss.
    CriticForward,
    /// CQL's sampled actions: the fused logsumexp head, forward and backward.
    CqlSampled,
    /// The critics' backward pass, clip and Adam step.
    CriticStep,
    /// OMAR's zeroth-order search on the critic (no gradient): the fused
    /// passes (values, softmax, the next samples) and the ops around them.
    Search,
    /// The actors' forward pass, loss, backward pass, clip and Adam step
    /// (I-CQL and OMAR; MA-ICQ's update is not split and counts as "other").
    Actor,
    /// The soft target updates.
    TargetUpdate,
    /// The periodic evaluations in the simulator.
    Eval,
    /// Minus the time counted in two phases at once, so that the phases still
    /// add up to the wall time: the critics' and the TD targets' forward passes
    /// and the actors' run as a task of CQL's fused head, and the actors' value
    /// term as a task of OMAR's search (on two threads beside them, on one
    /// before them), inside those phases' time; MACCA's TCPA causal step runs
    /// beside the critics' phases that do not need the rewards.
    Overlap,
}

impl Phase {
    pub const ALL: [Phase; 11] = [
        Phase::Sample,
        Phase::Causal,
        Phase::Target,
        Phase::CriticForward,
        Phase::CqlSampled,
        Phase::CriticStep,
        Phase::Search,
        Phase::Actor,
        Phase::TargetUpdate,
        Phase::Eval,
        Phase::Overlap,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Phase::Sample => "sampling",
            Phase::Causal => "causal step",
            Phase::Target => "TD target",
            Phase::CriticForward => "critic forward",
            Phase::CqlSampled => "CQL sampled actions",
            Phase::CriticStep => "critic backward+step",
            Phase::Search => "OMAR search",
            Phase::Actor => "actor",
            Phase::TargetUpdate => "target update",
            Phase::Eval => "evaluation",
            Phase::Overlap => "overlap",
        }
    }
}

thread_local! {
    static SECONDS: RefCell<[f64; Phase::ALL.len()]> = const { RefCell::new([0.0; Phase::ALL.len()]) };
}

/// Runs `f`, adding its wall time to phase `p` of this thread.
pub(crate) fn timed<T>(p: Phase, f: impl FnOnce() -> T) -> T {
    let start = Instant::now();
    let out = f();
    add_seconds(p, start.elapsed().as_secs_f64());
    out
}

/// Adds `secs` to phase `p` of this thread.
pub(crate) fn add_seconds(p: Phase, secs: f64) {
    SECONDS.with(|s| s.borrow_mut()[p as usize] += secs);
}

/// Seconds per phase, in [`Phase::ALL`]'s order.
pub type Split = [f64; Phase::ALL.len()];

/// Runs `f` and returns, beside its result, the seconds it added to each phase
/// of the thread that ran it, taken off that thread's totals: work that may run
/// on another thread is counted on the caller's with [`add`].
pub(crate) fn carried<T>(f: impl FnOnce() -> T) -> (T, Split) {
    let before = SECONDS.with(|s| *s.borrow());
    let out = f();
    let split = SECONDS.with(|s| {
        let mut s = s.borrow_mut();
        let mut d = [0.0; Phase::ALL.len()];
        for k in 0..d.len() {
            d[k] = s[k] - before[k];
            s[k] = before[k];
        }
        d
    });
    (out, split)
}

/// Adds `split` to this thread's phases.
pub(crate) fn add(split: &Split) {
    SECONDS.with(|s| {
        for (t, x) in s.borrow_mut().iter_mut().zip(split) {
            *t += x;
        }
    });
}

/// Seconds per phase on this thread since the last call, in [`Phase::ALL`]'s
/// order; resets them.
pub fn take() -> Vec<(Phase, f64)> {
    SECONDS.with(|s| {
        let v = std::mem::take(&mut *s.borrow_mut());
        Phase::ALL.iter().map(|&p| (p, v[p as usize])).collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_accumulate_and_reset() {
        let _ = take();
        let x = timed(Phase::Search, || {
            std::thread::sleep(std::time::Duration::from_millis(5));
            7
        });
        assert_eq!(x, 7);
        timed(Phase::Search, || {
            std::thread::sleep(std::time::Duration::from_millis(5))
        });
        let t = take();
        assert!(t[Phase::Search as usize].1 >= 0.01, "{t:?}");
        assert!(t.iter().filter(|(p, _)| *p != Phase::Search).all(|(_, s)| *s == 0.0));
        assert!(take().iter().all(|(_, s)| *s == 0.0), "reset");
    }

    #[test]
    fn carried_seconds_move_to_the_caller() {
        let _ = take();
        let (x, split) = std::thread::scope(|s| {
            s.spawn(|| {
                carried(|| {
                    timed(Phase::Causal, || {
                        std::thread::sleep(std::time::Duration::from_millis(5))
                    })
                })
            })
            .join()
            .expect("no panic")
        });
        assert_eq!(x, ());
        assert!(take().iter().all(|(_, s)| *s == 0.0), "nothing on this thread yet");
        add(&split);
        let t = take();
        assert!(t[Phase::Causal as usize].1 >= 0.005, "{t:?}");
        // On the thread that ran it, the carried seconds are taken off.
        let ms = || std::thread::sleep(std::time::Duration::from_millis(1));
        timed(Phase::Actor, ms);
        let ((), inner) = carried(|| timed(Phase::Search, ms));
        let t = take();
        assert_eq!(t[Phase::Search as usize].1, 0.0);
        assert!(inner[Phase::Search as usize] >= 0.001 && t[Phase::Actor as usize].1 >= 0.001);
    }
}
