//! Cooperative Navigation: the fork's `simple_spread.py` (`cn`), and the paper's
//! non-additive variant (`cn-sparse`).

use super::{is_collision, ObsWriter, Real, Rules};
use crate::core::{Entity, Layout, State, StateMut, MAX_ENTITIES};
use crate::rng::Rng;
use crate::EnvError;

/// N agents (size 0.15, silent, communication dimension 2) and N landmarks that
/// do not collide. Reward of agent i: `sum_l min(1 / min_a |a - l|, 10)` minus 5
/// for each other agent it overlaps.
#[derive(Clone, Debug, PartialEq)]
pub struct Spread {
    layout: Layout,
    n: usize,
    boundary: f64,
    sparse: Option<f64>,
}

/// The fork's communication dimension (its silent agents observe zeros).
const DIM_C: usize = 2;

impl Spread {
    /// `n_agents` agents and as many landmarks; `sparse` = Some(threshold) makes the
    /// non-additive `cn-sparse` team reward.
    pub fn new(n_agents: usize, sparse: Option<f64>) -> Result<Self, EnvError> {
        if n_agents == 0 || n_agents > 10 || 2 * n_agents > MAX_ENTITIES {
            return Err(EnvError::Invalid(format!(
                "simple_spread supports 1 to 10 agents, got {n_agents}"
            )));
        }
        if let Some(h) = sparse {
            if !(h.is_finite() && h > 0.0) {
                return Err(EnvError::Invalid(format!(
                    "cn-sparse threshold must be a positive number, got {h}"
                )));
            }
        }
        let agents = (0..n_agents)
            .map(|i| Entity::agent(format!("agent {i}"), 0.15))
            .collect();
        let landmarks = (0..n_agents)
            .map(|i| Entity::landmark(format!("landmark {i}"), 0.05, false))
            .collect();
        Ok(Spread {
            layout: Layout::new(agents, landmarks),
            n: n_agents,
            boundary: if n_agents <= 3 { 1.0 } else { 2.0 },
            sparse,
        })
    }

    pub(crate) fn n_agents(&self) -> usize {
        self.n
    }
    pub(crate) fn sparse_threshold(&self) -> Option<f64> {
        self.sparse
    }

    /// Whether the agents cover distinct landmarks one-to-one, each closer than `h`.
    fn covered(&self, st: &State<'_>, h: f64) -> bool {
        let n = self.n;
        // reach[i]: bitmask of landmarks within h of agent i.
        let mut reach = [0u32; MAX_ENTITIES];
        for (i, r) in reach.iter_mut().enumerate().take(n) {
            for l in 0..n {
                if st.dist(i, n + l) < h {
                    *r |= 1 << l;
                }
            }
        }
        // Bipartite matching by augmenting paths (n <= 10).
        let mut owner = [usize::MAX; MAX_ENTITIES];
        fn augment(i: usize, reach: &[u32], owner: &mut [usize], seen: &mut u32, n: usize) -> bool {
            for l in 0..n {
                if reach[i] & (1 << l) != 0 && *seen & (1 << l) == 0 {
                    *seen |= 1 << l;
                    if owner[l] == usize::MAX || augment(owner[l], reach, owner, seen, n) {
                        owner[l] = i;
                        return true;
                    }
                }
            }
            false
        }
        (0..n).all(|i| {
            let mut seen = 0u32;
            augment(i, &reach, &mut owner, &mut seen, n)
        })
    }
}

impl Rules for Spread {
    fn layout(&self) -> &Layout {
        &self.layout
    }

    fn obs_dims(&self) -> Vec<usize> {
        let n = self.n;
        vec![4 + 2 * n + 2 * (n - 1) + DIM_C * (n - 1); n]
    }

    fn feature_names(&self, agent: usize) -> Vec<String> {
        let mut f: Vec<String> = ["vel.x", "vel.y", "pos.x", "pos.y"].map(String::from).into();
        for l in 0..self.n {
            f.push(format!("landmark{l}.dx"));
            f.push(format!("landmark{l}.dy"));
        }
        let others: Vec<usize> = (0..self.n).filter(|&j| j != agent).collect();
        for j in &others {
            f.push(format!("other{j}.dx"));
            f.push(format!("other{j}.dy"));
        }
        for j in &others {
            for c in 0..DIM_C {
                f.push(format!("other{j}.comm{c}"));
            }
        }
        f
    }

    fn reset(&self, rng: &mut Rng, st: &mut StateMut<'_>) {
        let b = self.boundary;
        for i in 0..2 * self.n {
            st.px[i] = rng.uniform(-b, b);
            st.py[i] = rng.uniform(-b, b);
            st.vx[i] = 0.0;
            st.vy[i] = 0.0;
        }
    }

    fn observe<R: Real>(&self, st: State<'_>, i: usize, out: &mut [R]) {
        let n = self.n;
        let mut w = ObsWriter::new(out);
        let (x, y) = (st.px[i], st.py[i]);
        w.push2(st.vx[i], st.vy[i]);
        w.push2(x, y);
        for l in n..2 * n {
            w.push2(st.px[l] - x, st.py[l] - y);
        }
        for j in (0..n).filter(|&j| j != i) {
            w.push2(st.px[j] - x, st.py[j] - y);
        }
        for _ in 0..(n - 1) * DIM_C {
            w.push(0.0);
        }
    }

    fn rewards(&self, st: State<'_>, out: &mut [f64]) -> f64 {
        let n = self.n;
        if let Some(h) = self.sparse {
            out[..n].fill(f64::NAN);
            return if self.covered(&st, h) { 1.0 } else { 0.0 };
        }
        let mut shared = 0.0;
        for l in n..2 * n {
            let mut m = f64::INFINITY;
            for a in 0..n {
                let d = st.dist(a, l);
                if d < m {
                    m = d;
                }
            }
            shared += (1.0 / m).min(10.0);
        }
        let mut team = 0.0;
        for (i, r) in out.iter_mut().enumerate().take(n) {
            let mut rew = shared;
            for j in 0..n {
                if j != i && is_collision(&self.layout, &st, j, i) {
                    rew -= 5.0;
                }
            }
            *r = rew;
            team += rew;
        }
        team
    }
}
