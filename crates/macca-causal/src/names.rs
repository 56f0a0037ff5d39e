//! Names of the joint-state and joint-action dimensions.

use macca_data::Card;

/// Names of the `D_s` joint-state dimensions: `agent{i}.{feature}` from the
/// card's `obs_features` when the joint state is the concatenated observations,
/// `s{k}` when the dataset has its own `state` array.
pub fn state_feature_names(card: &Card) -> Vec<String> {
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
/// `agent{i}.act.y` for 2-d actions, `agent{i}.act{k}` otherwise.
pub fn action_feature_names(card: &Card) -> Vec<String> {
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
