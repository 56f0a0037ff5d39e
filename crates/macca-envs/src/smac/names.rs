//! Feature names of every observation, state and action dimension (as the
//! particle scenarios have them), so that causal heatmaps can be read.

use super::env::{SmacEnv, N_ACTIONS_NO_ATTACK};
use super::maps::SmacMap;
use super::units::Stats;

/// The type names of the unit-type bits, in slot order, for allies or enemies.
fn type_names(map: SmacMap, ally: bool) -> Vec<String> {
    let tb = map.unit_type_bits();
    let mut names = vec![String::new(); tb];
    let kinds = if ally { map.agents() } else { map.enemies() };
    for k in kinds {
        let slot = map.type_id(k, ally);
        if slot < tb {
            names[slot] = Stats::of(k, ally).name().to_string();
        }
    }
    names
}

fn unit_feats(prefix: &str, first: &[&str], shield: bool, types: &[String]) -> Vec<String> {
    let mut v: Vec<String> = first.iter().map(|f| format!("{prefix}.{f}")).collect();
    v.push(format!("{prefix}.health"));
    if shield {
        v.push(format!("{prefix}.shield"));
    }
    v.extend(types.iter().map(|t| format!("{prefix}.type.{t}")));
    v
}

/// The names of agent `agent`'s observation: `move.north` .. `move.west`,
/// `enemy3.health`, `ally1.dx` (allies named by agent id), `own.health`, ...
pub fn obs_names(env: &SmacEnv, agent: usize) -> Vec<String> {
    let map = env.map();
    let (ta, te) = (type_names(map, true), type_names(map, false));
    let mut v: Vec<String> = ["move.north", "move.south", "move.east", "move.west"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let first = if env.agent_kind(agent) == super::units::Kind::Medivac {
        "healable"
    } else {
        "attackable"
    };
    for e in 0..env.n_enemies() {
        v.extend(unit_feats(
            &format!("enemy{e}"),
            &[first, "dist", "dx", "dy"],
            map.protoss(false),
            &te,
        ));
    }
    for j in (0..env.n_agents()).filter(|&j| j != agent) {
        v.extend(unit_feats(
            &format!("ally{j}"),
            &["visible", "dist", "dx", "dy"],
            map.protoss(true),
            &ta,
        ));
    }
    v.extend(unit_feats("own", &[], map.protoss(true), &ta));
    v
}

/// The name of action `a` of agent `agent`.
pub fn action_name(env: &SmacEnv, agent: usize, a: usize) -> String {
    match a {
        0 => "no-op".into(),
        1 => "stop".into(),
        2 => "move.north".into(),
        3 => "move.south".into(),
        4 => "move.east".into(),
        5 => "move.west".into(),
        k if env.agent_kind(agent) == super::units::Kind::Medivac => {
            format!("heal.ally{}", k - N_ACTIONS_NO_ATTACK)
        }
        k => format!("attack.enemy{}", k - N_ACTIONS_NO_ATTACK),
    }
}

/// The names of the state: `ally0.health`, `ally0.cooldown` (a Medivac's
/// `energy`), `ally0.x`, ..., `enemy2.shield`, ..., `ally4.last.attack.enemy1`.
pub fn state_names(env: &SmacEnv) -> Vec<String> {
    let map = env.map();
    let (ta, te) = (type_names(map, true), type_names(map, false));
    let mut v = Vec::new();
    for i in 0..env.n_agents() {
        let p = format!("ally{i}");
        let second = if env.agent_kind(i) == super::units::Kind::Medivac {
            "energy"
        } else {
            "cooldown"
        };
        v.push(format!("{p}.health"));
        v.push(format!("{p}.{second}"));
        v.push(format!("{p}.x"));
        v.push(format!("{p}.y"));
        if map.protoss(true) {
            v.push(format!("{p}.shield"));
        }
        v.extend(ta.iter().map(|t| format!("{p}.type.{t}")));
    }
    for e in 0..env.n_enemies() {
        let p = format!("enemy{e}");
        v.push(format!("{p}.health"));
        v.push(format!("{p}.x"));
        v.push(format!("{p}.y"));
        if map.protoss(false) {
            v.push(format!("{p}.shield"));
        }
        v.extend(te.iter().map(|t| format!("{p}.type.{t}")));
    }
    for i in 0..env.n_agents() {
        for a in 0..env.n_actions() {
            v.push(format!("ally{i}.last.{}", action_name(env, i, a)));
        }
    }
    v
}
