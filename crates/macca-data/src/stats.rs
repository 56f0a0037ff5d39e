//! Episodes and returns computed from the arrays, and normalised scores.

use std::ops::Range;

use crate::card::{Metric, ReturnStats, Returns};

/// The transitions of each episode, in order. An episode ends where
/// `terminals` or `truncations` is 1; transitions after the last end (an
/// unfinished episode) form a final range too.
pub fn episode_ranges(terminals: &[u8], truncations: &[u8]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for (t, (&a, &b)) in terminals.iter().zip(truncations).enumerate() {
        if a != 0 || b != 0 {
            out.push(start..t + 1);
            start = t + 1;
        }
    }
    let n = terminals.len().min(truncations.len());
    if start < n {
        out.push(start..n);
    }
    out
}

/// Per-episode returns on the card's evaluation metric and on the team reward.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeReturns {
    pub metric: Vec<f64>,
    pub team: Vec<f64>,
    pub lengths: Vec<usize>,
}

impl EpisodeReturns {
    /// Computes the returns of each of `episodes` (sums in float64).
    /// `individual` is `[T, n_agents]`; it may be `None` only for [`Metric::Team`].
    pub(crate) fn compute(
        episodes: &[Range<usize>],
        metric: Metric,
        team: &[f32],
        individual: Option<&[f32]>,
        n_agents: usize,
    ) -> EpisodeReturns {
        let mut out = EpisodeReturns {
            metric: Vec::with_capacity(episodes.len()),
            team: Vec::with_capacity(episodes.len()),
            lengths: Vec::with_capacity(episodes.len()),
        };
        for r in episodes {
            let team_ret: f64 = team[r.clone()].iter().map(|&v| v as f64).sum();
            let metric_ret = match (metric, individual) {
                // The win rate's per-episode metric comes from `battle_won`
                // (Dataset::episode_returns); the team return stands in here.
                (Metric::Team | Metric::WinRate, _) | (_, None) => team_ret,
                (Metric::MeanIndividual, Some(ind)) => r
                    .clone()
                    .map(|t| {
                        ind[t * n_agents..(t + 1) * n_agents]
                            .iter()
                            .map(|&v| v as f64)
                            .sum::<f64>()
                            / n_agents as f64
                    })
                    .sum(),
                (Metric::Agent0Individual, Some(ind)) => r.clone().map(|t| ind[t * n_agents] as f64).sum(),
            };
            out.metric.push(metric_ret);
            out.team.push(team_ret);
            out.lengths.push(r.len());
        }
        out
    }

    /// Mean, std, min and max of both returns.
    pub fn stats(&self) -> Returns {
        Returns {
            metric: ReturnStats::of(&self.metric),
            team: ReturnStats::of(&self.team),
        }
    }
}

/// `100 (score - random) / (expert - random)`: 0 at the random policy's
/// score, 100 at the expert's. `None` when the two reference scores are equal
/// or any input is not finite.
pub fn normalised_score(score: f64, random: f64, expert: f64) -> Option<f64> {
    let span = expert - random;
    if !(score.is_finite() && random.is_finite() && expert.is_finite()) || span == 0.0 {
        return None;
    }
    Some(100.0 * (score - random) / span)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_follow_either_flag_and_keep_an_unfinished_tail() {
        let term = [0, 0, 1, 0, 0, 0, 0];
        let trunc = [0, 0, 0, 0, 1, 0, 0];
        assert_eq!(episode_ranges(&term, &trunc), vec![0..3, 3..5, 5..7]);
        assert_eq!(episode_ranges(&[1], &[1]), vec![0..1]);
    }

    #[test]
    fn returns_on_each_metric() {
        let eps = vec![0..2, 2..3];
        let team = [1.0, 2.0, 3.0];
        let ind = [1.0, 3.0, 0.0, 2.0, 5.0, 7.0];
        let m = EpisodeReturns::compute(&eps, Metric::MeanIndividual, &team, Some(&ind), 2);
        assert_eq!(m.metric, vec![3.0, 6.0]);
        assert_eq!(m.team, vec![3.0, 3.0]);
        assert_eq!(m.lengths, vec![2, 1]);
        let a = EpisodeReturns::compute(&eps, Metric::Agent0Individual, &team, Some(&ind), 2);
        assert_eq!(a.metric, vec![1.0, 5.0]);
        let t = EpisodeReturns::compute(&eps, Metric::Team, &team, None, 2);
        assert_eq!(t.metric, t.team);
        let s = m.stats().metric;
        assert_eq!((s.mean, s.std, s.min, s.max), (4.5, 1.5, 3.0, 6.0));
    }

    #[test]
    fn normalised_score_is_0_at_random_and_100_at_expert() {
        assert_eq!(normalised_score(-10.0, -10.0, 30.0), Some(0.0));
        assert_eq!(normalised_score(30.0, -10.0, 30.0), Some(100.0));
        assert_eq!(normalised_score(10.0, -10.0, 30.0), Some(50.0));
        assert_eq!(normalised_score(1.0, 2.0, 2.0), None);
        assert_eq!(normalised_score(f64::NAN, 0.0, 1.0), None);
    }
}
