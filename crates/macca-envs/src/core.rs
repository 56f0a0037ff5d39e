//! The physics of the OMAR fork's `multiagent/core.py`, one environment at a time.
//!
//! The fork's quirks are the specification (see `shared/reference/mpe/README.md`):
//! - the environment scales an action by its sensitivity in float32
//!   (`u = a * s`, `s = accel`, or 5 when accel is unset), and the core multiplies
//!   `u` again by `mass * accel` (by `mass` alone when accel is unset), in float32;
//! - contact forces are float64 and use numpy's `logaddexp` formula for the
//!   softened penetration; they are accumulated in the fork's pair order;
//! - velocities are damped, then the force is integrated, speed is clipped to
//!   `max_speed`, and positions move with the new velocity.

/// Largest number of entities (agents plus landmarks) in one world.
pub(crate) const MAX_ENTITIES: usize = 32;

/// Simulation time step.
pub(crate) const DT: f64 = 0.1;
/// Velocity damping per step.
pub(crate) const DAMPING: f64 = 0.25;
/// Contact response stiffness.
pub(crate) const CONTACT_FORCE: f64 = 1e2;
/// Contact softening margin.
pub(crate) const CONTACT_MARGIN: f64 = 1e-3;
/// Action sensitivity of an agent without `accel`.
pub(crate) const DEFAULT_SENSITIVITY: f32 = 5.0;

/// Static properties of one entity.
#[derive(Clone, Debug, PartialEq)]
pub struct Entity {
    pub name: String,
    pub size: f64,
    pub movable: bool,
    pub collide: bool,
    pub accel: Option<f64>,
    pub max_speed: Option<f64>,
    pub mass: f64,
}

impl Entity {
    pub(crate) fn agent(name: impl Into<String>, size: f64) -> Self {
        Entity {
            name: name.into(),
            size,
            movable: true,
            collide: true,
            accel: None,
            max_speed: None,
            mass: 1.0,
        }
    }

    pub(crate) fn landmark(name: impl Into<String>, size: f64, collide: bool) -> Self {
        Entity {
            name: name.into(),
            size,
            movable: false,
            collide,
            accel: None,
            max_speed: None,
            mass: 1.0,
        }
    }
}

/// How a colliding pair exchanges force.
#[derive(Clone, Copy, Debug, PartialEq)]
enum PairKind {
    /// Both move: `f_a = ratio * f`, `f_b = -(1 / ratio) * f`, `ratio = m_b / m_a`.
    Both {
        ratio: f64,
    },
    OnlyA,
    OnlyB,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Pair {
    a: usize,
    b: usize,
    dist_min: f64,
    kind: PairKind,
}

/// The entities of a world (agents first, then landmarks) and the derived
/// collision pairs, in the order the fork visits them.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    entities: Vec<Entity>,
    n_agents: usize,
    pairs: Vec<Pair>,
    /// float32 per-agent factors: sensitivity and the core's `mass * accel`.
    sensitivity: Vec<f32>,
    core_gain: Vec<f32>,
}

impl Layout {
    /// Builds a layout; agents must come first and be movable.
    ///
    /// # Panics
    /// Only on a programming error in a scenario definition (more than
    /// [`MAX_ENTITIES`] entities); scenarios are built by this crate.
    pub(crate) fn new(agents: Vec<Entity>, landmarks: Vec<Entity>) -> Self {
        let n_agents = agents.len();
        let mut entities = agents;
        entities.extend(landmarks);
        assert!(entities.len() <= MAX_ENTITIES, "too many entities");
        let mut pairs = Vec::new();
        for a in 0..entities.len() {
            for b in a + 1..entities.len() {
                let (ea, eb) = (&entities[a], &entities[b]);
                if !ea.collide || !eb.collide || (!ea.movable && !eb.movable) {
                    continue;
                }
                let kind = match (ea.movable, eb.movable) {
                    (true, true) => PairKind::Both {
                        ratio: eb.mass / ea.mass,
                    },
                    (true, false) => PairKind::OnlyA,
                    _ => PairKind::OnlyB,
                };
                pairs.push(Pair {
                    a,
                    b,
                    dist_min: ea.size + eb.size,
                    kind,
                });
            }
        }
        let sensitivity = entities[..n_agents]
            .iter()
            .map(|e| e.accel.map_or(DEFAULT_SENSITIVITY, |a| a as f32))
            .collect();
        let core_gain = entities[..n_agents]
            .iter()
            .map(|e| e.accel.map_or(e.mass, |a| e.mass * a) as f32)
            .collect();
        Layout {
            entities,
            n_agents,
            pairs,
            sensitivity,
            core_gain,
        }
    }

