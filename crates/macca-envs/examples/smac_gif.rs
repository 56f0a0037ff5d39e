//! Writes a GIF of one battle: `smac_gif MAP SEED POLICY OUT`.
use macca_envs::smac::{render::render_episode, SmacMap, SmacPolicy};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let map = SmacMap::parse(&a[1]).unwrap();
    let (bytes, outcome, steps) =
        render_episode(map, a[2].parse().unwrap(), SmacPolicy::parse(&a[3]).unwrap()).unwrap();
    std::fs::write(&a[4], bytes).unwrap();
    println!("{outcome:?} after {steps} steps");
}
