//! Names of the joint-state and joint-action dimensions.

use macca_data::Card;
use macca_envs::smac::SmacMap;

/// The map of a SMAC dataset's card, whose feature names the masks take.
fn smac_map(card: &Card) -> Option<SmacMap> {
    card.action_space.n_discrete()?;
    SmacMap::parse(&card.env).ok()
}

/// Names of the `D_s` joint-state dimensions: `agent{i}.{feature}` from the
/// card's `obs_features` when the joint state is the concatenated observations,
/// `s{k}` when the dataset has its own `state` array, and a SMAC map's state
/// names (`ally0.health`, `enemy2.x`, `ally4.last.attack.enemy1`, ...).
pub fn state_feature_names(card: &Card) -> Vec<String> {
    if let Some(info) = smac_map(card).map(SmacMap::info) {
        if card.state_dim == Some(info.state_features.len()) {
            return info.state_features;
        }
    }
    if let Some(s) = card.state_dim {
        return (0..s).map(|k| format!("s{k}")).collect();
    }
    let mut out = Vec::new();
    for (i, names) in card.obs_features.iter().enumerate() {
        for n in names {
            if n.trim().is_empty() {
                out.push(format!("s{}", out.len()));
            } else {
                out.push(format!("agent{i}.{n}"));
            }
        }
    }
    out
}

/// Names of the `D_a = N * A` joint-action dimensions: `agent{i}.act.x` and
/// `agent{i}.act.y` for 2-d actions, `agent{i}.act{k}` otherwise; for a SMAC
/// map's discrete actions, one per action (`agent0.no-op`, `agent2.move.north`,
/// `agent1.attack.enemy0`, `agent9.heal.ally3`).
pub fn action_feature_names(card: &Card) -> Vec<String> {
    if let Some(info) = smac_map(card) {
        let info = info.info();
        return (info.action_names.iter().enumerate())
            .flat_map(|(i, names)| names.iter().map(move |a| format!("agent{i}.{a}")))
            .collect();
    }
    if let Some(k) = card.action_space.n_discrete() {
        return (0..card.n_agents)
            .flat_map(|i| (0..k).map(move |a| format!("agent{i}.action{a}")))
            .collect();
    }
    let a = card.action_space.dim;
    let mut out = Vec::with_capacity(card.n_agents * a);
    for i in 0..card.n_agents {
        for k in 0..a {
            out.push(match (a, k) {
                (2, 0) => format!("agent{i}.act.x"),
                (2, 1) => format!("agent{i}.act.y"),
                _ => format!("agent{i}.act{k}"),
            });
        }
    }
    out
}

/// The agent a joint-state feature belongs to (`ally3.health`, `agent3.pos.x`:
/// agent 3) and whether it is in an agent's last-action block (`ally3.last.*`).
fn owner(name: &str) -> Option<(usize, bool)> {
    let rest = name.strip_prefix("ally").or_else(|| name.strip_prefix("agent"))?;
    let digits = rest.find(|c: char| !c.is_ascii_digit())?;
    let (id, tail) = rest.split_at(digits);
    let tail = tail.strip_prefix('.')?;
    Some((id.parse().ok()?, tail.starts_with("last.")))
}

/// For each of `n` agents, the joint-state dimensions in that agent's frame
/// (MACCA's SMAC `reorder_state_v2`): its own block first, then the other
/// agents' blocks in order, then every dimension of no agent's in its place,
/// then the agents' last-action blocks reordered the same way. `None` where
/// some agent has no block.
pub(crate) fn own_first_order(features: &[String], n: usize) -> Option<Vec<Vec<usize>>> {
    let owners: Vec<Option<(usize, bool)>> = features.iter().map(|f| owner(f)).collect();
    if (0..n).any(|i| !owners.iter().any(|o| matches!(o, Some((j, false)) if *j == i))) {
        return None;
    }
    let block = |i: usize, last: bool| -> Vec<usize> {
        (0..features.len()).filter(|&k| owners[k] == Some((i, last))).collect()
    };
    Some(
        (0..n)
            .map(|i| {
                let order_of = |last: bool| -> Vec<usize> {
                    std::iter::once(i)
                        .chain((0..n).filter(|&j| j != i))
                        .flat_map(|j| block(j, last))
                        .collect()
                };
                let mut v = order_of(false);
                v.extend((0..features.len()).filter(|&k| owners[k].is_none_or(|(j, _)| j >= n)));
                v.extend(order_of(true));
                v
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_own_first_order_puts_each_agents_blocks_first() {
        let f: Vec<String> = [
            "ally0.health",
            "ally0.x",
            "ally1.health",
            "ally1.x",
            "enemy0.health",
            "ally0.last.no-op",
            "ally1.last.no-op",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let o = own_first_order(&f, 2).unwrap();
        assert_eq!(o[0], vec![0, 1, 2, 3, 4, 5, 6]);
        assert_eq!(o[1], vec![2, 3, 0, 1, 4, 6, 5]);
        assert!(own_first_order(&f, 3).is_none(), "no block of agent 2");
        let plain: Vec<String> = (0..4).map(|k| format!("s{k}")).collect();
        assert!(own_first_order(&plain, 2).is_none());
    }
}