    pub(crate) fn entities(&self) -> &[Entity] {
        &self.entities
    }
    pub fn n_entities(&self) -> usize {
        self.entities.len()
    }
    pub(crate) fn n_agents(&self) -> usize {
        self.n_agents
    }
    pub(crate) fn n_landmarks(&self) -> usize {
        self.entities.len() - self.n_agents
    }
}

/// The mutable physical state of one environment: positions and velocities of
/// every entity (struct of arrays; landmark velocities stay zero).
pub struct StateMut<'a> {
    pub px: &'a mut [f64],
    pub py: &'a mut [f64],
    pub vx: &'a mut [f64],
    pub vy: &'a mut [f64],
}

/// A read-only view of one environment's physical state.
#[derive(Clone, Copy)]
pub struct State<'a> {
    pub px: &'a [f64],
    pub py: &'a [f64],
    pub vx: &'a [f64],
    pub vy: &'a [f64],
}

impl State<'_> {
    /// Euclidean distance between entities `i` and `j`, as numpy computes it.
    #[inline]
    pub(crate) fn dist(&self, i: usize, j: usize) -> f64 {
        let dx = self.px[i] - self.px[j];
        let dy = self.py[i] - self.py[j];
        (dx * dx + dy * dy).sqrt()
    }
}

impl<'a> StateMut<'a> {
    pub(crate) fn view(&self) -> State<'_> {
        State {
            px: self.px,
            py: self.py,
            vx: self.vx,
            vy: self.vy,
        }
    }
}

/// numpy's `logaddexp(0, v)`.
#[inline]
pub(crate) fn logaddexp0(v: f64) -> f64 {
    if v == 0.0 {
        std::f64::consts::LN_2
    } else {
        let tmp = -v;
        if tmp > 0.0 {
            // 0 + log1p(exp(-tmp)); exp underflows to exactly 0 below -745.2.
            if v < -746.0 {
                0.0
            } else {
                v.exp().ln_1p()
            }
        } else if tmp <= 0.0 {
            v + (-v).exp().ln_1p()
        } else {
            tmp // NaN
        }
    }
}

