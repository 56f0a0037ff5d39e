//! The maps: SMAC's registry (agents, enemies, episode limits, races, unit-type
//! bits; `smac_maps.py`) and the map files' arenas and spawn points (FACTS.md
//! §1.8, §1.9).

use super::units::Kind;
use crate::EnvError;

/// A map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SmacMap {
    S2z3,
    M5v6,
    H6v8z,
    Mmm2,
    M3,
    M8,
}

/// The walkable area.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arena {
    /// The 32 × 32 maps: cells with `8 <= y < 24`, every x.
    Band,
    /// 6h_vs_8z: an octagon inside a wall ring (cells `x` 8-21 for `y` 10-17,
    /// `x` 10-19 for `y` 8, 9, 18, 19).
    Octagon,
}

impl Arena {
    /// Whether the cell of point `(x, y)` is walkable.
    #[inline]
    pub(crate) fn walkable(self, x: f32, y: f32) -> bool {
        if !(0.0..32.0).contains(&x) || !(0.0..32.0).contains(&y) {
            return false;
        }
        let (cx, cy) = (x as i32, y as i32);
        match self {
            Arena::Band => (8..24).contains(&cy),
            Arena::Octagon => match cy {
                10..=17 => (8..=21).contains(&cx),
                8 | 9 | 18 | 19 => (10..=19).contains(&cx),
                _ => false,
            },
        }
    }
}

impl SmacMap {
    /// Every map.
    pub const ALL: [SmacMap; 6] = [
        SmacMap::S2z3,
        SmacMap::M5v6,
        SmacMap::H6v8z,
        SmacMap::Mmm2,
        SmacMap::M3,
        SmacMap::M8,
    ];

