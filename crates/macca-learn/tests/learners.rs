//! Behaviour of the offline learners: exact invariants of the batched critic,
//! learning on a small offline problem with a known best action, exact resumption.

use std::sync::Mutex;

use macca_behaviour::policy::env_with_prey;
use macca_causal::DatasetTensors;
use macca_data::{ActionSpace, Arrays, Card, Dataset, EnvId, Metric, Tier, FORMAT_NAME, FORMAT_VERSION};
use macca_envs::{BatchEnv, Scenario};
use macca_learn::data::{Batch, OfflineData};
use macca_learn::learner::{Learner, OfflineLearner};
use macca_learn::records::{read_curve, CHECKPOINT_FILE, CHECKPOINT_META};
use macca_learn::rewards::RewardSource;
use macca_learn::{Algo, EvalRow, LearnError, RewardMode, RunOptions, TrainConfig};
use macca_nn::critic::TwinCritic;

/// The learner's view of `ds` (a copy).
fn offline(ds: &Dataset) -> OfflineData {
    OfflineData::new(DatasetTensors::of(ds)).unwrap()
}
use tch::{Kind, Tensor};

/// libtorch's generator is global to the process: tests that draw from it run one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
    f64::try_from((a - b).abs().max()).unwrap()
}

#[test]
fn split_first_layer_equals_the_repeated_batch() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(7);
    let (n, b, k, o, a) = (3, 64, 10, 5, 2);
    let c = TwinCritic::new(n, o + a, 64, true);
    let opts = (Kind::Float, tch::Device::Cpu);
    let obs = Tensor::randn([n, b, o], opts) * 3.0 + 1.0;
    let act = Tensor::rand([n, b, k, a], opts) * 2.0 - 1.0;
    let obs_rep = obs.unsqueeze(2).expand([n, b, k, o], false).reshape([n, b * k, o]);
    let want = c.both(&obs_rep, &act.reshape([n, b * k, a])).view([2, n, b, k]);
    let got = c.rep_forward(&c.obs_part(&obs, true), &act).view([2, n, b, k]);
    let d = max_abs(&want, &got);
    assert!(d < 1e-4, "both heads: max difference {d}");
    let want1 = c.q1(&obs_rep, &act.reshape([n, b * k, a])).view([n, b, k]);
    let got1 = c.rep_forward(&c.obs_part(&obs, false), &act);
    let d1 = max_abs(&want1, &got1);
    assert!(d1 < 1e-4, "first heads: max difference {d1}");
    // The fused evaluation without gradient, both heads and the first heads.
    let fused = c.rep_values(&c.obs_part(&obs, true), &act).view([2, n, b, k]);
    let df = max_abs(&want, &fused);
    assert!(df < 1e-4, "fused, both heads: max difference {df}");
    let fused1 = c.rep_values(&c.obs_part(&obs, false), &act);
    let df1 = max_abs(&want1, &fused1);
    assert!(df1 < 1e-4, "fused, first heads: max difference {df1}");
    // And the heads differ (the comparison is not trivially true).
    assert!(max_abs(&want.get(0), &want.get(1)) > 1e-3);
}

#[test]
fn the_actors_q_holds_the_critic_constant_and_gives_the_same_actor_gradient() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(5);
    let (n, b, o, a) = (3, 128, 6, 2);
    let (c1, c2) = twin_critics(n, o + a, 64, 0.1);
    let actors = macca_nn::actors::Actors::new(n as usize, o as usize, a as usize, 64, true);
    let obs = Tensor::randn([n, b, o], (Kind::Float, tch::Device::Cpu)) * 2.0 + 0.5;
    let actor_grads = |c: &TwinCritic, frozen: bool| {
        for t in actors.vs.trainable_variables() {
            let mut g = t.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
        let pi = actors.forward(&obs);
        let q = if frozen {
            c.q1_for_actor(&obs, &pi)
        } else {
            c.q1(&obs, &pi)
        };
        (-q.mean(Kind::Float)).backward();
        let grads: Vec<Tensor> = actors
            .vs
            .trainable_variables()
            .iter()
            .map(|t| t.grad().copy())
            .collect();
        (q.detach(), grads)
    };
    let (q_ref, g_ref) = actor_grads(&c1, false);
    let (q_new, g_new) = actor_grads(&c2, true);
    assert!(q_ref.equal(&q_new), "the values are those of q1");
    assert!(!g_ref.is_empty());
    for (x, y) in g_ref.iter().zip(&g_new) {
        assert!(x.equal(y), "the actor's gradient is bit for bit that of q1");
        assert!(f64::try_from(x.abs().sum(Kind::Float)).unwrap() > 0.0);
    }
    // The reference formed critic gradients; the constant critic formed none, and
    // its parameters are trainable again afterwards.
    assert!(c1.params().iter().any(|t| t.grad().defined()));
    for t in c2.params() {
        assert!(!t.grad().defined(), "no gradient for the critic's weights");
        assert!(t.requires_grad());
    }
}