/// Advances one environment by one step. `actions` holds two float32 values per
/// agent (every agent of the layout, in order).
pub(crate) fn step(layout: &Layout, st: &mut StateMut<'_>, actions: &[f32]) {
    let n = layout.n_entities();
    let na = layout.n_agents;
    let mut fx = [0.0f64; MAX_ENTITIES];
    let mut fy = [0.0f64; MAX_ENTITIES];
    // Whether an entity's force is still the float32 action force alone.
    let mut f32_only = [false; MAX_ENTITIES];
    let mut has_force = [false; MAX_ENTITIES];
    for i in 0..na {
        let s = layout.sensitivity[i];
        let g = layout.core_gain[i];
        let ux = actions[2 * i] * s;
        let uy = actions[2 * i + 1] * s;
        fx[i] = (g * ux) as f64;
        fy[i] = (g * uy) as f64;
        f32_only[i] = true;
        has_force[i] = true;
    }
    for p in &layout.pairs {
        let dx = st.px[p.a] - st.px[p.b];
        let dy = st.py[p.a] - st.py[p.b];
        let dist = (dx * dx + dy * dy).sqrt();
        let k = CONTACT_MARGIN;
        let penetration = logaddexp0(-(dist - p.dist_min) / k) * k;
        let gx = CONTACT_FORCE * dx / dist * penetration;
        let gy = CONTACT_FORCE * dy / dist * penetration;
        let (fa, fb) = match p.kind {
            PairKind::Both { ratio } => (Some(ratio), Some(-(1.0 / ratio))),
            PairKind::OnlyA => (Some(1.0), None),
            PairKind::OnlyB => (None, Some(-1.0)),
        };
        if let Some(c) = fa {
            fx[p.a] += c * gx;
            fy[p.a] += c * gy;
            f32_only[p.a] = false;
            has_force[p.a] = true;
        }
        if let Some(c) = fb {
            fx[p.b] += c * gx;
            fy[p.b] += c * gy;
            f32_only[p.b] = false;
            has_force[p.b] = true;
        }
    }
    for i in 0..n {
        let e = &layout.entities[i];
        if !e.movable {
            continue;
        }
        let mut vx = st.vx[i] * (1.0 - DAMPING);
        let mut vy = st.vy[i] * (1.0 - DAMPING);
        if has_force[i] {
            if f32_only[i] {
                // numpy keeps a float32 force in float32 through `/ mass * dt`.
                let m = e.mass as f32;
                let dt = DT as f32;
                vx += ((fx[i] as f32 / m) * dt) as f64;
                vy += ((fy[i] as f32 / m) * dt) as f64;
            } else {
                vx += (fx[i] / e.mass) * DT;
                vy += (fy[i] / e.mass) * DT;
            }
        }
        if let Some(ms) = e.max_speed {
            let speed = (vx * vx + vy * vy).sqrt();
            if speed > ms {
                vx = vx / speed * ms;
                vy = vy / speed * ms;
            }
        }
        st.vx[i] = vx;
        st.vy[i] = vy;
        st.px[i] += vx * DT;
        st.py[i] += vy * DT;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logaddexp_matches_definition() {
        for &v in &[-5.0f64, -1.5, -1e-3, 0.0, 1e-3, 0.7, 12.0] {
            let want = (1.0f64 + v.exp()).ln();
            assert!((logaddexp0(v) - want).abs() <= 1e-9 * want, "{v}");
        }
        // Far in the tails: exp(v) below, v itself above; exactly 0 past underflow.
        assert!((logaddexp0(-30.0) / (-30.0f64).exp() - 1.0).abs() < 1e-12);
        assert_eq!(logaddexp0(800.0), 800.0);
        assert_eq!(logaddexp0(-800.0), 0.0);
        assert_eq!(logaddexp0(0.0), std::f64::consts::LN_2);
        assert!(logaddexp0(f64::NAN).is_nan());
    }

    #[test]
    fn free_agent_damped_and_integrated_in_f32() {
        let layout = Layout::new(vec![Entity::agent("a", 0.1)], vec![]);
        let (mut px, mut py, mut vx, mut vy) = ([0.0], [0.0], [1.0], [0.0]);
        let mut st = StateMut {
            px: &mut px,
            py: &mut py,
            vx: &mut vx,
            vy: &mut vy,
        };
        step(&layout, &mut st, &[0.3, -0.2]);
        let want_vx = 0.75 + ((0.3f32 * 5.0) * 0.1f32) as f64;
        assert_eq!(vx[0], want_vx);
        assert_eq!(px[0], want_vx * DT);
        assert_eq!(vy[0], ((-0.2f32 * 5.0) * 0.1f32) as f64);
    }

    #[test]
    fn speed_is_clipped_and_contact_pushes_apart() {
        let mut a = Entity::agent("a", 0.1);
        a.max_speed = Some(1.0);
        a.accel = Some(3.0);
        let layout = Layout::new(vec![a.clone(), a], vec![]);
        let (mut px, mut py, mut vx, mut vy) = ([0.0, 0.05], [0.0, 0.0], [0.0; 2], [0.0; 2]);
        let mut st = StateMut {
            px: &mut px,
            py: &mut py,
            vx: &mut vx,
            vy: &mut vy,
        };
        step(&layout, &mut st, &[0.0, 0.0, 0.0, 0.0]);
        // Overlapping agents repel with equal and opposite velocity, clipped to 1.
        assert!(vx[0] < 0.0 && vx[1] > 0.0);
        assert!((vx[0] + vx[1]).abs() < 1e-12);
        assert!((vx[1] - 1.0).abs() < 1e-12);
    }
}
