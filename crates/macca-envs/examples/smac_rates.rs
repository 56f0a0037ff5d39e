//! Win rates of the built-in SMAC policies on every map (a quick look).
use macca_envs::smac::{rollouts, SmacMap, SmacPolicy};

fn main() {
    let episodes: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(200);
    for map in SmacMap::ALL {
        for p in [SmacPolicy::Random, SmacPolicy::Focus, SmacPolicy::Spread] {
            let r = rollouts(map, p, episodes, 0);
            println!(
                "{:>9} {:>8}: win {:.3} loss {:.3} draw {:.3} timeout {:.3} return {:.2} length {:.1}",
                r.map, r.policy, r.win_rate, r.loss_rate, r.draw_rate, r.timeout_rate, r.mean_return, r.mean_length
            );
        }
    }
}