/// Two critics with the same weights, moved by noise of `scale` from their
/// initialisation (so the BatchNorm parameters are not trivial).
fn twin_critics(n: i64, input: i64, hidden: i64, scale: f64) -> (TwinCritic, TwinCritic) {
    let a = TwinCritic::new(n, input, hidden, true);
    let b = TwinCritic::new(n, input, hidden, true);
    tch::no_grad(|| {
        for t in a.params() {
            let _ = t
                .shallow_clone()
                .g_add_(&(Tensor::randn(t.size(), (Kind::Float, tch::Device::Cpu)) * scale));
        }
    });
    b.copy_from(&a);
    (a, b)
}

#[test]
fn split_first_layer_gradients_and_statistics_equal_the_repeated_batch() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(11);
    // Three agents: both heads are 6 groups, the first heads alone 3.
    let (n, b, k, o, a) = (3, 48, 10, 4, 3);
    let (split, whole) = twin_critics(n, o + a, 16, 0.3);
    let opts = (Kind::Float, tch::Device::Cpu);
    let obs = Tensor::randn([n, b, o], opts) * 2.0 - 0.5;
    let act = Tensor::rand([n, b, k, a], opts) * 2.0 - 1.0;
    let weights = Tensor::randn([2, n, b, k], opts);
    let got = split.rep_forward(&split.obs_part(&obs, true), &act).view([2, n, b, k]);
    (&got * &weights).sum(Kind::Float).backward();
    let obs_rep = obs.unsqueeze(2).expand([n, b, k, o], false).reshape([n, b * k, o]);
    let want = whole.both(&obs_rep, &act.reshape([n, b * k, a])).view([2, n, b, k]);
    (&want * &weights).sum(Kind::Float).backward();
    assert!(max_abs(&got, &want) < 1e-4);
    for (i, (p, q)) in split.params().into_iter().zip(whole.params()).enumerate() {
        let (gp, gq) = (p.grad(), q.grad());
        let scale = f64::try_from(gq.abs().max()).unwrap().max(1.0);
        let d = max_abs(&gp, &gq) / scale;
        assert!(d < 1e-4, "parameter {i}: relative gradient difference {d}");
        assert!(
            f64::try_from(gq.abs().max()).unwrap() > 0.0,
            "parameter {i} has a zero gradient"
        );
    }
    // The first heads alone, from fresh gradients.
    for c in [&split, &whole] {
        for p in c.params() {
            let _ = p.grad().zero_();
        }
    }
    let w1 = weights.get(0);
    let got1 = split.rep_forward(&split.obs_part(&obs, false), &act);
    (&got1 * &w1).sum(Kind::Float).backward();
    let want1 = whole.q1(&obs_rep, &act.reshape([n, b * k, a])).view([n, b, k]);
    (&want1 * &w1).sum(Kind::Float).backward();
    assert!(max_abs(&got1, &want1) < 1e-4);
    for (i, (p, q)) in split.params().into_iter().zip(whole.params()).enumerate() {
        let (gp, gq) = (p.grad(), q.grad());
        let scale = f64::try_from(gq.abs().max()).unwrap().max(1.0);
        let d = max_abs(&gp, &gq) / scale;
        assert!(d < 1e-4, "first heads, parameter {i}: relative gradient difference {d}");
    }
    // The action features' running statistics moved the same way. (The
    // observation features' running variance takes the unbiased factor of `B`
    // rows, not of `B K` repeated ones; the critics never run in evaluation mode.)
    let (sp, wp) = (split.state(), whole.state());
    let m = sp.len();
    for j in [m - 2, m - 1] {
        let d = max_abs(&sp[j].narrow(2, o, a), &wp[j].narrow(2, o, a));
        assert!(d < 1e-5, "running statistic {j}: difference {d}");
        assert!(
            max_abs(
                &sp[j].narrow(2, o, a),
                &Tensor::full_like(&sp[j].narrow(2, o, a), (j - m + 2) as f64)
            ) > 1e-3
        );
    }
}

/// Records the notes of a run.
#[derive(Default)]
struct Notes(Vec<String>);
impl macca_learn::TrainProgress for Notes {
    fn round(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, _: &EvalRow) {}
    fn note(&mut self, msg: &str) {
        self.0.push(msg.to_string());
    }
}

/// Stops a causal fit after its checkpoint of step `at`.
struct StopFitAt(usize);
impl macca_causal::FitProgress for StopFitAt {
    fn stop_after_checkpoint(&mut self, step: usize) -> bool {
        step == self.0
    }
}

