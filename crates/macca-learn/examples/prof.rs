//! Times the parts of one update round on a dataset: `prof DATASET`.
use macca_learn::{
    common::agent_mean_sum,
    data::{Batch, OfflineData},
    run::Learner,
    Algo, RewardMode, TrainConfig,
};
use std::time::Instant;
fn main() {
    if std::env::var("NOTUNE").is_err() {
        macca_nn::tune_allocator();
    }
    tch::set_num_threads(std::env::var("T").ok().and_then(|s| s.parse().ok()).unwrap_or(1));
    let ds = macca_data::Dataset::load(std::path::Path::new(&std::env::args().nth(1).unwrap())).unwrap();
    let data = OfflineData::new(&ds).unwrap();
    let cfg = TrainConfig::for_task(Algo::Omar, RewardMode::Team, "cn", "expert");
    let mut l = Learner::new(&cfg, &data);
    let mut b = Batch::new(&data, 1024);
    let reps: usize = std::env::var("REPS").ok().and_then(|s| s.parse().ok()).unwrap_or(30);
    if std::env::var("ONLY").is_ok() {
        let obs_rep = b
            .obs
            .unsqueeze(2)
            .expand([3, 1024, 10, 18], false)
            .reshape([3, 10240, 18]);
        let ra = tch::Tensor::empty([3, 10240, 2], (tch::Kind::Float, tch::Device::Cpu)).uniform_(-1.0, 1.0);
        let _ = (obs_rep, ra);
        let r = b.team.unsqueeze(0).expand([3, -1], false);
        for _ in 0..reps {
            macca_learn::icql::cql_critic_update(&mut l.ac, &cfg, &b, &r);
        }
        return;
    }
    let t = |name: &str, f: &mut dyn FnMut()| {
        for _ in 0..3 {
            f();
        }
        let s = Instant::now();
        for _ in 0..reps {
            f();
        }
        println!("{name}: {:.2} ms", s.elapsed().as_secs_f64() * 1000.0 / reps as f64);
    };
    t("sample", &mut || b.sample(&data));
    let r = b.team.unsqueeze(0).expand([3, -1], false);
    t("icql round", &mut || {
        macca_learn::icql::update(&mut l.ac, &cfg, &b, &r);
    });
    t("omar round", &mut || {
        macca_learn::omar::update(&mut l.ac, &cfg, &b, &r);
    });
    t("cql critic update", &mut || {
        macca_learn::icql::cql_critic_update(&mut l.ac, &cfg, &b, &r);
    });
    let mut c2 = cfg.clone();
    c2.cql_alpha = 0.0;
    t("td-only critic update", &mut || {
        macca_learn::icql::cql_critic_update(&mut l.ac, &c2, &b, &r);
    });
    t("actor fwd + q1", &mut || {
        let pi = l.ac.actors.forward(&b.obs);
        let _ = l.ac.critic.q1(&b.obs, &pi);
    });
    t("zeroth order", &mut || {
        let pi = l.ac.actors.forward(&b.obs);
        let q = l.ac.critic.q1(&b.obs, &pi);
        let _ = macca_learn::omar::zeroth_order_target(&l.ac, &cfg, &b.obs, &pi, &q.detach());
    });
    t("actor step", &mut || {
        let pi = l.ac.actors.forward(&b.obs);
        let q = l.ac.critic.q1(&b.obs, &pi);
        let loss = -agent_mean_sum(&q);
        l.ac.actor_step(&loss);
    });
    t("target update", &mut || l.ac.update_targets());
    let obs_rep = b
        .obs
        .unsqueeze(2)
        .expand([3, 1024, 10, 18], false)
        .reshape([3, 10240, 18]);
    let ra = tch::Tensor::empty([3, 10240, 2], (tch::Kind::Float, tch::Device::Cpu)).uniform_(-1.0, 1.0);
    t("critic both 10240 fwd", &mut || {
        let _ = tch::no_grad(|| l.ac.critic.both(&obs_rep, &ra));
    });
    t("critic q1 10240 fwd", &mut || {
        let _ = tch::no_grad(|| l.ac.critic.q1(&obs_rep, &ra));
    });
    let x = tch::Tensor::cat(&[&obs_rep, &ra], 2);
    t("cat", &mut || {
        let _ = tch::Tensor::cat(&[&obs_rep, &ra], 2);
    });
    t("mean_dim1", &mut || {
        let _ = x.mean_dim(1, true, tch::Kind::Float);
    });
    t("var_dim1", &mut || {
        let _ = x.var_dim(1, false, true);
    });
    t("var_mean", &mut || {
        let _ = x.var_mean_dim(1, false, true);
    });
    let bn = macca_nn::nets::GroupBatchNorm::new(&tch::nn::VarStore::new(tch::Device::Cpu).root(), 3, 20);
    t("bn train", &mut || {
        let _ = tch::no_grad(|| bn.forward_t(&x, true, 0, 3));
    });
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let m = macca_nn::nets::GroupMlp::new(&vs.root(), 3, &[20, 64, 64, 1]);
    t("mlp fwd 3 groups", &mut || {
        let _ = tch::no_grad(|| m.forward(&x));
    });
    t("critic both 10240 fwd+bwd", &mut || {
        let y = l.ac.critic.both(&obs_rep, &ra).sum(tch::Kind::Float);
        l.ac.critic_opt.zero_grad();
        y.backward();
    });
}
#[allow(dead_code)]
fn unused() {}
