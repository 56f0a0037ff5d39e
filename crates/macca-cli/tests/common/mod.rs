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