/// A TCB run stopped while fitting its causal model (before any learner
/// checkpoint) resumes the fit from its checkpoint, to the uninterrupted run's numbers.
#[test]
fn a_tcb_run_stopped_in_its_fit_resumes_the_fit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = std::env::temp_dir().join(format!("macca-tcb-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let ds = tiny_cn(&tmp.join("data"));
    let data = offline(&ds);
    let mut cfg = TrainConfig::for_task(Algo::Omar, RewardMode::Macca, Some(EnvId::Cn), Tier::Random);
    cfg.schedule = macca_learn::Schedule::Tcb;
    cfg.rounds = 10;
    cfg.batch = 64;
    cfg.eval_every = 5;
    cfg.eval_episodes = 3;
    cfg.causal.steps = 40;
    cfg.causal.checkpoint_every = 10;
    cfg.causal.batch_size = 64;
    cfg.causal.hidden = 32;
    cfg.causal.mask_hidden = 32;
    cfg.causal.snapshot_rows = 64;
    let run = |out: &std::path::Path, notes: &mut Notes| {
        let mut env = env_with_prey(&Scenario::from_id("cn").unwrap(), 3, 0, None).unwrap();
        let opts = RunOptions {
            out: Some(out),
            dataset_label: "tiny".into(),
            fresh: false,
            stop_after: None,
            causal_init: None,
        };
        macca_learn::train(&data, &cfg, &mut env, &opts, notes).unwrap()
    };
    let (whole, split) = (tmp.join("whole"), tmp.join("split"));
    let a = run(&whole, &mut Notes::default());
    // The split run as a kill during its fit leaves it: its config.json, and the
    // fit stopped at its checkpoint of step 20 (the fit's seed is the run's).
    run(&split, &mut Notes::default());
    for f in ["metrics.jsonl", "summary.json", "actors.safetensors"] {
        std::fs::remove_file(split.join(f)).unwrap();
    }
    std::fs::remove_dir_all(split.join("causal")).unwrap();
    let mut ccfg = cfg.causal.clone();
    ccfg.seed = cfg.seed;
    let e = macca_causal::fit(&ds, &ccfg, Some(&split.join("causal")), &mut StopFitAt(20))
        .err()
        .unwrap();
    assert!(matches!(e, macca_causal::CausalError::Interrupted(_)), "{e}");
    let mut notes = Notes::default();
    let b = run(&split, &mut notes);
    assert!(
        notes.0.iter().any(|n| n.contains("resuming at step 20 of 40")),
        "the fit resumed: {:?}",
        notes.0
    );
    assert_eq!((a.final_return, a.best_return), (b.final_return, b.best_return));
    assert_eq!(a.causal, b.causal);
    let _ = std::fs::remove_dir_all(&tmp);
}

/// CQL's logsumexp over sampled actions, fused with its backward pass: the same
/// values, gradients of every parameter and running statistics as autograd
/// through `rep_forward`.
#[test]
fn fused_logsumexp_gradients_equal_autograd() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(13);
    let (n, b, k, o, a) = (3, 40, 10, 5, 2);
    let (fused, plain) = twin_critics(n, o + a, 64, 0.2);
    let opts = (Kind::Float, tch::Device::Cpu);
    let obs = Tensor::randn([n, b, o], opts) * 2.0 - 0.5;
    let act = Tensor::rand([n, b, k, a], opts) * 2.0 - 1.0;
    let w = 0.37;
    let (l, term) = fused.rep_logsumexp(&fused.obs_part(&obs, true), &act, w);
    assert_eq!(f64::try_from(&term).unwrap(), 0.0, "the gradient term has value 0");
    assert!(!l.requires_grad());
    // A loss with other terms too: the term only adds the logsumexp's gradient.
    let data_q = fused.both(&obs, &act.select(2, 0)).sum(Kind::Float);
    (&data_q + &term).backward();
    let want = plain
        .rep_forward(&plain.obs_part(&obs, true), &act)
        .logsumexp([2], false);
    let plain_q = plain.both(&obs, &act.select(2, 0)).sum(Kind::Float);
    (&plain_q + (&want * w).sum(Kind::Float)).backward();
    let d = max_abs(&l, &want);
    assert!(d < 1e-4, "logsumexp: max difference {d}");
    for (i, (p, q)) in fused.params().into_iter().zip(plain.params()).enumerate() {
        let (gp, gq) = (p.grad(), q.grad());
        let scale = f64::try_from(gq.abs().max()).unwrap().max(1.0);
        let d = max_abs(&gp, &gq) / scale;
        assert!(d < 1e-4, "parameter {i}: relative gradient difference {d}");
    }
    for (i, (p, q)) in fused.state().into_iter().zip(plain.state()).enumerate() {
        let d = max_abs(p, q);
        assert!(d < 1e-5, "state tensor {i}: difference {d}");
    }
    // And the fused term's gradient is not nothing: without it the gradients differ.
    for c in [&fused, &plain] {
        for p in c.params() {
            let _ = p.grad().zero_();
        }
    }
    let (_, term) = fused.rep_logsumexp(&fused.obs_part(&obs, true), &act, w);
    (term * 1000.0).backward();
    let big = fused
        .params()
        .iter()
        .map(|p| f64::try_from(p.grad().abs().max()).unwrap())
        .fold(0f64, f64::max);
    assert!(big > 1e-3, "the fused term carries gradient ({big})");
}

