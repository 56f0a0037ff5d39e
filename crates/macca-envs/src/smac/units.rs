//! Unit statistics, in SC2's normal game-speed units (16 game loops per game
//! second), as the SMAC map files and stock SC2 data give them (FACTS.md §1.9,
//! §2.1, §6: the allied units are the maps' `*_RL` copies, the enemies stock).

/// A unit kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    Marine,
    Marauder,
    Medivac,
    Stalker,
    Zealot,
    Hydralisk,
}

/// Game loops per game second.
pub(crate) const LOOPS_PER_SECOND: f32 = 16.0;
/// Game loops per environment step (SMAC's `step_mul`).
pub(crate) const LOOPS_PER_STEP: usize = 8;
/// Shields regenerate after this many loops without damage (10 s) ...
pub(crate) const SHIELD_DELAY_LOOPS: u32 = 160;
/// ... at this many points per second.
pub(crate) const SHIELD_REGEN_PER_SECOND: f32 = 2.0;
/// A Medivac heals this many HP per second ...
pub(crate) const HEAL_PER_SECOND: f32 = 9.0;
/// ... spending one energy per this many HP ...
pub(crate) const HP_PER_ENERGY: f32 = 3.0;
/// ... and needs at least this much energy to start healing a target.
pub(crate) const HEAL_MIN_ENERGY: f32 = 5.0;
/// Energy regeneration per second.
pub(crate) const ENERGY_PER_SECOND: f32 = 0.5625;
/// The Medivac's heal range (edge to edge).
pub(crate) const HEAL_RANGE: f32 = 4.0;
/// The largest energy.
pub(crate) const MAX_ENERGY: f32 = 200.0;
/// Energy at spawn.
pub(crate) const START_ENERGY: f32 = 50.0;

/// What a unit is and does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stats {
    pub kind: Kind,
    pub hp: f32,
    pub shield: f32,
    pub armor: f32,
    /// Damage per hit, hits per attack, bonus damage against armored targets.
    pub damage: f32,
    pub hits: u32,
    pub bonus_armored: f32,
    /// Seconds between attacks.
    pub cooldown: f32,
    /// Weapon range, edge to edge.
    pub range: f32,
    /// Movement speed, distance per second.
    pub speed: f32,
    pub radius: f32,
    pub armored: bool,
    pub light: bool,
    pub air: bool,
    /// Whether its weapon hits air units.
    pub hits_air: bool,
    /// SMAC's normaliser of the weapon cooldown in the state (game loops).
    pub cooldown_norm: f32,
}

impl Stats {
    /// The stats of `kind`; `ally` selects the SMAC map's `*_RL` copy where it
    /// differs from the stock unit (Hydralisk 80 HP; Medivac speed 2.75).
    pub(crate) fn of(kind: Kind, ally: bool) -> Stats {
        let base = Stats {
            kind,
            hp: 0.0,
            shield: 0.0,
            armor: 0.0,
            damage: 0.0,
            hits: 1,
            bonus_armored: 0.0,
            cooldown: 1.0,
            range: 0.0,
            speed: 2.25,
            radius: 0.5,
            armored: false,
            light: false,
            air: false,
            hits_air: false,
            cooldown_norm: 15.0,
        };
        match kind {
            Kind::Marine => Stats {
                hp: 45.0,
                damage: 6.0,
                cooldown: 0.8608,
                range: 5.0,
                radius: 0.375,
                light: true,
                hits_air: true,
                cooldown_norm: 15.0,
                ..base
            },
            Kind::Marauder => Stats {
                hp: 125.0,
                armor: 1.0,
                damage: 10.0,
                bonus_armored: 10.0,
                cooldown: 1.5,
                range: 6.0,
                radius: 0.5625,
                armored: true,
                cooldown_norm: 25.0,
                ..base
            },
            Kind::Medivac => Stats {
                hp: 150.0,
                armor: 1.0,
                cooldown: 1.0,
                range: HEAL_RANGE,
                speed: if ally { 2.75 } else { 2.5 },
                radius: 0.75,
                armored: true,
                air: true,
                cooldown_norm: 15.0,
                ..base
            },
            Kind::Stalker => Stats {
                hp: 80.0,
                shield: 80.0,
                armor: 1.0,
                damage: 13.0,
                bonus_armored: 5.0,
                cooldown: 1.87,
                range: 6.0,
                speed: 2.9531,
                radius: 0.625,
                armored: true,
                hits_air: true,
                cooldown_norm: 35.0,
                ..base
            },
            Kind::Zealot => Stats {
                hp: 100.0,
                shield: 50.0,
                armor: 1.0,
                damage: 8.0,
                hits: 2,
                cooldown: 1.2,
                range: 0.1,
                radius: 0.5,
                light: true,
                cooldown_norm: 22.0,
                ..base
            },
            Kind::Hydralisk => Stats {
                hp: if ally { 80.0 } else { 90.0 },
                damage: 12.0,
                cooldown: 0.825,
                range: 5.0,
                radius: 0.625,
                light: true,
                hits_air: true,
                cooldown_norm: 10.0,
                ..base
            },
        }
    }

