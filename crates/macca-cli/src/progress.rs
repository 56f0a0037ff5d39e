//! Progress bars (indicatif) shared by the long-running commands.

use indicatif::{ProgressBar, ProgressStyle};
use macca_behaviour::matd3::{EvalPoint, Progress};

/// A bar counting items, hidden when stderr is not a terminal.
pub(crate) fn bar(total: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(total);
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{bar:30}}] {{human_pos}}/{{human_len}} {what} ({{per_sec}}, eta {{eta}}) {{msg}}"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb
}

/// Behaviour-training progress: a bar over transitions, a line per evaluation.
pub(crate) struct TrainBar {
    pub pb: ProgressBar,
    pub quiet: bool,
}

impl Progress for TrainBar {
    fn transitions(&mut self, done: usize, total: usize) {
        self.pb.set_length(total as u64);
        self.pb.set_position(done as u64);
    }
    fn eval(&mut self, p: &EvalPoint) {
        self.pb.set_message(format!("return {:.1}", p.ret));
        if !self.quiet {
            let line = format!(
                "eval at {:>8} transitions ({:>6} update rounds): return {:8.2}",
                p.transitions, p.update_rounds, p.ret
            );
            if self.pb.is_hidden() {
                eprintln!("{line}");
            } else {
                self.pb.println(line);
            }
        }
    }
}

impl macca_behaviour::qmix::QmixProgress for TrainBar {
    /// After Ctrl-C or TERM (see `behaviour_cmd`), the run checkpoints and stops.
    fn interrupted(&mut self) -> bool {
        macca_learn::run::stop_requested()
    }
    fn steps(&mut self, done: usize, total: usize) {
        self.pb.set_length(total as u64);
        self.pb.set_position(done as u64);
    }
    fn measured(&mut self, steps: usize, g: &macca_behaviour::qmix::Greedy) {
        let line = format!(
            "tiers: the snapshot at {steps:>9} steps over {:>4} greedy battles: win rate {:.3}, return {:6.2}, length {:5.1}",
            g.episodes, g.win_rate, g.mean_return, g.mean_length
        );
        self.pb.set_message(format!("measuring the snapshot at {steps} steps"));
        if !self.quiet {
            if self.pb.is_hidden() {
                eprintln!("{line}");
            } else {
                self.pb.println(line);
            }
        }
    }
    fn eval(&mut self, p: &macca_behaviour::qmix::QmixPoint) {
        self.pb.set_message(format!("win rate {:.2}", p.win_rate));
        if !self.quiet {
            let line = format!(
                "eval at {:>9} steps ({:>6} updates, ε {:.3}): greedy win rate {:.3}, return {:6.2}, length {:5.1}, TD loss {}",
                p.steps,
                p.updates,
                p.epsilon,
                p.win_rate,
                p.mean_return,
                p.mean_length,
                p.loss.map_or("-".into(), |l| format!("{l:.4}"))
            );
            if self.pb.is_hidden() {
                eprintln!("{line}");
            } else {
                self.pb.println(line);
            }
        }
    }
}