/// An offline bandit: 2 agents, `o_i` uniform in [-1, 1]^3, best action
/// `a*_i = tanh(M_i o_i)`, reward `r_i = -|a_i - a*_i|^2`, behaviour actions `a*_i`
/// plus N(0, 0.4) noise, one-step episodes. Team reward `r_1 + r_2`.
fn bandit(t: usize, seed: u64) -> (Dataset, Tensor) {
    let (n, o, a) = (2usize, 3usize, 2usize);
    let mut rng = macca_envs::Rng::new(seed, 0);
    let m: Vec<f32> = (0..n * a * o).map(|_| rng.uniform_f32(-1.5, 1.5)).collect();
    let best = |i: usize, ob: &[f32], k: usize| -> f32 {
        let row = &m[(i * a + k) * o..(i * a + k + 1) * o];
        row.iter().zip(ob).map(|(w, x)| w * x).sum::<f32>().tanh()
    };
    let mut obs = vec![0f32; t * n * o];
    let mut act = vec![0f32; t * n * a];
    let mut ind = vec![0f32; t * n];
    let mut team = vec![0f32; t];
    for s in 0..t {
        for i in 0..n {
            let ob: Vec<f32> = (0..o).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
            let mut r = 0.0;
            for k in 0..a {
                let b = best(i, &ob, k);
                let noise =
                    0.4 * (rng.uniform_f32(-1.0, 1.0) + rng.uniform_f32(-1.0, 1.0) + rng.uniform_f32(-1.0, 1.0));
                let x = (b + noise).clamp(-1.0, 1.0);
                act[(s * n + i) * a + k] = x;
                r -= (x - b) * (x - b);
            }
            obs[(s * n + i) * o..(s * n + i + 1) * o].copy_from_slice(&ob);
            ind[s * n + i] = r;
            team[s] += r;
        }
    }
    let zero = macca_data::ReturnStats::of(&[]);
    let card = Card {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        env: "bandit".into(),
        tier: Tier::Medium,
        seed: Some(seed),
        n_agents: n,
        obs_dims: vec![o; n],
        obs_features: vec![(0..o).map(|k| format!("x{k}")).collect(); n],
        action_space: ActionSpace {
            kind: "continuous".into(),
            dim: a,
            low: -1.0,
            high: 1.0,
            n: None,
        },
        state_dim: None,
        episode_length: 1,
        transitions: t,
        episodes: t,
        team_reward: "sum of the agents' individual rewards".into(),
        metric: Metric::MeanIndividual,
        returns: macca_data::Returns {
            metric: zero,
            team: zero,
        },
        reference_scores: Default::default(),
        behaviour_policy: "best action plus noise".into(),
        macca_version: "test".into(),
        true_parents: None,
        extra: Default::default(),
    };
    let ds = Dataset::from_arrays(
        card,
        Arrays {
            next_obs: obs.clone(),
            obs,
            actions: act,
            team_reward: team,
            individual_rewards: Some(ind),
            terminals: vec![1; t],
            truncations: vec![0; t],
            ..Arrays::default()
        },
    );
    // Held-out observations and their best actions, [n, 500, o] and [n, 500, a].
    let h = 500;
    let mut ho = vec![0f32; n * h * o];
    let mut hb = vec![0f32; n * h * a];
    for i in 0..n {
        for s in 0..h {
            let ob: Vec<f32> = (0..o).map(|_| rng.uniform_f32(-1.0, 1.0)).collect();
            for k in 0..a {
                hb[(i * h + s) * a + k] = best(i, &ob, k);
            }
            ho[(i * h + s) * o..(i * h + s + 1) * o].copy_from_slice(&ob);
        }
    }
    let held = Tensor::cat(
        &[
            Tensor::from_slice(&ho).view([n as i64, h as i64, o as i64]),
            Tensor::from_slice(&hb).view([n as i64, h as i64, a as i64]),
        ],
        2,
    );
    (ds, held)
}

/// Mean squared distance of the actors' (evaluation-mode) actions to the best actions.
fn policy_error(l: &Learner, held: &Tensor) -> f64 {
    let obs = held.narrow(2, 0, 3);
    let best = held.narrow(2, 3, 2);
    tch::no_grad(|| f64::try_from((l.ac.actors.forward_eval(&obs) - best).square().mean(Kind::Float)).unwrap())
}

fn learns(algo: Algo, reward: RewardMode, input_norm: bool) -> (f64, f64) {
    let (ds, held) = bandit(4000, 1);
    let data = offline(&ds);
    let mut cfg = TrainConfig::for_task(algo, reward, None, Tier::Medium);
    cfg.batch = 256;
    cfg.lr = 3e-3;
    cfg.input_norm = input_norm;
    cfg.causal.batch_size = 256;
    cfg.causal.hidden = 64;
    cfg.causal.mask_hidden = 64;
    tch::manual_seed(0);
    let mut src = RewardSource::new(&cfg, &data, None, None, &mut macca_causal::NoProgress).unwrap();
    let mut l = Learner::new(&cfg, &data);
    let mut b = Batch::new(&data, cfg.batch);
    let before = policy_error(&l, &held);
    let rounds: usize = std::env::var("BANDIT_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    for k in 0..rounds {
        if std::env::var("BANDIT_ROUNDS").is_ok() && k % 100 == 0 {
            eprintln!("  {algo:?} {reward:?} round {k}: {:.4}", policy_error(&l, &held));
        }
        macca_nn::seed_step(0, k);
        b.sample(&data);
        let r = src.rewards(&b, data.n).unwrap();
        let t = l.update(&b, &r);
        assert!(t.critic.is_finite() && t.actor.is_finite());
    }
    (before, policy_error(&l, &held))
}

