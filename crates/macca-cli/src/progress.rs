//! Progress bars (indicatif) shared by the long-running commands.

use indicatif::{ProgressBar, ProgressStyle};
use macca_behaviour::matd3::{EvalPoint, Progress};

/// A bar counting items, hidden when stderr is not a terminal.
pub fn bar(total: u64, what: &str) -> ProgressBar {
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
pub struct TrainBar {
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
