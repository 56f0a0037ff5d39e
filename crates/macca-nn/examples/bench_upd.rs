fn main() {
    let args: Vec<String> = std::env::args().collect();
    let threads: usize = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(1);
    let bn = args.get(2).map(|s| s == "bn").unwrap_or(false);
    macca_nn::set_threads(threads);
    let cfg = macca_nn::matd3::Matd3Config {
        input_norm: bn,
        ..Default::default()
    };
    let s = macca_nn::matd3::bench_update(3, 18, 100, &cfg).unwrap();
    println!("threads {threads} bn {bn}: {:.2} ms per round", s * 1e3);
}