/// The critic term a round reports is the TD error alone, mean over twins,
/// agents and rows, and the CQL term is reported on its own (the total loss
/// once leaked into the TD figure through an in-place add).
#[test]
fn the_reported_critic_term_is_the_td_error() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (ds, _) = bandit(2000, 2);
    let data = offline(&ds);
    for algo in [Algo::Icql, Algo::Omar] {
        let mut cfg = TrainConfig::for_task(algo, RewardMode::Individual, None, Tier::Medium);
        cfg.batch = 128;
        cfg.cql.alpha = 5.0;
        tch::manual_seed(0);
        let mut src = RewardSource::new(&cfg, &data, None, None, &mut macca_causal::NoProgress).unwrap();
        let mut l = Learner::new(&cfg, &data);
        let mut b = Batch::new(&data, cfg.batch);
        for k in 0..3 {
            macca_nn::seed_step(0, k);
            b.sample(&data);
            let r = src.rewards(&b, data.n).unwrap();
            let want = tch::no_grad(|| {
                let a2 = l.ac.target_actors.forward(&b.next_obs);
                let q2 = l.ac.target_critic.both(&b.next_obs, &a2).min_dim(0, false).0;
                let y = &r + q2 * b.not_done.unsqueeze(0) * cfg.gamma;
                let q = l.ac.critic.both(&b.obs, &b.act);
                f64::try_from((q - y.unsqueeze(0)).square().mean(Kind::Float)).unwrap()
            });
            let t = l.update(&b, &r);
            let cql = t.cql.expect("a CQL term");
            assert!(
                cql.abs() > 0.1,
                "{algo:?}: the CQL term {cql} is large enough to tell apart"
            );
            assert!(
                (t.critic - want).abs() <= 1e-4 * want.abs().max(1.0),
                "{algo:?} round {k}: reported {} against the TD error {want} (CQL {cql})",
                t.critic
            );
        }
    }
}

/// A TCPA round whose causal-model step runs beside the critics' reward-free
/// part (on a second thread where libtorch has two) computes what the
/// sequential round computes: the step's random numbers are drawn first, in
/// the sequential order, and neither half draws or writes what the other reads.
#[test]
fn a_round_with_the_causal_step_beside_the_critics_equals_the_sequential_round() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (ds, _) = bandit(2000, 4);
    let data = offline(&ds);
    for algo in [Algo::Omar, Algo::Icql, Algo::Maicq] {
        let mut cfg = TrainConfig::for_task(algo, RewardMode::Macca, None, Tier::Medium);
        cfg.batch = 128;
        cfg.causal.batch_size = 128;
        cfg.causal.hidden = 32;
        cfg.causal.mask_hidden = 32;
        // Open masks for 3 steps, then the Gumbel masks' draws.
        cfg.causal.l1_warmup = 3;
        let build = || {
            tch::manual_seed(0);
            let src = RewardSource::new(&cfg, &data, None, None, &mut macca_causal::NoProgress).unwrap();
            (src, Learner::new(&cfg, &data), Batch::new(&data, cfg.batch))
        };
        let (mut src_a, mut la, mut ba) = build();
        let (mut src_b, mut lb, mut bb) = build();
        for k in 0..8 {
            macca_nn::seed_step(0, k);
            ba.sample(&data);
            let r = src_a.rewards(&ba, data.n).unwrap();
            let ta = la.update(&ba, &r);
            macca_nn::seed_step(0, k);
            bb.sample(&data);
            let tb = macca_learn::run::round(&mut lb, &mut src_b, &bb).unwrap();
            let close = |x: f64, y: f64| (x - y).abs() <= 1e-6 * x.abs().max(1.0);
            assert!(
                close(ta.critic, tb.critic) && close(ta.actor, tb.actor),
                "{algo:?} round {k}: {ta:?} against {tb:?}"
            );
        }
        let (sa, sb) = (la.state(), lb.state());
        let ma = src_a.model().expect("macca").state("m");
        let mb = src_b.model().expect("macca").state("m");
        for ((name, x), (_, y)) in sa.iter().zip(&sb).chain(ma.iter().zip(&mb)) {
            let d = max_abs(&x.to_kind(Kind::Double), &y.to_kind(Kind::Double));
            assert!(d <= 1e-6, "{algo:?}: {name} differs by {d}");
        }
    }
}

/// Without the input BatchNorm every learner (and MACCA's assigned rewards)
/// finds the best action within 300 rounds.
#[test]
fn every_learner_finds_the_best_action_of_an_offline_bandit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let only = std::env::var("BANDIT_ONLY").ok();
    for (algo, reward) in [
        (Algo::Icql, RewardMode::Individual),
        (Algo::Omar, RewardMode::Individual),
        (Algo::Maicq, RewardMode::Individual),
        (Algo::Maicq, RewardMode::Team),
        (Algo::Omar, RewardMode::Macca),
    ] {
        if only
            .as_ref()
            .is_some_and(|o| !format!("{algo:?}{reward:?}").contains(o.as_str()))
        {
            continue;
        }
        let (before, after) = learns(algo, reward, false);
        eprintln!("{algo:?} {reward:?}: policy error {before:.4} -> {after:.4}");
        assert!(
            after < 0.2 * before && after < 0.06,
            "{algo:?} {reward:?}: policy error {before:.4} -> {after:.4}"
        );
    }
}

