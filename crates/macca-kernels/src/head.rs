//! The fused head's shapes and parameters, which every kernel takes: the
//! critic's two hidden layers after the observation's part (`ho`), for many
//! action rows per observation (see [`crate::fused`]).

/// The shapes of one call: `G` groups, `B` observations, `K` rows per
/// observation, `A` action features, `H` hidden units.
#[derive(Clone, Copy, Debug)]
pub struct HeadDims {
    pub groups: usize,
    pub obs: usize,
    pub rows_per_obs: usize,
    pub act: usize,
    pub hidden: usize,
}

impl HeadDims {
    /// Panics, naming `what` and the input, unless the inputs have these shapes.
    pub(crate) fn check(&self, ho: &[f32], x: &[f32], p: &HeadParams, what: &str) {
        let (g, b, k, a, h) = (self.groups, self.obs, self.rows_per_obs, self.act, self.hidden);
        assert_eq!(ho.len(), g * b * h, "{what}: ho");
        assert_eq!(x.len(), g * b * k * a, "{what}: x");
        assert_eq!(p.wa.len(), g * a * h, "{what}: wa");
        assert_eq!(p.w2.len(), g * h * h, "{what}: w2");
        assert_eq!(
            (p.b2.len(), p.w3.len(), p.b3.len()),
            (g * h, g * h, g),
            "{what}: b2, w3, b3"
        );
    }
}

/// The head's parameters, row-major: `wa` `[G, A, H]`, `w2` `[G, H, H]` (input
/// by output), `b2` `[G, H]`, `w3` `[G, H]`, `b3` `[G]`.
pub struct HeadParams<'a> {
    pub wa: &'a [f32],
    pub w2: &'a [f32],
    pub b2: &'a [f32],
    pub w3: &'a [f32],
    pub b3: &'a [f32],
}

impl<'a> HeadParams<'a> {
    /// Groups `g0..g0 + n` of parameters with `a` action features and `h` hidden units.
    pub(crate) fn groups(&self, g0: usize, n: usize, a: usize, h: usize) -> HeadParams<'a> {
        HeadParams {
            wa: &self.wa[g0 * a * h..(g0 + n) * a * h],
            w2: &self.w2[g0 * h * h..(g0 + n) * h * h],
            b2: &self.b2[g0 * h..(g0 + n) * h],
            w3: &self.w3[g0 * h..(g0 + n) * h],
            b3: &self.b3[g0..g0 + n],
        }
    }
}