    /// Whether the unit heals instead of attacking.
    pub(crate) fn heals(&self) -> bool {
        self.kind == Kind::Medivac
    }

    /// Its name in feature names.
    pub(crate) fn name(&self) -> &'static str {
        match self.kind {
            Kind::Marine => "marine",
            Kind::Marauder => "marauder",
            Kind::Medivac => "medivac",
            Kind::Stalker => "stalker",
            Kind::Zealot => "zealot",
            Kind::Hydralisk => "hydralisk",
        }
    }

    /// The damage one hit of this unit's weapon does to `target`'s shields and
    /// HP, in that order (shields absorb first, without armor; the target's
    /// armor reduces the part that reaches its HP, to at least 0.5; bonus damage
    /// against armored targets applies to shields too). Returns what the hit
    /// takes from `(shield, hp)`, each capped at what was left.
    pub(crate) fn hit(&self, target: &Stats, shield: f32, hp: f32) -> (f32, f32) {
        let dmg = self.damage + if target.armored { self.bonus_armored } else { 0.0 };
        let to_shield = dmg.min(shield);
        let rest = dmg - to_shield;
        let to_hp = if rest > 0.0 {
            // The part past the shields, reduced by armor (at least 0.5 when any passes).
            let after_armor = if to_shield > 0.0 {
                (rest - target.armor).max(0.0)
            } else {
                (rest - target.armor).max(0.5)
            };
            after_armor.min(hp)
        } else {
            0.0
        };
        (to_shield, to_hp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn damage_arithmetic_by_hand() {
        let marauder = Stats::of(Kind::Marauder, true);
        let stalker = Stats::of(Kind::Stalker, false);
        // A marauder's shot on a full stalker: 10 + 10 (armored) = 20 to the shields.
        assert_eq!(marauder.hit(&stalker, 80.0, 80.0), (20.0, 0.0));
        // On 5 shields left: 5 absorbed, 15 through, minus 1 armor = 14 to HP.
        assert_eq!(marauder.hit(&stalker, 5.0, 80.0), (5.0, 14.0));
        // On no shields: 20 - 1 armor = 19.
        assert_eq!(marauder.hit(&stalker, 0.0, 80.0), (0.0, 19.0));
        // Capped at the HP left.
        assert_eq!(marauder.hit(&stalker, 0.0, 7.0), (0.0, 7.0));
        // A zealot's hit (8, twice per attack) through a zealot's armor once the shields are gone: 7 each.
        let zealot = Stats::of(Kind::Zealot, true);
        let enemy_zealot = Stats::of(Kind::Zealot, false);
        assert_eq!(zealot.hit(&enemy_zealot, 0.0, 100.0), (0.0, 7.0));
        // A marine (6) on a marauder (armor 1): 5; on a zealot's shields: the full 6.
        let marine = Stats::of(Kind::Marine, true);
        assert_eq!(marine.hit(&Stats::of(Kind::Marauder, false), 0.0, 125.0), (0.0, 5.0));
        assert_eq!(marine.hit(&enemy_zealot, 50.0, 100.0), (6.0, 0.0));
        // A hydralisk (12) on a zealot with 4 shields: 4, then 8 - 1 = 7.
        let hydra = Stats::of(Kind::Hydralisk, true);
        assert_eq!(hydra.hit(&enemy_zealot, 4.0, 100.0), (4.0, 7.0));
        assert_eq!((hydra.hp, Stats::of(Kind::Hydralisk, false).hp), (80.0, 90.0));
        assert_eq!(
            (
                Stats::of(Kind::Medivac, true).speed,
                Stats::of(Kind::Medivac, false).speed
            ),
            (2.75, 2.5)
        );
    }
}