/// With OMAR's input BatchNorm in training mode (the default, as the reference)
/// the critic sees each batch's actions normalised by that batch's own
/// statistics, which blunts the policy's gradient: learning is much slower, but
/// the policy still improves.
#[test]
fn the_reference_batchnorm_still_learns_the_bandit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    for algo in [Algo::Icql, Algo::Omar] {
        let (before, after) = learns(algo, RewardMode::Individual, true);
        eprintln!("{algo:?} with BatchNorm: policy error {before:.4} -> {after:.4}");
        assert!(
            after < 0.7 * before,
            "{algo:?} with BatchNorm: policy error {before:.4} -> {after:.4}"
        );
    }
}

fn tiny_cn(dir: &std::path::Path) -> Dataset {
    let scn = Scenario::from_id("cn").unwrap();
    let mut env = BatchEnv::new(scn, 20, 3).unwrap();
    let mut policy = macca_envs::RandomPolicy::new(5);
    let meta = macca_data::CollectMeta {
        tier: Tier::Random,
        seed: 3,
        behaviour: None,
        reference_scores: macca_data::ReferenceScores {
            random: Some(150.0),
            expert: Some(550.0),
        },
        extra: Default::default(),
    };
    let ds = macca_data::collect(&mut env, &mut policy, 100, &meta).unwrap();
    ds.save(dir, true).unwrap();
    ds
}

