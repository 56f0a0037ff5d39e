use macca_envs::{scenarios::Spread, Scenario};
use macca_nn::matd3::{train, EvalPoint, Matd3Config, Progress};
struct P;
impl Progress for P {
    fn transitions(&mut self, _d: usize, _t: usize) {}
    fn eval(&mut self, p: &EvalPoint) {
        print!("{:.1} ", p.ret);
    }
}
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let lr: f64 = a[1].parse().unwrap();
    let pd: usize = a[2].parse().unwrap();
    let spu: usize = a[3].parse().unwrap();
    let n: usize = a.get(4).map(|s| s.parse().unwrap()).unwrap_or(1);
    macca_nn::set_threads(1);
    let scn = Scenario::Spread(Spread::new(n, None).unwrap());
    let cfg = Matd3Config {
        batch: 256,
        n_envs: 50,
        transitions: 40_000,
        eval_every: 5_000,
        eval_episodes: 50,
        warmup: 2_500,
        steps_per_update: spu,
        lr,
        policy_delay: pd,
        ..Default::default()
    };
    train(&scn, false, &cfg, None, &mut P).unwrap();
    println!();
}
