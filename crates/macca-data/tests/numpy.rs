//! numpy reads what macca writes, and macca reads what numpy writes
//! (`numpy.savez` and `numpy.savez_compressed`). Python is `$MACCA_PYTHON`, else
//! `python3`; without numpy the test prints a SKIPPED line and passes.

mod common;

use std::process::Command;

use common::*;
use macca_data::Dataset;

fn python() -> String {
    std::env::var("MACCA_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn has_numpy(py: &str) -> bool {
    Command::new(py)
        .args(["-c", "import numpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

const CHECK: &str = r#"
import json, sys, numpy as np
d = sys.argv[1]
z = np.load(d + "/data.npz")
card = json.load(open(d + "/card.json"))
T, N, O = card["transitions"], card["n_agents"], max(card["obs_dims"])
S = card["state_dim"]
want = {"obs": ("float32", (T, N, O)), "next_obs": ("float32", (T, N, O)),
        "actions": ("float32", (T, N, card["action_space"]["dim"])), "team_reward": ("float32", (T,)),
        "individual_rewards": ("float32", (T, N)), "terminals": ("uint8", (T,)), "truncations": ("uint8", (T,)),
        "state": ("float32", (T, S)), "next_state": ("float32", (T, S))}
assert sorted(z.files) == sorted(want), z.files
for k, (dt, sh) in want.items():
    assert str(z[k].dtype) == dt and z[k].shape == sh, (k, z[k].dtype, z[k].shape)
assert z["obs"][1, 1, 0] == np.float32(1 * 100 + 10 + 0) * np.float32(0.25) - np.float32(3.0)
assert z["obs"][1, 1, 2] == 0.0
assert int(z["terminals"].sum() + z["truncations"].sum()) == card["episodes"]
ends = np.flatnonzero(z["terminals"] | z["truncations"])
rets = [z["individual_rewards"][a:b + 1].mean(axis=1).sum(dtype=np.float64) for a, b in zip(np.r_[0, ends[:-1] + 1], ends)]
assert abs(np.mean(rets) - card["returns"]["metric"]["mean"]) < 1e-5, (np.mean(rets), card["returns"])
assert abs(np.std(rets) - card["returns"]["metric"]["std"]) < 1e-5
# Write it back two ways for macca to read.
arrays = {k: z[k] for k in z.files}
np.savez(sys.argv[2] + "/data.npz", **arrays)
np.savez_compressed(sys.argv[3] + "/data.npz", **arrays)
print("numpy", np.__version__, "ok")
"#;

#[test]
fn numpy_reads_and_writes_the_format() {
    let py = python();
    if !has_numpy(&py) {
        println!("SKIPPED: numpy check ('{py}' cannot import numpy; set MACCA_PYTHON to a python with numpy)");
        return;
    }
    let ds = synthetic();
    let s = Scratch::new("numpy");
    let dir = s.path("ds");
    ds.save(&dir, false).unwrap();
    let (plain, packed) = (s.path("plain"), s.path("packed"));
    for d in [&plain, &packed] {
        std::fs::create_dir(d).unwrap();
        std::fs::copy(dir.join("card.json"), d.join("card.json")).unwrap();
    }
    let out = Command::new(&py)
        .args(["-c", CHECK])
        .arg(&dir)
        .arg(&plain)
        .arg(&packed)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "python check failed:\n{text}");
    println!("{}", text.trim());
    assert_eq!(Dataset::load(&plain).unwrap(), ds, "numpy.savez output");
    assert_eq!(Dataset::load(&packed).unwrap(), ds, "numpy.savez_compressed output");
}