#[test]
fn an_interrupted_run_resumes_to_the_same_numbers() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = std::env::temp_dir().join(format!("macca-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let ds = tiny_cn(&tmp.join("data"));
    let data = offline(&ds);
    for (algo, reward) in [
        (Algo::Omar, RewardMode::Team),
        (Algo::Maicq, RewardMode::Team),
        (Algo::Icql, RewardMode::Macca),
    ] {
        let mut cfg = TrainConfig::for_task(algo, reward, Some(EnvId::Cn), Tier::Random);
        cfg.rounds = 30;
        cfg.batch = 64;
        cfg.eval_every = 10;
        cfg.eval_episodes = 3;
        cfg.checkpoint_every = 10;
        cfg.causal.batch_size = 64;
        cfg.causal.hidden = 32;
        cfg.causal.mask_hidden = 32;
        let run = |name: &str, stop: Option<usize>| {
            let mut env = env_with_prey(&Scenario::from_id("cn").unwrap(), 3, 0, None).unwrap();
            let out = tmp.join(name);
            let opts = RunOptions {
                out: Some(&out),
                dataset_label: "tiny".into(),
                fresh: false,
                stop_after: stop,
                causal_init: None,
            };
            macca_learn::train(&data, &cfg, &mut env, &opts, &mut macca_learn::run::Quiet)
        };
        let whole = run(&format!("{algo:?}-whole"), None).unwrap();
        let first = run(&format!("{algo:?}-split"), Some(20));
        assert!(matches!(first, Err(LearnError::Interrupted(_))), "{algo:?}: {first:?}");
        let resumed = run(&format!("{algo:?}-split"), None).unwrap();
        let a = read_curve(&tmp.join(format!("{algo:?}-whole"))).unwrap();
        let b = read_curve(&tmp.join(format!("{algo:?}-split"))).unwrap();
        // Every figure of every evaluation row but the wall-clock seconds.
        let rows = |c: &[EvalRow]| {
            c.iter()
                .map(|r| (r.round, r.ret, r.terms.clone(), r.causal_mse, r.rho_sr, r.rho_ar))
                .collect::<Vec<_>>()
        };
        assert_eq!(rows(&a), rows(&b), "{algo:?} {reward:?}: curves differ after resuming");
        assert!(a[2].terms.is_some(), "the row after the checkpoint has the loss terms");
        if reward == RewardMode::Macca {
            assert!(a[2].causal_mse.is_some(), "and the causal model's loss");
        }
        assert_eq!(whole.final_return, resumed.final_return);
        assert_eq!(a.len(), 4);
        // A different configuration is refused.
        let mut other = cfg.clone();
        other.lr = 0.02;
        let out = tmp.join(format!("{algo:?}-other"));
        let mut env = env_with_prey(&Scenario::from_id("cn").unwrap(), 3, 0, None).unwrap();
        let opts = RunOptions {
            out: Some(&out),
            dataset_label: "tiny".into(),
            fresh: false,
            stop_after: Some(10),
            causal_init: None,
        };
        let _ = macca_learn::train(&data, &cfg, &mut env, &opts, &mut macca_learn::run::Quiet);
        let opts = RunOptions {
            out: Some(&out),
            dataset_label: "tiny".into(),
            fresh: false,
            stop_after: None,
            causal_init: None,
        };
        let e = macca_learn::train(&data, &other, &mut env, &opts, &mut macca_learn::run::Quiet).unwrap_err();
        assert!(
            e.kind() == macca_envs::ErrorKind::Mismatch && e.to_string().contains("different configuration"),
            "{e}"
        );
        // A kill after the checkpoint file's rename, before its copies to read
        // (checkpoint.json, causal/) are written, and a temporary file a killed
        // write left: the resume reads the checkpoint file alone and computes the
        // same numbers, and removes the leftover.
        let torn = tmp.join(format!("{algo:?}-torn"));
        let opts = |stop| RunOptions {
            out: Some(&torn),
            dataset_label: "tiny".into(),
            fresh: false,
            stop_after: stop,
            causal_init: None,
        };
        let first = macca_learn::train(&data, &cfg, &mut env, &opts(Some(20)), &mut macca_learn::run::Quiet);
        assert!(matches!(first, Err(LearnError::Interrupted(_))), "{algo:?}: {first:?}");
        let meta_p = torn.join(CHECKPOINT_META);
        let mut meta: serde_json::Value = serde_json::from_slice(&std::fs::read(&meta_p).unwrap()).unwrap();
        assert_eq!(meta["round"], 20);
        meta["round"] = serde_json::json!(10);
        std::fs::write(&meta_p, serde_json::to_vec(&meta).unwrap()).unwrap();
        if reward == RewardMode::Macca {
            let w = torn.join("causal").join("model.safetensors");
            assert!(w.is_file());
            std::fs::write(&w, b"cut off").unwrap();
        }
        let stale = torn.join(".checkpoint.safetensors.tmp-9999999999");
        std::fs::write(&stale, b"cut off").unwrap();
        let cp = torn.join(CHECKPOINT_FILE);
        let kept = std::fs::read(&cp).unwrap();
        let resumed = macca_learn::train(&data, &cfg, &mut env, &opts(None), &mut macca_learn::run::Quiet).unwrap();
        assert_eq!(resumed.final_return, whole.final_return, "{algo:?}: torn checkpoint");
        let c = read_curve(&torn).unwrap();
        assert_eq!(
            rows(&c),
            rows(&a),
            "{algo:?} {reward:?}: curves differ after a torn checkpoint"
        );
        assert!(!stale.exists(), "the dead writer's temporary file is removed");
        // A checkpoint written before the meta and the causal model were kept in the
        // file reads checkpoint.json, and refuses one whose round disagrees with the
        // tensors' (a kill between the two renames of that format).
        // (The run finished above: make it unfinished again.)
        std::fs::remove_file(torn.join("summary.json")).unwrap();
        std::fs::write(&cp, &kept).unwrap();
        let old: Vec<(String, tch::Tensor)> = tch::Tensor::read_safetensors(&cp)
            .unwrap()
            .into_iter()
            .filter(|(k, _)| k != "checkpoint.meta" && !k.starts_with("causal."))
            .collect();
        tch::Tensor::write_safetensors(&old, &cp).unwrap();
        std::fs::write(&meta_p, serde_json::to_vec(&meta).unwrap()).unwrap();
        let e = macca_learn::train(&data, &cfg, &mut env, &opts(None), &mut macca_learn::run::Quiet).unwrap_err();
        assert!(
            matches!(e, LearnError::Mismatch(_)) && e.to_string().contains("tensors of round 20"),
            "{e}"
        );
    }
    let _ = std::fs::remove_dir_all(&tmp);
}

/// A run's causal defaults: the robust preset sized to the run (a step per round,
/// the warm-up and ramp at an eighth and a quarter of them, the learner's batch),
/// and `causal.preset = "paper"` resolves over the paper's settings instead,
/// under the same overrides.
#[test]
fn run_causal_defaults_follow_the_preset() {
    let tmp = std::env::temp_dir().join(format!("macca-preset-{}", std::process::id()));
    let ds = tiny_cn(&tmp);
    let resolve = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        TrainConfig::resolve(
            macca_learn::Flags::all(Algo::Omar, RewardMode::Macca, 0),
            &ds.card,
            None,
            &sets,
        )
        .unwrap()
    };
    let robust = resolve(&[]);
    assert_eq!(robust.rounds, 6001, "CN-Random");
    let c = &robust.causal;
    assert_eq!(c.preset, macca_causal::Preset::Robust);
    assert_eq!((c.steps, c.batch_size, c.l1_warmup, c.l1_ramp), (6001, 1024, 750, 1500));
    assert_eq!((c.lambda1, c.lambda_rows, c.hidden), (0.01, 50_000, 128));
    let paper = resolve(&["causal.preset=paper", "causal.lambda2=0.5"]);
    assert_eq!(
        paper.causal,
        macca_causal::CausalConfig {
            steps: 2000,
            lambda2: 0.5,
            ..macca_causal::CausalConfig::paper(Tier::Random)
        }
    );
    assert_eq!(paper.rounds, robust.rounds);
    let _ = std::fs::remove_dir_all(&tmp);
}

