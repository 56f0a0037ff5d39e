use macca_nn::matd3::{train, EvalPoint, Matd3Config, Progress};
struct P(std::time::Instant);
impl Progress for P {
    fn transitions(&mut self, _d: usize, _t: usize) {}
    fn eval(&mut self, p: &EvalPoint) {
        println!(
            "{:8} {:6} {:9.2} {:?} {:.1}s",
            p.transitions,
            p.update_rounds,
            p.ret,
            p.agent_returns,
            self.0.elapsed().as_secs_f64()
        );
    }
}
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let env = args.get(1).cloned().unwrap_or("cn".into());
    let t: usize = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(500_000);
    let threads: usize = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(1);
    macca_nn::set_threads(threads);
    let scn = macca_envs::Scenario::from_id(&env).unwrap();
    let spu: usize = args.get(4).map(|s| s.parse().unwrap()).unwrap_or(100);
    let lr: f64 = args.get(5).map(|s| s.parse().unwrap()).unwrap_or(0.01);
    let pd: usize = args.get(6).map(|s| s.parse().unwrap()).unwrap_or(2);
    let tn: f64 = args.get(7).map(|s| s.parse().unwrap()).unwrap_or(0.2);
    let cfg = Matd3Config {
        transitions: t,
        steps_per_update: spu,
        lr,
        policy_delay: pd,
        target_noise: tn,
        input_norm: args.get(8).map(|s| s == "bn").unwrap_or(false),
        ..Default::default()
    };
    let all = env != "cn";
    train(&scn, all, &cfg, None, &mut P(std::time::Instant::now())).unwrap();
}
