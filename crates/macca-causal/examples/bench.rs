fn main() {
    let t: usize = std::env::args().nth(1).and_then(|v| v.parse().ok()).unwrap_or(1);
    let it: usize = std::env::args().nth(2).and_then(|v| v.parse().ok()).unwrap_or(20);
    let cfg = macca_causal::CausalConfig::default();
    println!("{}", macca_causal::bench(&cfg, t, it).unwrap().line());
}
