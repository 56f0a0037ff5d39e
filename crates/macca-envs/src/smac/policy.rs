//! Policies for SMAC battles: uniform over the available actions, and a
//! scripted "focus the weakest enemy in range, else advance" (Medivacs heal the
//! most damaged ally in range, else follow their group); a "spread" variant
//! (each agent its own target) for comparisons.

use super::env::{SmacEnv, N_ACTIONS_NO_ATTACK};
use crate::rng::Rng;

/// How the agents choose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SmacPolicy {
    /// Uniform over the available actions.
    Random,
    /// Every agent attacks the available enemy with the least health plus
    /// shield, else moves toward the nearest living enemy.
    Focus,
    /// Agent `i` attacks the `i`-th available enemy (counting round), else advances.
    Spread,
}

impl SmacPolicy {
    pub fn parse(s: &str) -> Option<SmacPolicy> {
        match s {
            "random" => Some(SmacPolicy::Random),
            "scripted" | "focus" => Some(SmacPolicy::Focus),
            "spread" => Some(SmacPolicy::Spread),
            _ => None,
        }
    }

    /// Every agent's action for `env` (each one available).
    pub fn act(self, env: &SmacEnv, rng: &mut Rng, out: &mut [usize]) {
        let na = env.n_actions();
        let mut avail = [0u8; 64];
        for (i, a) in out.iter_mut().enumerate() {
            env.avail_into(i, &mut avail[..na]);
            let choices: Vec<usize> = (0..na).filter(|&k| avail[k] == 1).collect();
            *a = match self {
                SmacPolicy::Random => choices[(rng.next_u64() % choices.len() as u64) as usize],
                SmacPolicy::Focus | SmacPolicy::Spread => scripted(env, i, &avail[..na], self == SmacPolicy::Spread),
            };
        }
    }
}

/// The move action toward `(tx, ty)` among the available ones (no-op when dead,
/// stop when no move helps).
fn toward(avail: &[u8], dx: f32, dy: f32) -> usize {
    let mut moves = [(2usize, dy), (3, -dy), (4, dx), (5, -dx)];
    moves.sort_by(|a, b| b.1.total_cmp(&a.1));
    moves
        .iter()
        .find(|(k, gain)| *gain > 0.0 && avail[*k] == 1)
        .map(|(k, _)| *k)
        .unwrap_or(1)
}

fn scripted(env: &SmacEnv, agent: usize, avail: &[u8], spread: bool) -> usize {
    let units = env.units();
    let u = &units[agent];
    if !u.alive {
        return 0;
    }
    let n_agents = env.n_agents();
    if u.stats.heals() {
        // The most damaged ally in range, else toward the other allies.
        let target = (0..n_agents)
            .filter(|&j| avail.get(N_ACTIONS_NO_ATTACK + j) == Some(&1))
            .min_by(|&a, &b| (units[a].hp / units[a].stats.hp).total_cmp(&(units[b].hp / units[b].stats.hp)))
            .filter(|&j| units[j].hp < units[j].stats.hp);
        if let Some(j) = target {
            return N_ACTIONS_NO_ATTACK + j;
        }
        let live: Vec<_> = units[..n_agents]
            .iter()
            .filter(|v| v.alive && !v.stats.heals())
            .collect();
        if live.is_empty() {
            return 1;
        }
        let (cx, cy) = (
            live.iter().map(|v| v.x).sum::<f32>() / live.len() as f32,
            live.iter().map(|v| v.y).sum::<f32>() / live.len() as f32,
        );
        if (cx - u.x).abs() + (cy - u.y).abs() < 1.0 {
            return 1;
        }
        return toward(avail, cx - u.x, cy - u.y);
    }
    let targets: Vec<usize> = (0..env.n_enemies())
        .filter(|&e| avail[N_ACTIONS_NO_ATTACK + e] == 1)
        .filter(|&e| {
            let v = &units[n_agents + e];
            !v.stats.air || u.stats.hits_air
        })
        .collect();
    if !targets.is_empty() {
        let e = if spread {
            targets[agent % targets.len()]
        } else {
            *targets
                .iter()
                .min_by(|&&a, &&b| {
                    let (va, vb) = (&units[n_agents + a], &units[n_agents + b]);
                    (va.hp + va.shield).total_cmp(&(vb.hp + vb.shield))
                })
                .expect("non-empty")
        };
        return N_ACTIONS_NO_ATTACK + e;
    }
    // Advance toward the nearest living enemy.
    let nearest = units[n_agents..].iter().filter(|v| v.alive).min_by(|a, b| {
        let da = (a.x - u.x).powi(2) + (a.y - u.y).powi(2);
        let db = (b.x - u.x).powi(2) + (b.y - u.y).powi(2);
        da.total_cmp(&db)
    });
    match nearest {
        Some(v) => toward(avail, v.x - u.x, v.y - u.y),
        None => 1,
    }
}
