//! The fork's `simple_world.py` (`world`): three predators (the controlled
//! agents) and one prey, with an obstacle, two foods and two forests.
//! `world-credit` is the same world with each predator's own reward.

use super::tag::{other_agent_features, predators, predators_and_prey, prey_reward_base, PREY};
use super::{is_collision, ObsWriter, Real, Rules};
use crate::core::{Entity, Layout, State, StateMut};
use crate::rng::Rng;

const OBSTACLE: usize = PREY + 1;
const FOOD: [usize; 2] = [PREY + 2, PREY + 3];
const FOREST: [usize; 2] = [PREY + 4, PREY + 5];

/// Predators as in `pp`; the prey is smaller (0.045). Entity order after the
/// agents: obstacle (0.2, collides), food 0 and 1 (0.03), forest 0 and 1 (0.3).
/// Every agent is a "leader" in the fork, so forests never hide anyone. With
/// `credit` (`world-credit`) each predator earns its own reward.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldScn {
    layout: Layout,
    credit: bool,
}

impl Default for WorldScn {
    fn default() -> Self {
        Self::new()
    }
}

impl WorldScn {
    /// The fork's `simple_world` (`world`).
    pub(crate) fn new() -> Self {
        Self::with_credit(false)
    }

    /// Whether each predator earns its own reward (`world-credit`).
    pub(crate) fn credit(&self) -> bool {
        self.credit
    }

    /// `world` (`credit` false) or `world-credit`.
    pub(crate) fn with_credit(credit: bool) -> Self {
        let landmarks = vec![
            Entity::landmark("landmark 0", 0.2, true),
            Entity::landmark("food 0", 0.03, false),
            Entity::landmark("food 1", 0.03, false),
            Entity::landmark("forest 0", 0.3, false),
            Entity::landmark("forest 1", 0.3, false),
        ];
        WorldScn {
            layout: Layout::new(predators_and_prey(0.045), landmarks),
            credit,
        }
    }
}

impl Rules for WorldScn {
    fn layout(&self) -> &Layout {
        &self.layout
    }

    fn obs_dims(&self) -> Vec<usize> {
        vec![24, 24, 24, 22]
    }

    fn feature_names(&self, agent: usize) -> Vec<String> {
        let mut f: Vec<String> = ["vel.x", "vel.y", "pos.x", "pos.y"].map(String::from).into();
        for name in ["obstacle0", "food0", "food1", "forest0", "forest1"] {
            f.push(format!("{name}.dx"));
            f.push(format!("{name}.dy"));
        }
        other_agent_features(agent, &mut f);
        f.push("in_forest0".into());
        f.push("in_forest1".into());
        f
    }

    fn reset(&self, rng: &mut Rng, st: &mut StateMut<'_>) {
        super::tag::reset_agents_and_landmarks(&self.layout, rng, st);
    }

    fn observe<R: Real>(&self, st: State<'_>, i: usize, out: &mut [R]) {
        let mut w = ObsWriter::new(out);
        let (x, y) = (st.px[i], st.py[i]);
        w.push2(st.vx[i], st.vy[i]);
        w.push2(x, y);
        for l in OBSTACLE..=FOREST[1] {
            w.push2(st.px[l] - x, st.py[l] - y);
        }
        for j in (0..=PREY).filter(|&j| j != i) {
            w.push2(st.px[j] - x, st.py[j] - y);
        }
        if i != PREY {
            w.push2(st.vx[PREY], st.vy[PREY]);
        }
        for f in FOREST {
            w.push(if is_collision(&self.layout, &st, i, f) {
                1.0
            } else {
                -1.0
            });
        }
    }

    fn rewards(&self, st: State<'_>, out: &mut [f64]) -> f64 {
        let team = predators(&self.layout, &st, 5.0, self.credit, out);
        let mut rew = prey_reward_base(&self.layout, &st, 5.0, 2.0);
        for f in FOOD {
            if is_collision(&self.layout, &st, PREY, f) {
                rew += 2.0;
            }
        }
        rew += 0.05 * st.dist(FOOD[0], PREY).min(st.dist(FOOD[1], PREY));
        out[PREY] = rew;
        team
    }
}
