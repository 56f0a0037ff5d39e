//! The reset contract of the batched simulators, on every scenario and map: a
//! battle or episode depends only on its seed (a seeded reset of a used batch
//! replays a fresh one of that seed, through auto-resets), and without
//! auto-reset a finished episode must be reset before it steps again (an
//! error, never a restart inside the step or a step past the end).

use macca_envs::rng::Rng;
use macca_envs::smac::{SmacBatch, SmacMap};
use macca_envs::{BatchEnv, EnvId, Scenario};

/// Step `k`'s actions of every environment: a fixed function of `k` and of
/// the available actions.
fn smac_actions(b: &SmacBatch, k: u64) -> Vec<usize> {
    let (e, n, a) = (b.n_envs(), b.n_agents(), b.n_actions());
    let mut rng = Rng::new(k, 17);
    let w: Vec<f32> = (0..a).map(|_| rng.uniform_f32(0.0, 1.0)).collect();
    let avail = b.avail_actions();
    (0..e * n)
        .map(|r| {
            (0..a)
                .filter(|&j| avail[r * a + j] != 0)
                .max_by(|&x, &y| w[x].total_cmp(&w[y]))
                .expect("every agent has an available action")
        })
        .collect()
}

fn play_smac(b: &mut SmacBatch, steps: u64) -> Vec<Vec<f32>> {
    let mut out = vec![b.obs().to_vec()];
    for k in 0..steps {
        b.step(&smac_actions(b, k)).unwrap();
        out.push(b.obs().to_vec());
        out.push(b.state().to_vec());
        out.push(b.rewards().to_vec());
        out.push(b.credit().to_vec());
        out.push(
            b.terminated()
                .iter()
                .zip(b.truncated())
                .map(|(&t, &u)| (t + 2 * u) as f32)
                .collect(),
        );
    }
    out
}

#[test]
fn a_seeded_reset_of_a_used_smac_batch_replays_a_fresh_one() {
    for map in SmacMap::ALL {
        let fresh = play_smac(&mut SmacBatch::new(map, 3, 5).unwrap(), 90);
        let mut used = SmacBatch::new(map, 3, 11).unwrap();
        play_smac(&mut used, 53);
        used.reset(5);
        assert!(
            play_smac(&mut used, 90) == fresh,
            "{}: reset(5) of a used batch differs from new(5)",
            map.id()
        );
        let ends = fresh.iter().skip(5).step_by(5).flatten().filter(|&&v| v != 0.0).count();
        assert!(
            ends >= 3,
            "{}: the comparison crossed only {ends} battle ends",
            map.id()
        );
    }
}

#[test]
fn a_finished_smac_battle_without_auto_reset_is_an_error_until_reset() {
    for map in [SmacMap::M3, SmacMap::S2z3] {
        let mut b = SmacBatch::new(map, 2, 1).unwrap().with_auto_reset(false);
        let mut k = 0;
        while b.terminated().iter().chain(b.truncated()).all(|&v| v == 0) {
            b.step(&smac_actions(&b, k)).unwrap();
            k += 1;
            assert!(k < 500, "no battle ended");
        }
        // Any actions (even those the ended battle's mask allows) are refused.
        let e = b.step(&smac_actions(&b, k)).unwrap_err().to_string();
        assert!(e.contains("the battle has ended; reset before stepping"), "{e}");
        b.reset(1);
        b.step(&smac_actions(&b, 0)).unwrap();
    }
}

fn mpe_actions(n: usize, k: u64) -> Vec<f32> {
    let mut rng = Rng::new(k, 23);
    (0..n).map(|_| rng.uniform_f32(-1.0, 1.0)).collect()
}

/// What the batch returned at each step, bit for bit (cn-sparse's individual rewards are NaN).
fn play_mpe(e: &mut BatchEnv, steps: u64) -> Vec<Vec<u32>> {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    let n = e.n_envs() * e.n_controlled() * 2;
    let mut out = vec![bits(e.obs())];
    for k in 0..steps {
        e.step(&mpe_actions(n, k)).unwrap();
        out.extend([bits(e.obs()), bits(e.rewards()), bits(e.team_rewards())]);
    }
    out
}

#[test]
fn a_seeded_reset_of_a_used_particle_batch_replays_a_fresh_one() {
    // pp and world: the prey acts at random from the batch's own stream.
    for id in EnvId::ALL {
        let fresh = play_mpe(&mut BatchEnv::new(Scenario::new(id), 3, 5).unwrap(), 60);
        let mut used = BatchEnv::new(Scenario::new(id), 3, 11).unwrap();
        play_mpe(&mut used, 37);
        used.reset(5);
        assert!(
            play_mpe(&mut used, 60) == fresh,
            "{id}: reset(5) of a used batch differs from new(5)"
        );
    }
}

#[test]
fn a_finished_particle_episode_without_auto_reset_is_an_error_until_reset() {
    let mut e = BatchEnv::new(Scenario::new(EnvId::Cn), 2, 0)
        .unwrap()
        .with_auto_reset(false);
    let n = 2 * 3 * 2;
    for k in 0..25 {
        e.step(&mpe_actions(n, k)).unwrap();
    }
    assert!(e.dones().iter().all(|&d| d == 1));
    let err = e.step(&mpe_actions(n, 25)).unwrap_err().to_string();
    assert!(
        err.contains("the episode has ended (25 steps); reset before stepping"),
        "{err}"
    );
    e.reset(0);
    e.step(&mpe_actions(n, 0)).unwrap();
}
