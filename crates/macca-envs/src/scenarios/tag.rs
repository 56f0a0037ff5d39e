//! Predator-Prey: the fork's `simple_tag.py` (`pp`). Three predators (the
//! controlled agents) chase one prey among two obstacles. `pp-credit` is the
//! same world with each predator's own reward (see [`own_predator_rewards`]).

use super::{bound, is_collision, ObsWriter, Real, Rules};
use crate::core::{Entity, Layout, State, StateMut};
use crate::rng::Rng;

pub(crate) const N_PRED: usize = 3;
pub(crate) const PREY: usize = 3;

/// Predators: size 0.075, accel 3, max speed 1. Prey: size 0.05, accel 4, max
/// speed 1.3. Obstacles: size 0.2, collide. With `credit` (`pp-credit`) each
/// predator earns its own reward instead of the fork's shared one.
#[derive(Clone, Debug, PartialEq)]
pub struct Tag {
    layout: Layout,
    credit: bool,
}

impl Default for Tag {
    fn default() -> Self {
        Self::new()
    }
}

pub(crate) fn predators_and_prey(prey_size: f64) -> Vec<Entity> {
    (0..=N_PRED)
        .map(|i| {
            let adversary = i < N_PRED;
            let mut e = Entity::agent(format!("agent {i}"), if adversary { 0.075 } else { prey_size });
            e.accel = Some(if adversary { 3.0 } else { 4.0 });
            e.max_speed = Some(if adversary { 1.0 } else { 1.3 });
            e
        })
        .collect()
}

/// Names of the relative positions of the other agents, and the prey's velocity.
pub(crate) fn other_agent_features(agent: usize, f: &mut Vec<String>) {
    for j in (0..=N_PRED).filter(|&j| j != agent) {
        f.push(format!("other{j}.dx"));
        f.push(format!("other{j}.dy"));
    }
    if agent != PREY {
        f.push(format!("other{PREY}.vel.x"));
        f.push(format!("other{PREY}.vel.y"));
    }
}

/// Shaped predator reward (the same for every predator): minus 0.1 times each
/// predator's distance to the prey, plus `catch` for each touching pair.
pub(crate) fn predator_reward(layout: &Layout, st: &State<'_>, catch: f64) -> f64 {
    let mut rew = 0.0;
    for adv in 0..N_PRED {
        rew -= 0.1 * st.dist(PREY, adv);
    }
    for adv in 0..N_PRED {
        if is_collision(layout, st, PREY, adv) {
            rew += catch;
        }
    }
    rew
}

/// The credit variants' predator rewards: predator i earns minus 0.1 times its
/// own distance to the prey, plus `catch` when it touches the prey itself. Their
/// sum is [`predator_reward`], the fork's shared reward (which the variants
/// keep, in the fork's order of summation, as their team reward).
pub(crate) fn own_predator_rewards(layout: &Layout, st: &State<'_>, catch: f64, out: &mut [f64]) {
    for (adv, r) in out.iter_mut().enumerate().take(N_PRED) {
        *r = -0.1 * st.dist(PREY, adv)
            + if is_collision(layout, st, PREY, adv) {
                catch
            } else {
                0.0
            };
    }
}

/// The predators' rewards into `out[..N_PRED]` and the team reward: the fork's
/// shared reward for every predator (team: three times it), or with `credit`
/// each predator's own (team: the shared reward, their sum).
pub(crate) fn predators(layout: &Layout, st: &State<'_>, catch: f64, credit: bool, out: &mut [f64]) -> f64 {
    let pred = predator_reward(layout, st, catch);
    if credit {
        own_predator_rewards(layout, st, catch, out);
        pred
    } else {
        out[..N_PRED].fill(pred);
        (pred + pred) + pred
    }
}

/// The prey's shaped distance term, catch penalty and `bound_scale * bound(|x|)`.
pub(crate) fn prey_reward_base(layout: &Layout, st: &State<'_>, caught: f64, bound_scale: f64) -> f64 {
    let mut rew = 0.0;
    for adv in 0..N_PRED {
        rew += 0.1 * st.dist(PREY, adv);
    }
    for adv in 0..N_PRED {
        if is_collision(layout, st, adv, PREY) {
            rew -= caught;
        }
    }
    for x in [st.px[PREY].abs(), st.py[PREY].abs()] {
        rew -= bound_scale * bound(x);
    }
    rew
}

/// The fork's reset of `simple_tag` and `simple_world`: agents uniform in
/// [-1, 1]², landmarks in [-0.9, 0.9]², all at rest, in entity order.
pub(crate) fn reset_agents_and_landmarks(layout: &Layout, rng: &mut Rng, st: &mut StateMut<'_>) {
    for i in 0..layout.n_entities() {
        let r = if i <= PREY { 1.0 } else { 0.9 };
        st.px[i] = rng.uniform(-r, r);
        st.py[i] = rng.uniform(-r, r);
        st.vx[i] = 0.0;
        st.vy[i] = 0.0;
    }
}

impl Tag {
    /// The fork's `simple_tag` (`pp`).
    pub(crate) fn new() -> Self {
        Self::with_credit(false)
    }

    /// `pp` (`credit` false) or `pp-credit`.
    pub(crate) fn with_credit(credit: bool) -> Self {
        let landmarks = (0..2)
            .map(|i| Entity::landmark(format!("landmark {i}"), 0.2, true))
            .collect();
        Tag {
            layout: Layout::new(predators_and_prey(0.05), landmarks),
            credit,
        }
    }

    /// Whether each predator earns its own reward (`pp-credit`).
    pub(crate) fn credit(&self) -> bool {
        self.credit
    }
}

impl Rules for Tag {
    fn layout(&self) -> &Layout {
        &self.layout
    }

    fn obs_dims(&self) -> Vec<usize> {
        vec![16, 16, 16, 14]
    }

    fn feature_names(&self, agent: usize) -> Vec<String> {
        let mut f: Vec<String> = ["vel.x", "vel.y", "pos.x", "pos.y"].map(String::from).into();
        for l in 0..2 {
            f.push(format!("landmark{l}.dx"));
            f.push(format!("landmark{l}.dy"));
        }
        other_agent_features(agent, &mut f);
        f
    }

    fn reset(&self, rng: &mut Rng, st: &mut StateMut<'_>) {
        reset_agents_and_landmarks(&self.layout, rng, st);
    }

    fn observe<R: Real>(&self, st: State<'_>, i: usize, out: &mut [R]) {
        let mut w = ObsWriter::new(out);
        let (x, y) = (st.px[i], st.py[i]);
        w.push2(st.vx[i], st.vy[i]);
        w.push2(x, y);
        for l in PREY + 1..PREY + 3 {
            w.push2(st.px[l] - x, st.py[l] - y);
        }
        for j in (0..=PREY).filter(|&j| j != i) {
            w.push2(st.px[j] - x, st.py[j] - y);
        }
        if i != PREY {
            w.push2(st.vx[PREY], st.vy[PREY]);
        }
    }

    fn rewards(&self, st: State<'_>, out: &mut [f64]) -> f64 {
        let team = predators(&self.layout, &st, 10.0, self.credit, out);
        out[PREY] = prey_reward_base(&self.layout, &st, 10.0, 1.0);
        team
    }
}