    /// SMAC's name (`2s3z`, `5m_vs_6m`, `6h_vs_8z`, `MMM2`, `3m`, `8m`).
    pub fn name(self) -> &'static str {
        match self {
            SmacMap::S2z3 => "2s3z",
            SmacMap::M5v6 => "5m_vs_6m",
            SmacMap::H6v8z => "6h_vs_8z",
            SmacMap::Mmm2 => "MMM2",
            SmacMap::M3 => "3m",
            SmacMap::M8 => "8m",
        }
    }

    /// The scenario id, `smac:NAME`.
    pub fn id(self) -> String {
        format!("smac:{}", self.name())
    }

    /// Parses `smac:NAME` (or `NAME`).
    pub fn parse(id: &str) -> Result<SmacMap, EnvError> {
        let name = id.strip_prefix("smac:").unwrap_or(id);
        SmacMap::ALL
            .into_iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| EnvError::not_of_kind(id, crate::catalog::smac_list()))
    }

    /// The allied units in agent order (SMAC sorts them by unit type).
    pub fn agents(self) -> Vec<Kind> {
        use Kind::*;
        match self {
            SmacMap::S2z3 => vec![Stalker, Stalker, Zealot, Zealot, Zealot],
            SmacMap::M5v6 => vec![Marine; 5],
            SmacMap::H6v8z => vec![Hydralisk; 6],
            SmacMap::Mmm2 => {
                let mut v = vec![Marauder, Marauder];
                v.extend([Marine; 7]);
                v.push(Medivac);
                v
            }
            SmacMap::M3 => vec![Marine; 3],
            SmacMap::M8 => vec![Marine; 8],
        }
    }

    /// The enemy units in their (fixed) order.
    pub(crate) fn enemies(self) -> Vec<Kind> {
        use Kind::*;
        match self {
            SmacMap::S2z3 => vec![Stalker, Stalker, Zealot, Zealot, Zealot],
            SmacMap::M5v6 => vec![Marine; 6],
            SmacMap::H6v8z => vec![Zealot; 8],
            SmacMap::Mmm2 => {
                let mut v = vec![Medivac, Marauder, Marauder, Marauder];
                v.extend([Marine; 8]);
                v
            }
            SmacMap::M3 => vec![Marine; 3],
            SmacMap::M8 => vec![Marine; 8],
        }
    }

    /// SMAC's episode limit (steps).
    pub(crate) fn episode_limit(self) -> usize {
        match self {
            SmacMap::S2z3 => 120,
            SmacMap::M5v6 => 70,
            SmacMap::H6v8z => 150,
            SmacMap::Mmm2 => 180,
            SmacMap::M3 => 60,
            SmacMap::M8 => 120,
        }
    }

    /// Unit-type bits (0: no type features).
    pub(crate) fn unit_type_bits(self) -> usize {
        match self {
            SmacMap::S2z3 => 2,
            SmacMap::Mmm2 => 3,
            _ => 0,
        }
    }

    /// The type id of a unit (its one-hot slot), for allies or enemies; SMAC
    /// orders 2s3z's enemy types the other way round (FACTS.md §1.5).
    pub(crate) fn type_id(self, kind: Kind, ally: bool) -> usize {
        match (self, kind) {
            (SmacMap::S2z3, Kind::Stalker) => usize::from(!ally),
            (SmacMap::S2z3, Kind::Zealot) => usize::from(ally),
            (SmacMap::Mmm2, Kind::Marauder) => 0,
            (SmacMap::Mmm2, Kind::Marine) => 1,
            (SmacMap::Mmm2, Kind::Medivac) => 2,
            _ => 0,
        }
    }

    /// Whether the allies (or the enemies) are Protoss (shield features).
    pub(crate) fn protoss(self, ally: bool) -> bool {
        match self {
            SmacMap::S2z3 => true,
            SmacMap::H6v8z => !ally,
            _ => false,
        }
    }

    /// Whether MMM's Medivac rules apply (a side with only Medivacs left loses).
    pub(crate) fn medivac_rules(self) -> bool {
        self == SmacMap::Mmm2
    }

    pub(crate) fn arena(self) -> Arena {
        match self {
            SmacMap::H6v8z => Arena::Octagon,
            _ => Arena::Band,
        }
    }

    /// The allies' and the enemies' spawn points.
    pub(crate) fn spawns(self) -> ([f32; 2], [f32; 2]) {
        match self {
            SmacMap::H6v8z => ([14.60, 9.49], [14.41, 16.76]),
            _ => ([9.0, 16.0], [23.0, 16.0]),
        }
    }

    /// SMAC's `max_reward / reward_scale_rate`: the divisor of every reward.
    pub fn reward_divisor(self) -> f64 {
        let enemies = self.enemies();
        let total: f64 = enemies
            .iter()
            .map(|&k| {
                let s = super::units::Stats::of(k, false);
                (s.hp + s.shield) as f64
            })
            .sum();
        (enemies.len() as f64 * 10.0 + 200.0 + total) / 20.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn registry_and_divisors() {
        assert_eq!(
            SmacMap::ALL.map(|m| (m.agents().len(), m.enemies().len(), m.episode_limit())),
            [
                (5, 5, 120),
                (5, 6, 70),
                (6, 8, 150),
                (10, 12, 180),
                (3, 3, 60),
                (8, 8, 120)
            ]
        );
        let d = SmacMap::ALL.map(|m| m.reward_divisor());
        assert_eq!(&d[..4], &[51.0, 26.5, 74.0, 60.25]);
        assert_eq!(SmacMap::parse("smac:MMM2").unwrap(), SmacMap::Mmm2);
        assert!(SmacMap::parse("smac:mmm2").is_err());
        assert!(Arena::Band.walkable(0.5, 8.0) && !Arena::Band.walkable(5.0, 7.99) && !Arena::Band.walkable(5.0, 24.0));
        assert!(
            Arena::Octagon.walkable(8.5, 10.5)
                && !Arena::Octagon.walkable(8.5, 9.5)
                && Arena::Octagon.walkable(10.5, 8.5)
        );
        assert_eq!(SmacMap::S2z3.type_id(Kind::Stalker, true), 0);
        assert_eq!(SmacMap::S2z3.type_id(Kind::Stalker, false), 1);
    }
}
