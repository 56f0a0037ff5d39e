//! What the binary's test files share: running `macca`, scratch directories,
//! reading an output, and the small datasets most tests start from.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn macca(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_macca"))
        .args(args)
        .output()
        .expect("macca runs")
}

pub fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("macca-cli-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn collect_tiny(env: &str, tier: &str, transitions: usize, out: &Path) -> Output {
    let t = transitions.to_string();
    macca(&[
        "collect",
        "--env",
        env,
        "--tier",
        tier,
        "--transitions",
        &t,
        "--out",
        out.to_str().unwrap(),
    ])
}

/// A fresh `DIR` for `tag` and `DIR/cn-random`, 2,500 Random-tier CN transitions.
pub fn tiny_cn_random(tag: &str) -> (PathBuf, PathBuf) {
    let d = tmpdir(tag);
    let data = d.join("cn-random");
    let o = collect_tiny("cn", "random", 2500, &data);
    assert!(o.status.success(), "{}", stderr(&o));
    (d, data)
}

/// `macca behaviour train` of a tiny QMIX run on 3m into `out` (1,600 steps,
/// a checkpoint every `checkpoint_every`, tiers over 8 battles).
pub fn tiny_qmix_3m(out: &Path, checkpoint_every: usize) -> Vec<String> {
    let every = format!("checkpoint_every={checkpoint_every}");
    [
        "behaviour",
        "train",
        "--env",
        "smac:3m",
        "--seed",
        "2",
        "--threads",
        "1",
        "--set",
        "steps=1600",
        "--set",
        "n_envs=4",
        "--set",
        "batch=8",
        "--set",
        "buffer=16",
        "--set",
        "eval_every=400",
        "--set",
        "eval_episodes=4",
        "--set",
        &every,
        "--set",
        "tier_episodes=8",
        "--out",
        out.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}