/// OMAR's fused search (the learners' path) gives the numbers of the search
/// in libtorch ops to rounding: the last samples, their values, the target
/// it picks and the running statistics it leaves, after a critic step so
/// that the statistics and weights are not the initial ones.
#[test]
fn the_fused_search_equals_the_search_in_tensors() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = TrainConfig::for_task(Algo::Omar, RewardMode::Team, Some(EnvId::Cn), Tier::Expert);
    let (n, b, o, a) = (3i64, 200i64, 18i64, 5i64);
    let opts = (Kind::Float, tch::Device::Cpu);
    let make = || {
        tch::manual_seed(21);
        let ac = macca_learn::plumbing::ActorCritic::new(&cfg, n, o, a);
        let obs = Tensor::randn([n, b, o], opts) * 1.5 + 0.3;
        let act = Tensor::rand([n, b, a], opts) * 2.0 - 1.0;
        (ac, obs, act)
    };
    let (mut fused_ac, obs, act) = make();
    let (mut tensor_ac, _, _) = make();
    for ac in [&mut fused_ac, &mut tensor_ac] {
        let loss = ac.critic.both(&obs, &act).square().mean(Kind::Float);
        ac.critic_step(&loss);
    }
    let k = cfg.omar.samples as i64;
    let noise: Vec<Tensor> = (0..cfg.omar.iters).map(|_| Tensor::randn([n, b, k, a], opts)).collect();
    assert!(fused_ac.critic.has_fused_head());
    let (xs, qs, side) = macca_learn::omar::search(&fused_ac, &cfg, &obs, &noise, || 3);
    let (xt, qt, _) = macca_learn::omar::search_in_tensors(&tensor_ac, &cfg, &obs, &noise, || 3);
    assert_eq!(side, 3);
    assert_eq!(xs.size(), vec![n, b, k, a]);
    let (dx, dq) = (max_abs(&xs, &xt), max_abs(&qs, &qt));
    assert!(dx < 1e-5 && dq < 1e-6, "samples differ by {dx}, values by {dq}");
    // The search moved the samples away from the first iteration's.
    let first = (&noise[0] * cfg.omar.sigma + cfg.omar.mu).clamp(-1.0, 1.0);
    assert!(max_abs(&xs, &first) > 0.1);
    for (i, (s, t)) in fused_ac.critic.state().iter().zip(tensor_ac.critic.state()).enumerate() {
        let d = max_abs(s, t);
        assert!(d < 1e-5, "critic state {i} differs by {d}");
    }
    let pi = Tensor::rand([n, b, a], opts) * 2.0 - 1.0;
    let pi_q = fused_ac.critic.q1(&obs, &pi).detach();
    let ts = macca_learn::omar::best_action(&pi, &pi_q, &xs, &qs);
    let tt = macca_learn::omar::best_action(&pi, &pi_q, &xt, &qt);
    let same = f64::try_from((ts - tt).abs().le(1e-4).all()).unwrap();
    assert_eq!(same, 1.0, "the targets the two searches pick");
}

/// The discrete learners' batch kind: padded episodes of a SMAC dataset with
/// their fill mask, and the team and oracle reward sources on them.
#[test]
fn episode_batches_of_a_smac_dataset_carry_the_team_and_each_agents_reward() {
    let map = macca_envs::smac::SmacMap::M3;
    let ds = macca_data::smac::collect_random(map, 6, 2, 1).unwrap();
    let eps = macca_data::smac::dataset_episodes(&ds).unwrap();
    let info = map.info();
    let (n, o, na, s) = (info.n_agents, info.obs_size, info.n_actions, info.state_size);
    let refs: Vec<&macca_data::smac::Episode> = eps.iter().collect();
    let b = macca_behaviour::discrete::EpisodeBatch::of(&refs, n, o, na, s);
    let longest = eps.iter().map(|e| e.len()).max().unwrap();
    assert_eq!((b.t, b.b), (longest, 6));
    // The fill mask counts the dataset's transitions.
    assert_eq!(b.mask.iter().sum::<f32>() as usize, ds.len());
    let team = RewardSource::Team.episode_rewards(&b, n as i64).unwrap();
    let own = RewardSource::Individual.episode_rewards(&b, n as i64).unwrap();
    assert_eq!(team.size(), vec![b.t as i64, 6, n as i64]);
    assert_eq!(own.size(), team.size());
    // Every agent gets the team reward; the agents' own rewards are the
    // dataset's individual rewards, in its order, and zero on padding.
    let sum_team = f64::try_from(team.sum(tch::Kind::Double)).unwrap();
    let want_team: f64 = ds.team_reward.iter().map(|&r| r as f64).sum::<f64>() * n as f64;
    assert!((sum_team - want_team).abs() < 1e-3, "{sum_team} vs {want_team}");
    let sum_own = f64::try_from(own.sum(tch::Kind::Double)).unwrap();
    let want_own: f64 = ds.individual_rewards.as_ref().unwrap().iter().map(|&r| r as f64).sum();
    assert!((sum_own - want_own).abs() < 1e-3, "{sum_own} vs {want_own}");
    let first = &eps[0];
    for k in 0..first.len() {
        for i in 0..n {
            let got = f64::try_from(own.get(k as i64).get(0).get(i as i64)).unwrap();
            assert_eq!(got as f32, first.credit[k * n + i]);
        }
    }
}
