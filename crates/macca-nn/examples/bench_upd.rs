fn main() {
    let args: Vec<String> = std::env::args().collect();
    let threads: usize = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(1);
    macca_nn::set_threads(threads);
    let cfg = macca_nn::matd3::Matd3Config::default();
    let s = macca_nn::matd3::bench_update(3, 18, 300, &cfg).unwrap();
    println!("threads {threads}: {:.2} ms per round", s * 1e3);
}
