//! The `macca` binary as a user runs it: outputs, exit codes, one-line errors.

mod common;

use common::{collect_tiny, macca, stderr, stdout, tiny_cn_random, tiny_qmix_3m, tmpdir};
use std::path::PathBuf;
use std::process::{Command, Output};

/// The reference trajectories committed in the repository (a missing file fails).
fn reference() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/reference/mpe/omar_fork_trajectories.json");
    assert!(p.is_file(), "{} is missing from the checkout", p.display());
    p
}

/// A bad-input failure: exit 2, exactly one line on stderr, no panic.
fn assert_bad_input(o: &Output, needle: &str) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "stderr: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line expected: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains(needle), "expected '{needle}' in: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

/// A job stopped at a checkpoint as asked: the stopped exit code (75), and no error.
fn assert_stopped(o: &Output) {
    assert_eq!(o.status.code(), Some(75), "stdout: {} stderr: {}", stdout(o), stderr(o));
    assert!(!stderr(o).contains("error:"), "{}", stderr(o));
}

/// Starts `macca ARGS`, waits until `ready()` holds (at most two minutes, and
/// failing if the job ends first), sends it `signal`, and returns its output.
fn signal_when(args: &[&str], ready: impl Fn() -> bool, signal: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_macca"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while !ready() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "{args:?} ended before it could be signalled"
        );
        assert!(start.elapsed().as_secs() < 120, "{args:?}: never ready");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .unwrap();
    child.wait_with_output().unwrap()
}

/// Ctrl-C (INT) and TERM mean one thing in `train`, `causal fit` and `sweep`:
/// a checkpoint now, stop, and exit with the stopped code; the same command
/// then resumes (`train`: to the numbers of an uninterrupted run).
#[test]
fn ctrl_c_and_term_stop_train_fit_and_sweep_at_a_checkpoint() {
    let (d, data) = tiny_cn_random("signals");
    let train_args = |out: &std::path::Path| -> Vec<String> {
        let mut a: Vec<String> = ["train", "--algo", "omar", "--reward", "team", "--dataset"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        a.extend([data.display().to_string(), "--out".into(), out.display().to_string()]);
        for kv in ["rounds=1500", "eval_every=10", "batch=64", "eval_episodes=2"] {
            a.extend(["--set".to_string(), kv.to_string()]);
        }
        a
    };
    let (whole, stopped) = (d.join("whole"), d.join("stopped"));
    let args = train_args(&stopped);
    let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    let o = signal_when(&args, || stopped.join("metrics.jsonl").is_file(), "INT");
    assert_stopped(&o);
    assert!(stdout(&o).contains("stopped after round"), "{}", stdout(&o));
    assert!(stopped.join("checkpoint.safetensors").is_file() && !stopped.join("summary.json").exists());
    let o = macca(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let w = train_args(&whole);
    let o = macca(&w.iter().map(|s| s.as_str()).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let metrics = |dir: &std::path::Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(dir.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                v.as_object_mut().unwrap().remove("seconds");
                v
            })
            .collect()
    };
    assert_eq!(metrics(&whole), metrics(&stopped));
    // causal fit: TERM at a logged step.
    let fit = d.join("fit");
    let fit_args = [
        "causal",
        "fit",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        fit.to_str().unwrap(),
        "--set",
        "steps=200000",
        "--set",
        "checkpoint_every=20",
        "--set",
        "batch_size=64",
        "--set",
        "hidden=16",
        "--set",
        "mask_hidden=16",
    ];
    let o = signal_when(&fit_args, || fit.join("fit-state.json").is_file(), "TERM");
    assert_stopped(&o);
    assert!(stdout(&o).contains("interrupted after step"), "{}", stdout(&o));
    assert!(fit.join("fit-state.json").is_file() && !fit.join("masks.json").exists());
    // sweep: INT to the sweep alone; it asks its running run to stop, starts no other.
    let grid = d.join("grid.toml");
    let out = d.join("sweep");
    std::fs::write(
        &grid,
        format!(
            "algos = [\"omar\"]\nrewards = [\"team\"]\ndatasets = [{:?}]\nseeds = [0, 1]\nout = {:?}\n\
             set = {{ rounds = 100000, eval_every = 10, batch = 64, eval_episodes = 2 }}\n",
            data.display().to_string(),
            out.display().to_string()
        ),
    )
    .unwrap();
    let first = out.join("cn-random/omar-team/seed0");
    let o = signal_when(
        &["sweep", grid.to_str().unwrap(), "--workers", "1"],
        || first.join("metrics.jsonl").is_file(),
        "INT",
    );
    assert_stopped(&o);
    assert!(
        stdout(&o).contains("sweep: stopped; 1 runs at a checkpoint"),
        "{}",
        stdout(&o)
    );
    assert!(first.join("checkpoint.safetensors").is_file());
    assert!(!out.join("cn-random/omar-team/seed1").exists());
    let o = macca(&["sweep", grid.to_str().unwrap(), "--status"]);
    assert!(stdout(&o).contains("1 at a checkpoint"), "{}", stdout(&o));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn env_check_passes_on_the_committed_reference() {
    let _ = reference();
    // The default reference is the repository's copy.
    let o = macca(&["env", "check"]);
    let out = stdout(&o);
    assert!(o.status.success(), "{out}{}", stderr(&o));
    assert!(out.contains("simple_spread (cn): 9/9 episodes within 1e-6"), "{out}");
    assert!(out.contains("simple_tag (pp): 9/9"), "{out}");
    assert!(out.contains("simple_world (world): 9/9"), "{out}");
    let last = out.trim_end().lines().last().unwrap();
    assert!(
        last.starts_with("conformance: 27/27 episodes within 1e-6 (max abs error "),
        "{last}"
    );
}

#[test]
fn env_check_fails_on_a_changed_reference_and_replay_round_trips() {
    let r = reference();
    let d = tmpdir("replay");
    let ours = d.join("ours.json");
    let o = macca(&[
        "env",
        "replay",
        "--reference",
        r.to_str().unwrap(),
        "--out",
        ours.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // An output that cannot be written is a failure of the machine (exit 1), not bad input.
    let o = macca(&[
        "env",
        "replay",
        "--reference",
        r.to_str().unwrap(),
        "--out",
        "/dev/full/ours.json",
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("/dev/full/ours.json: cannot write: "), "{err}");
    // Our own replay passes at zero tolerance.
    let o = macca(&[
        "env",
        "check",
        "--reference",
        ours.to_str().unwrap(),
        "--tolerance",
        "0",
    ]);
    assert!(o.status.success(), "{}", stdout(&o));
    // Change one reward of one episode: exactly that episode fails, exit 1.
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&r).unwrap()).unwrap();
    let x = v["episodes"][13]["steps"][20]["rewards"][0].as_f64().unwrap();
    v["episodes"][13]["steps"][20]["rewards"][0] = serde_json::json!(x + 0.01);
    let changed = d.join("changed.json");
    std::fs::write(&changed, serde_json::to_vec(&v).unwrap()).unwrap();
    let o = macca(&["env", "check", "--reference", changed.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let out = stdout(&o);
    assert!(out.contains("simple_tag (pp): 8/9"), "{out}");
    assert!(out.contains("steps[20].rewards[0]"), "{out}");
    assert!(
        out.trim_end().ends_with(&"(max abs error 1.000e-2)".to_string()) || out.contains("conformance: 26/27"),
        "{out}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn bad_reference_files_are_one_line_errors_with_exit_2() {
    let r = reference();
    let d = tmpdir("bad");
    let bytes = std::fs::read(&r).unwrap();
    let trunc = d.join("trunc.json");
    std::fs::write(&trunc, &bytes[..bytes.len() - 1000]).unwrap();
    assert_bad_input(
        &macca(&["env", "check", "--reference", trunc.to_str().unwrap()]),
        "trunc.json",
    );

    let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
    v["episodes"][3]["steps"][2]["actions"][1] = serde_json::json!([0.1, 0.2, 0.3]);
    let wrong = d.join("wrong.json");
    std::fs::write(&wrong, serde_json::to_vec(&v).unwrap()).unwrap();
    let out = d.join("never.json");
    let o = macca(&[
        "env",
        "replay",
        "--reference",
        wrong.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "episodes[3].steps[2].actions[1]: expected 2 values, got 3");
    assert!(!out.exists(), "no partial output");

    v["episodes"][3]["scenario"] = serde_json::json!("simple_adversary");
    std::fs::write(&wrong, serde_json::to_vec(&v).unwrap()).unwrap();
    assert_bad_input(
        &macca(&["env", "check", "--reference", wrong.to_str().unwrap()]),
        "simple_adversary",
    );

    assert_bad_input(
        &macca(&["env", "check", "--reference", d.join("nope.json").to_str().unwrap()]),
        "nope.json",
    );
    let o = macca(&["env", "check", "--reference", r.to_str().unwrap(), "--tolerance=-1"]);
    assert_bad_input(&o, "--tolerance");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn unknown_scenarios_are_rejected() {
    assert_bad_input(
        &macca(&["env", "info", "--scenario", "simple_crypto"]),
        "unknown scenario 'simple_crypto'",
    );
    assert_bad_input(
        &macca(&["bench", "env", "--scenario", "mmm2", "--seconds", "0.1"]),
        "unknown scenario",
    );
    assert_bad_input(&macca(&["frobnicate"]), "unrecognized subcommand 'frobnicate'");
    assert_bad_input(&macca(&["bench", "env", "--envs", "many"]), "--envs");
}

#[test]
fn bench_cores_prints_each_thread_counts_rate() {
    let o = macca(&["bench", "cores", "--threads", "1,2", "--seconds", "0.05"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.starts_with("bench cores: "), "{text}");
    for needle in ["1 thread(s) ", "2 thread(s) ", "GFLOP/s (1.00x)"] {
        assert!(text.contains(needle), "lacks {needle:?}: {text}");
    }
    assert_bad_input(
        &macca(&["bench", "cores", "--seconds", "0"]),
        "--seconds: expected a number in (0, 60]",
    );
    assert_bad_input(&macca(&["bench", "cores", "--threads", "0"]), "--threads");
}

#[test]
fn env_info_describes_cn() {
    let o = macca(&["env", "info", "--scenario", "cn"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["obs_dims"], serde_json::json!([18, 18, 18]));
    assert_eq!(v["feature_names"][0][4], "landmark0.dx");
    assert_eq!(v["episode_length"], 25);
}

/// A reader that went away (`macca ... | head -0`) is no reason to panic.
#[test]
fn a_closed_stdout_is_not_a_panic() {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let o = Command::new(env!("CARGO_BIN_EXE_macca"))
        .args(["env", "info", "--scenario", "cn"])
        .stdout(writer)
        .output()
        .expect("macca runs");
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bench_env_prints_a_rate() {
    let o = macca(&[
        "bench",
        "env",
        "--scenario",
        "pp",
        "--envs",
        "64",
        "--threads",
        "2",
        "--seconds",
        "0.2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(
        out.starts_with("bench env: scenario pp, 64 envs, 2 thread(s): "),
        "{out}"
    );
    assert!(out.contains("env steps/s"));
}

#[test]
fn bench_train_times_both_runs_by_phase_and_thread_count() {
    let o = macca(&[
        "bench",
        "train",
        "--rounds",
        "3",
        "--transitions",
        "2000",
        "--threads",
        "1,2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    let lines: Vec<&str> = out.lines().filter(|l| l.starts_with("bench train: ")).collect();
    assert_eq!(lines.len(), 7, "{out}");
    assert!(
        lines[0].contains(" cores, flags ") && lines[0].contains("fused kernels: "),
        "{}",
        lines[0]
    );
    let runs = [("OMAR", 1), ("MACCA-OMAR", 1), ("OMAR", 2), ("MACCA-OMAR", 2)];
    for (line, (column, t)) in lines[1..5].iter().zip(runs) {
        assert!(
            line.starts_with(&format!(
                "bench train: {column} on CN-Expert (2000 transitions), 3 rounds"
            )),
            "{line}"
        );
        assert!(line.contains(&format!(", {t} thread(s): ")), "{line}");
        assert!(
            line.contains("first round ") && line.contains(" ms per round; 2,001 rounds: "),
            "{line}"
        );
    }
    let phases: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("  ms per round by phase: "))
        .collect();
    assert_eq!(phases.len(), 4, "{out}");
    for p in &phases {
        assert!(
            p.contains("CQL sampled actions ") && p.contains("OMAR search ") && p.contains("other "),
            "{p}"
        );
    }
    // The team reward's lookup costs nothing; MACCA's causal step does.
    let causal = |p: &str| -> f64 {
        let rest = p.split("causal step ").nth(1).expect("a causal step phase");
        rest.split(',').next().unwrap().trim().parse().expect("ms")
    };
    assert!(
        causal(phases[0]) < 1.0 && causal(phases[1]) > causal(phases[0]),
        "{out}"
    );
    // Every run counts the tasks run beside CQL's fused head (the TD targets, the
    // actors' forward pass, the search noise) inside that phase, and takes them
    // off again as overlap; MACCA-OMAR on two threads also runs its causal step
    // beside the critics.
    assert!(phases.iter().all(|p| p.contains(", overlap -")), "{out}");
    assert!(
        lines[5].starts_with("bench train: OMAR: 2 threads ") && lines[5].ends_with("x faster than 1"),
        "{out}"
    );
}

#[test]
fn bench_train_repeats_take_turns_and_report_medians() {
    let o = macca(&[
        "bench",
        "train",
        "--rounds",
        "2",
        "--transitions",
        "2000",
        "--threads",
        "1,2",
        "--repeat",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    let threads: Vec<&str> = out
        .lines()
        .filter(|l| l.contains(" on CN-Expert ("))
        .map(|l| l.split(", ").find(|p| p.contains(" thread(s): ")).unwrap_or(""))
        .collect();
    assert_eq!(threads.len(), 8, "{out}");
    // 1, 1, 2, 2 (OMAR and MACCA-OMAR at each count), then in reverse.
    let counts: Vec<char> = threads.iter().map(|p| p.chars().next().unwrap()).collect();
    assert_eq!(counts, ['1', '1', '2', '2', '2', '2', '1', '1'], "{out}");
    let medians: Vec<&str> = out.lines().filter(|l| l.contains(": median ")).collect();
    assert_eq!(medians.len(), 4, "{out}");
    assert!(medians.iter().all(|l| l.contains(" s of 2 runs (")), "{out}");
    assert_eq!(
        out.lines().filter(|l| l.ends_with("x faster than 1")).count(),
        2,
        "{out}"
    );
    assert_bad_input(
        &macca(&["bench", "train", "--repeat", "0"]),
        "--repeat: expected at least 1",
    );
    assert_bad_input(
        &macca(&["bench", "train", "--threads", "1,2,1"]),
        "--threads: expected distinct counts, got 1 twice (at positions 1 and 3)",
    );
    assert_bad_input(&macca(&["bench", "cores", "--threads", "2,2"]), "got 2 twice");
    // On a SMAC map: the three discrete learners and MACCA-OMAR, by phase, projected to the budgets.
    let o = macca(&[
        "bench",
        "train",
        "--env",
        "smac:3m",
        "--rounds",
        "2",
        "--episodes",
        "20",
        "--threads",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    for col in ["I-CQL", "OMAR", "MA-ICQ", "MACCA-OMAR"] {
        let line = out
            .lines()
            .find(|l| l.starts_with(&format!("bench train: {col} on smac:3m, 1 thread(s): ")))
            .unwrap_or_else(|| panic!("{col}: {out}"));
        assert!(
            line.contains(" ms per round (")
                && line.contains("2M transitions")
                && line.contains("the learner's update")
                && (col != "MACCA-OMAR" || line.contains("causal step")),
            "{line}"
        );
    }
    assert_bad_input(
        &macca(&["bench", "train", "--env", "pp"]),
        "--env pp: expected cn or a SMAC map",
    );
}

#[test]
fn a_bad_kernel_path_is_one_line_and_exit_2() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_macca"))
        .args(["bench", "env", "--seconds", "0.01"])
        .env("MACCA_KERNEL", "sse9")
        .output()
        .expect("run macca");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("MACCA_KERNEL=sse9") && err.contains("portable"), "{err}");
    assert!(o.stdout.is_empty());
}

/// A tiny behaviour run (seconds) for the collection tests.
fn tiny_behaviour(dir: &std::path::Path) {
    let o = macca(&[
        "behaviour",
        "train",
        "--env",
        "cn",
        "--out",
        dir.to_str().unwrap(),
        "--set",
        "transitions=15000",
        "--set",
        "warmup=2500",
        "--set",
        "eval_every=5000",
        "--set",
        "eval_episodes=20",
        "--set",
        "batch=128",
        "--set",
        "n_envs=20",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).starts_with("behaviour cn: random "), "{}", stdout(&o));
    for f in [
        "behaviour.json",
        "config.toml",
        "random.safetensors",
        "medium.safetensors",
        "expert.safetensors",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    // Written through a sibling that is renamed into place: nothing left beside it.
    let left: Vec<String> = std::fs::read_dir(dir.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
    // A directory of other things is not replaced.
    let o = macca(&[
        "behaviour",
        "train",
        "--env",
        "cn",
        "--out",
        dir.parent().unwrap().to_str().unwrap(),
    ]);
    assert_bad_input(&o, "holds no behaviour.json");
}

#[test]
fn behaviour_train_collect_every_tier_and_dataset_info() {
    let d = tmpdir("collect");
    let pol = d.join("policies");
    tiny_behaviour(&pol);
    for tier in ["random", "medium", "expert", "medium-replay"] {
        let out = d.join(tier);
        // Medium-Replay is the training's buffer: its size is not asked for.
        let size: &[&str] = if tier == "medium-replay" {
            &[]
        } else {
            &["--transitions", "2000"]
        };
        let o = macca(
            &[
                &["collect", "--env", "cn", "--tier", tier][..],
                size,
                &["--policies", pol.to_str().unwrap(), "--out", out.to_str().unwrap()],
            ]
            .concat(),
        );
        assert!(o.status.success(), "{tier}: {}", stderr(&o));
        assert!(
            stdout(&o).starts_with(&format!("collected cn {tier}")),
            "{}",
            stdout(&o)
        );
        let info = macca(&["dataset", "info", out.to_str().unwrap()]);
        assert!(info.status.success(), "{}", stderr(&info));
        let text = stdout(&info);
        assert!(
            text.contains(&format!("tier: {tier}")) && text.contains("validation: ok"),
            "{text}"
        );
    }
    // The same seed gives the same bytes.
    let again = d.join("expert-again");
    let o = macca(&[
        "collect",
        "--env",
        "cn",
        "--tier",
        "expert",
        "--transitions",
        "2000",
        "--policies",
        pol.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    assert_eq!(
        std::fs::read(d.join("expert/data.npz")).unwrap(),
        std::fs::read(again.join("data.npz")).unwrap()
    );
    // cn-sparse reuses cn's policies and has no individual rewards.
    let sparse = d.join("sparse");
    let o = macca(&[
        "collect",
        "--env",
        "cn-sparse",
        "--tier",
        "expert",
        "--transitions",
        "500",
        "--policies",
        pol.to_str().unwrap(),
        "--out",
        sparse.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&macca(&["dataset", "info", sparse.to_str().unwrap()]));
    assert!(text.contains("env: cn-sparse"), "{text}");
    // Export to OMAR's layout and back.
    let omar = d.join("omar");
    let o = macca(&[
        "dataset",
        "export",
        "--format",
        "omar",
        d.join("expert").to_str().unwrap(),
        omar.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(omar.join("obs_0.npy").exists() && omar.join("rews_2.npy").exists());
    let back = d.join("back");
    let o = macca(&[
        "dataset",
        "import",
        "--format",
        "omar",
        omar.to_str().unwrap(),
        back.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));

    // Bad input: one line, exit 2, nothing written.
    let p = pol.to_str().unwrap();
    let bad = d.join("bad");
    let b = bad.to_str().unwrap();
    let existing = d.join("expert");
    let existing = existing.to_str().unwrap();
    let cases: [(&[&str], &str); 6] = [
        (
            &["collect", "--env", "cn", "--tier", "best", "--policies", p, "--out", b],
            "unknown tier 'best'",
        ),
        (
            &[
                "collect",
                "--env",
                "mpe",
                "--tier",
                "expert",
                "--policies",
                p,
                "--out",
                b,
            ],
            "unknown scenario 'mpe'",
        ),
        (
            &[
                "collect",
                "--env",
                "cn",
                "--tier",
                "expert",
                "--transitions",
                "0",
                "--policies",
                p,
                "--out",
                b,
            ],
            "--transitions",
        ),
        (
            &[
                "collect",
                "--env",
                "pp",
                "--tier",
                "expert",
                "--policies",
                p,
                "--out",
                b,
            ],
            "trained for 'cn'",
        ),
        (
            &[
                "collect",
                "--env",
                "cn",
                "--tier",
                "expert",
                "--policies",
                "/nonexistent",
                "--out",
                b,
            ],
            "behaviour.json",
        ),
        (
            &[
                "collect",
                "--env",
                "cn",
                "--tier",
                "expert",
                "--policies",
                p,
                "--out",
                existing,
            ],
            "exists",
        ),
    ];
    for (args, needle) in cases {
        assert_bad_input(&macca(args), needle);
    }
    assert!(!bad.exists(), "no partial output");
    assert_bad_input(
        &macca(&["behaviour", "train", "--env", "cn", "--out", b, "--set", "gamma_typo=1"]),
        "unknown key 'gamma_typo'",
    );
    assert_bad_input(
        &macca(&["behaviour", "train", "--env", "cn-sparse", "--out", b]),
        "cn-sparse",
    );
    std::fs::remove_dir_all(&d).unwrap();
}

/// `macca train` interrupted and resumed, `macca table` on the runs, `macca
/// sweep` skipping finished runs, and the learners' bad inputs.
#[test]
fn train_resume_sweep_table_and_bad_inputs() {
    let (d, data) = tiny_cn_random("train");
    let run = d.join("omar-team");
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train",
            "--algo",
            "omar",
            "--reward",
            "team",
            "--dataset",
            data.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--set",
            "rounds=20",
            "--set",
            "eval_every=10",
            "--set",
            "batch=64",
            "--set",
            "eval_episodes=3",
        ];
        args.extend_from_slice(extra);
        macca(&args)
    };
    // Options that would change nothing, and --stop-after 0, are refused before anything is written.
    assert_bad_input(
        &train(&["--set", "icq.beta=0.2"]),
        "icq.beta: only for --algo maicq (this run's is omar)",
    );
    assert_bad_input(
        &train(&["--set", "causal.lambda1=0.2"]),
        "causal.lambda1: only for --reward macca",
    );
    assert_bad_input(&train(&["--stop-after", "0"]), "--stop-after");
    assert_bad_input(&train(&["--threads", "1000"]), "expected at most");
    assert_bad_input(
        &train(&["--set", "seed=3", "--seed", "1"]),
        "seed = 3 disagrees with --seed 1",
    );
    assert!(!run.exists());
    let o = train(&["--stop-after", "10"]);
    assert_stopped(&o);
    assert!(stdout(&o).contains("stopped after round 10"), "{}", stdout(&o));
    // Resuming with another configuration is refused.
    assert_bad_input(&train(&["--set", "lr=0.02"]), "different configuration");
    // And so is another thread count, which would change the numbers.
    assert_bad_input(&train(&["--threads", "2"]), "resume with --threads 1");
    let o = train(&[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(
        out.contains("OMAR (team reward) on cn random seed 0: 20 rounds"),
        "{out}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["column"], "OMAR");
    assert!(summary["final_score"].is_number());
    assert!(run.join("curve.png").is_file() && run.join("actors.safetensors").is_file());
    let rows = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let rounds: Vec<u64> = rows
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["round"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(rounds, vec![0, 10, 20]);
    // A finished run is not retrained, and one finished with another configuration is not
    // taken for this one.
    assert!(stdout(&train(&[])).contains("already finished"));
    assert_bad_input(&train(&["--set", "lr=0.02"]), "finished with another configuration");

    // A sweep of one more run (MA-ICQ), then the table of both.
    let grid = d.join("grid.toml");
    let sweep_out = d.join("sweep");
    std::fs::write(
        &grid,
        format!(
            "algos = [\"maicq\"]\nrewards = [\"team\"]\ndatasets = [\"{}\"]\nseeds = [0]\nout = \"{}\"\n[set]\nrounds = 10\neval_every = 5\nbatch = 64\neval_episodes = 3\n",
            data.display(),
            sweep_out.display()
        ),
    )
    .unwrap();
    // --status reports and trains nothing (writes nothing either).
    let o = macca(&["sweep", grid.to_str().unwrap(), "--status"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("not started")
            && stdout(&o).contains("1 runs, 0 finished, 0 at a checkpoint, 0 holding another run, 1 not started"),
        "{}",
        stdout(&o)
    );
    assert!(!sweep_out.exists());
    // The run stopped at a checkpoint (as a killed sweep leaves it), then the sweep resumes it.
    let job = sweep_out.join("cn-random").join("maicq-team").join("seed0");
    let mut argv = vec![
        "train",
        "--algo",
        "maicq",
        "--reward",
        "team",
        "--dataset",
        data.to_str().unwrap(),
    ];
    argv.extend(["--seed", "0", "--out", job.to_str().unwrap(), "--stop-after", "5"]);
    for kv in ["rounds=10", "eval_every=5", "batch=64", "eval_episodes=3"] {
        argv.extend(["--set", kv]);
    }
    let o = macca(&argv);
    assert_stopped(&o);
    // (The round comes from the checkpoint file itself, not its copy checkpoint.json.)
    std::fs::remove_file(job.join("checkpoint.json")).unwrap();
    let o = macca(&["sweep", grid.to_str().unwrap(), "--status"]);
    assert!(
        stdout(&o).contains("at its checkpoint of round 5") && stdout(&o).contains("0 finished, 1 at a checkpoint"),
        "{}",
        stdout(&o)
    );
    let o = macca(&["sweep", grid.to_str().unwrap(), "--workers", "1"]);
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
    let o = macca(&["sweep", grid.to_str().unwrap(), "--status"]);
    assert!(
        stdout(&o).contains("maicq-team/seed0: finished, final score"),
        "{}",
        stdout(&o)
    );
    let results = std::fs::read_to_string(sweep_out.join("results.jsonl")).unwrap();
    assert_eq!(results.lines().count(), 1, "{results}");
    let o = macca(&["sweep", grid.to_str().unwrap()]);
    assert!(stdout(&o).contains("1 runs, 1 finished, 0 to train"), "{}", stdout(&o));
    // A finished run missing from results.jsonl (a sweep stopped between the two) is added.
    std::fs::remove_file(sweep_out.join("results.jsonl")).unwrap();
    let o = macca(&["sweep", grid.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let again = std::fs::read_to_string(sweep_out.join("results.jsonl")).unwrap();
    assert_eq!(again, results);
    // A changed setting is not taken for the finished run.
    let changed = d.join("grid-changed.toml");
    let text = std::fs::read_to_string(&grid).unwrap();
    std::fs::write(&changed, text.replace("batch = 64", "batch = 32")).unwrap();
    let o = macca(&["sweep", changed.to_str().unwrap()]);
    assert_bad_input(&o, "finished with another configuration");
    // A sweep has no --out or --fresh: its message says what to do instead.
    assert!(
        !stderr(&o).contains("--fresh") && stderr(&o).contains("remove that run directory"),
        "{}",
        stderr(&o)
    );
    // --status reports the changed grid's runs instead of failing.
    let o = macca(&["sweep", changed.to_str().unwrap(), "--status"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("holds another run than the grid's") && stdout(&o).contains("1 holding another run"),
        "{}",
        stdout(&o)
    );
    // Two datasets of one env and tier would share run folders.
    let twice = d.join("grid-twice.toml");
    let copy = d.join("cn-random-copy");
    std::fs::create_dir_all(&copy).unwrap();
    std::fs::copy(data.join("card.json"), copy.join("card.json")).unwrap();
    std::fs::write(
        &twice,
        text.replace(
            &format!("datasets = [\"{}\"]", data.display()),
            &format!("datasets = [\"{}\", \"{}\"]", data.display(), copy.display()),
        ),
    )
    .unwrap();
    assert_bad_input(&macca(&["sweep", twice.to_str().unwrap()]), "would share the folder");
    let table = d.join("table");
    let o = macca(&[
        "table",
        run.to_str().unwrap(),
        sweep_out.to_str().unwrap(),
        "--out",
        table.to_str().unwrap(),
        "--marl-eval",
        "--curves",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(d.join("table.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "row,I-CQL,OMAR,MA-ICQ,MACCA-CQL,MACCA-OMAR,MACCA-ICQ"
    );
    let row: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(row[0], "Rand(CN)");
    let score = summary["final_score"].as_f64().unwrap();
    assert_eq!(row[2], format!("{score:.1} ± 0.0"));
    assert!(row[3].ends_with(" ± 0.0") && row[1].is_empty() && row[4].is_empty());
    assert!(d.join("table.md").is_file() && d.join("table.marl-eval.json").is_file());
    // A task no run has (a typo) is an error, not an empty table.
    assert_bad_input(
        &macca(&["table", run.to_str().unwrap(), "--tasks", "cn-expret"]),
        "--tasks: no run of task 'cn-expret' (the runs have: cn-random)",
    );
    assert!(d.join("table-curves").join("Rand_CN__OMAR.png").is_file());
    // The runs packed into a compact record read back as the same table.
    let rec = d.join("curves.json.gz");
    let o = macca(&[
        "record",
        run.to_str().unwrap(),
        sweep_out.to_str().unwrap(),
        "--out",
        rec.to_str().unwrap(),
    ]);
    assert!(
        o.status.success() && stdout(&o).contains("2 runs"),
        "{}{}",
        stdout(&o),
        stderr(&o)
    );
    let o = macca(&[
        "table",
        rec.to_str().unwrap(),
        "--out",
        d.join("from-record").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(d.join("from-record.csv")).unwrap(), csv);
    let fig = d.join("fig.png");
    let o = macca(&[
        "figure",
        rec.to_str().unwrap(),
        "--row",
        "Rand(CN)",
        "--columns",
        "OMAR,MA-ICQ",
        "--out",
        fig.to_str().unwrap(),
    ]);
    assert!(o.status.success() && fig.is_file(), "{}", stderr(&o));
    assert_bad_input(
        &macca(&[
            "figure",
            rec.to_str().unwrap(),
            "--row",
            "Rand(CN)",
            "--columns",
            "GT-OMAR",
            "--out",
            fig.to_str().unwrap(),
        ]),
        "no run of GT-OMAR on Rand(CN)",
    );
    // The marl-eval JSON reads back as input: the same table, without the run directories.
    let back = d.join("back");
    let o = macca(&[
        "table",
        d.join("table.marl-eval.json").to_str().unwrap(),
        "--out",
        back.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(d.join("back.csv")).unwrap(), csv);
    // ... and a run in it given again is refused.
    assert_bad_input(
        &macca(&[
            "table",
            d.join("table.marl-eval.json").to_str().unwrap(),
            run.to_str().unwrap(),
        ]),
        "given twice",
    );
    // --last 2: each run's mean over its last two evaluations.
    let last = d.join("last");
    let o = macca(&[
        "table",
        run.to_str().unwrap(),
        "--last",
        "2",
        "--out",
        last.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let scores: Vec<f64> = rows
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["score"]
                .as_f64()
                .unwrap()
        })
        .collect();
    let csv = std::fs::read_to_string(d.join("last.csv")).unwrap();
    let row: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(row[2], format!("{:.1} ± 0.0", (scores[1] + scores[2]) / 2.0));
    assert_bad_input(
        &macca(&["table", run.to_str().unwrap(), "--best", "--last", "2"]),
        "exclude each other",
    );

    // Bad inputs.
    let x = d.join("x");
    let bad_train = |extra: &[&str], dataset: &std::path::Path, out: &std::path::Path| {
        let mut args = vec![
            "train",
            "--dataset",
            dataset.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        macca(&args)
    };
    assert_bad_input(&bad_train(&["--algo", "sac"], &data, &x), "unknown algorithm 'sac'");
    assert_bad_input(
        &bad_train(&["--algo", "omar", "--reward", "shapley"], &data, &x),
        "unknown reward mode 'shapley'",
    );
    assert_bad_input(
        &bad_train(&["--algo", "omar", "--set", "no_such_key=1"], &data, &x),
        "unknown key 'no_such_key'",
    );
    let sparse = d.join("cn-sparse");
    let o = collect_tiny("cn-sparse", "random", 500, &sparse);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_bad_input(
        &bad_train(&["--algo", "omar", "--reward", "individual"], &sparse, &d.join("y")),
        "needs the dataset's individual_rewards",
    );
    assert!(!d.join("y").exists(), "no partial output");
    let _ = std::fs::remove_dir_all(&d);
}

/// A grid of ablation variants, then the ablation layouts of its runs.
#[test]
fn ablation_variants_and_layouts() {
    let (d, data) = tiny_cn_random("ablation");
    let grid = d.join("grid.toml");
    let out = d.join("runs");
    std::fs::write(
        &grid,
        format!(
            "algos = [\"icql\"]\nrewards = [\"macca\"]\ndatasets = [\"{}\"]\nseeds = [0]\nout = \"{}\"\n\
             [set]\nrounds = 100\neval_every = 50\nbatch = 64\neval_episodes = 3\n\
             [[variants]]\ntag = \"l1-0\"\nset = {{ causal = {{ lambda1 = 0.0 }} }}\n\
             [[variants]]\ntag = \"l1-0.5\"\nset = {{ causal = {{ lambda1 = 0.5, threshold = 0.3 }} }}\n",
            data.display(),
            out.display()
        ),
    )
    .unwrap();
    let o = macca(&["sweep", grid.to_str().unwrap(), "--workers", "2"]);
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
    let run0 = out.join("cn-random/icql-macca-l1-0/seed0");
    let rows = std::fs::read_to_string(run0.join("metrics.jsonl")).unwrap();
    let at100: serde_json::Value = rows
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|r| r["round"] == 100)
        .expect("an evaluation at round 100");
    let rho = at100["rho_sr"].as_f64().expect("density logged at each evaluation");
    assert!((0.0..=1.0).contains(&rho) && at100["rho_ar"].is_number());

    let table = |layout: &str| {
        let t = d.join(format!("t-{layout}"));
        let o = macca(&[
            "table",
            out.to_str().unwrap(),
            "--layout",
            layout,
            "--out",
            t.to_str().unwrap(),
        ]);
        (
            o,
            std::fs::read_to_string(d.join(format!("t-{layout}.csv"))).unwrap_or_default(),
        )
    };
    let (o, csv) = table("lambda1");
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "task,method,lambda1,t=100,t=300,t=500,t=1000,t=2000");
    assert_eq!(lines.len(), 3, "{csv}");
    let first: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(&first[..3], &["Rand(CN)", "MACCA-CQL", "0"]);
    let score = at100["score"].as_f64().unwrap();
    assert_eq!(first[3], format!("{score:.1} ± 0.0 ({rho:.2})"));
    assert!(first[4].is_empty(), "no evaluation at round 300");
    assert!(lines[2].starts_with("Rand(CN),MACCA-CQL,0.5,"), "{csv}");
    // h: one row per threshold, from the final mask report.
    let (o, csv) = table("h");
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "task,method,h,score,rho_sr,rho_ar,causal loss");
    assert_eq!(lines.len(), 3, "two thresholds: {csv}");
    assert!(lines[1].starts_with("Rand(CN),MACCA-CQL,0.1,") && lines[2].starts_with("Rand(CN),MACCA-CQL,0.3,"));
    // No cn-sparse runs: the sparse layout says so.
    let (o, _) = table("sparse");
    assert_bad_input(&o, "it needs runs on cn-sparse");
    let (o, _) = table("nonsense");
    assert_bad_input(&o, "unknown table layout 'nonsense'");
    let _ = std::fs::remove_dir_all(&d);
}

/// `macca collect` of a few transitions with the shipped policies.
/// A 30-step causal fit of a small model on `data` into `out` (`seed`: `seed=N`).
fn tiny_fit(data: &std::path::Path, out: &std::path::Path, seed: &str) -> Output {
    let sets = [
        "steps=30",
        "batch_size=128",
        "hidden=32",
        "mask_hidden=32",
        "snapshot_rows=256",
        seed,
    ];
    causal_fit(data, out, &sets, &[])
}

/// `DIR/synth`: 2,000 transitions of the synthetic linear task.
fn synth_linear(dir: &std::path::Path) -> PathBuf {
    let data = dir.join("synth");
    let o = macca(&[
        "causal",
        "synth",
        "--task",
        "linear",
        "--out",
        data.to_str().unwrap(),
        "--transitions",
        "2000",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    data
}

/// `macca causal eval FIT --dataset DATA`.
fn causal_eval(fit: &std::path::Path, data: &std::path::Path) -> Output {
    macca(&[
        "causal",
        "eval",
        fit.to_str().unwrap(),
        "--dataset",
        data.to_str().unwrap(),
    ])
}

/// `macca causal fit --dataset DATA --out OUT`, each of `sets` as `--set`, then `extra`.
fn causal_fit(data: &std::path::Path, out: &std::path::Path, sets: &[&str], extra: &[&str]) -> Output {
    let mut args = vec![
        "causal",
        "fit",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    for s in sets {
        args.extend(["--set", s]);
    }
    args.extend(extra);
    macca(&args)
}

/// `macca causal eval`: the report beside the model's split carries the equal
/// split's (every agent given R / N) and the true-parents reference's, for a
/// model in any input form (the reference reads the joint frame, where the
/// true parents are named).
#[test]
fn causal_eval_reports_the_equal_split_and_the_reference() {
    let d = tmpdir("causal-eval");
    let data = synth_linear(&d);
    for form in ["joint", "own-first", "shared"] {
        let fit = d.join(format!("fit-{form}"));
        let inputs = format!("inputs={form}");
        let o = causal_fit(
            &data,
            &fit,
            &["steps=40", "batch_size=128", "hidden=32", "mask_hidden=32", &inputs],
            &[],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        let o = causal_eval(&fit, &data);
        let out = stdout(&o);
        assert!(o.status.success(), "{out}{}", stderr(&o));
        assert!(
            out.contains("equal split (every agent given R / 3; same convention): mse "),
            "{out}"
        );
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(fit.join("eval.json")).unwrap()).unwrap();
        let per: Vec<f64> = r["equal_split"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let mean = r["equal_split_mse"].as_f64().unwrap();
        assert_eq!(per.len(), 3);
        // The linear task gives each agent its own terms: R/3 misses them all.
        assert!(per.iter().all(|&v| v > 0.01), "{per:?}");
        assert!((mean - per.iter().sum::<f64>() / 3.0).abs() < 1e-12, "{mean} {per:?}");
        assert!(r["reference_mse"].as_f64().unwrap() > 0.0 && r["own_order"].as_array().unwrap().len() == 3);
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn causal_fit_resumes_and_overwrites_atomically() {
    let d = tmpdir("causal-fit");
    let data = synth_linear(&d);
    let fit = |out: &std::path::Path, extra: &[&str]| {
        let sets = [
            "steps=60",
            "checkpoint_every=20",
            "batch_size=128",
            "hidden=32",
            "mask_hidden=32",
            "snapshot_rows=256",
            // The synthetic tier's warm-up, shortened: the masks train from step 11.
            "l1_warmup=10",
            "l1_ramp=10",
        ];
        causal_fit(&data, out, &sets, extra)
    };
    let whole = d.join("whole");
    let o = fit(&whole, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let masks = |dir: &std::path::Path| std::fs::read_to_string(dir.join("masks.json")).unwrap();
    // Stopped at the checkpoint of step 40, then resumed by the same command.
    let split = d.join("split");
    let o = fit(&split, &["--stop-after", "30"]);
    assert_stopped(&o);
    assert!(stdout(&o).contains("stopped after step 40 of 60"), "{}", stdout(&o));
    assert!(split.join("fit-state.json").is_file() && !split.join("masks.json").exists());
    // An unfinished fit is not a fitted model: assign, eval and train refuse it.
    let r = d.join("r.npy");
    assert_bad_input(
        &macca(&[
            "causal",
            "assign",
            split.to_str().unwrap(),
            "--dataset",
            data.to_str().unwrap(),
            "--out",
            r.to_str().unwrap(),
        ]),
        "the causal fit there is unfinished (stopped at step 40)",
    );
    assert!(!r.exists());
    // --stop-after 0 would stop before the first step.
    assert_bad_input(&fit(&d.join("zero"), &["--stop-after", "0"]), "--stop-after");
    assert!(!d.join("zero").exists());
    let o = fit(&split, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        masks(&whole),
        masks(&split),
        "the resumed fit differs from the uninterrupted one"
    );
    assert!(!split.join("fit-state.json").exists());
    // A finished run is found finished (nothing trained, exit 0), as train's are.
    let o = fit(&split, &[]);
    assert!(
        o.status.success() && stdout(&o).contains("already finished"),
        "{}",
        stderr(&o)
    );
    // An unfinished fit of another configuration is refused.
    let third = d.join("third");
    assert_stopped(&fit(&third, &["--stop-after", "1"]));
    assert_bad_input(&fit(&third, &["--set", "lambda1=0.5"]), "another configuration");
    // With --overwrite it starts afresh there, and the same command resumes it.
    let o = fit(&third, &["--overwrite", "--set", "lambda1=0.5", "--stop-after", "20"]);
    assert_stopped(&o);
    assert!(stdout(&o).contains("stopped after step 20"), "{}", stdout(&o));
    let o = fit(&third, &["--overwrite", "--set", "lambda1=0.5", "--stop-after", "40"]);
    assert_stopped(&o);
    assert!(stdout(&o).contains("stopped after step 40"), "{}", stdout(&o));
    assert!(fit(&third, &["--overwrite", "--set", "lambda1=0.5"]).status.success());
    // --overwrite keeps the old run until the new one is complete, and resumes too.
    let before = masks(&split);
    let o = fit(&split, &["--overwrite", "--set", "lambda1=0.5", "--stop-after", "20"]);
    assert_stopped(&o);
    assert_eq!(
        masks(&split),
        before,
        "the old run is untouched while the new one is unfinished"
    );
    let o = fit(&split, &["--overwrite", "--set", "lambda1=0.5"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_ne!(masks(&split), before);
    assert_eq!(
        masks(&split),
        masks(&third),
        "one configuration, one result, however it was stopped"
    );
    let names: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(names.is_empty(), "left behind: {names:?}");
    std::fs::remove_dir_all(&d).unwrap();
}

/// `macca train --causal RUN`: the data path as a chain. A model `macca causal
/// fit` wrote is taken as it is (TCB) or trained on (TCPA); the run records its
/// digest, and another model is another run.
#[test]
fn train_starts_from_a_fitted_causal_model() {
    let (d, data) = tiny_cn_random("causal-init");
    let fit = |out: &std::path::Path, seed: &str| tiny_fit(&data, out, seed);
    let (fit_a, fit_b) = (d.join("fit-a"), d.join("fit-b"));
    assert!(fit(&fit_a, "seed=0").status.success());
    assert!(fit(&fit_b, "seed=1").status.success());
    let train = |out: &std::path::Path, causal: &std::path::Path, schedule: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--algo",
            "omar",
            "--reward",
            "macca",
            "--dataset",
            data.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--causal",
            causal.to_str().unwrap(),
        ];
        let schedule = format!("schedule={schedule}");
        for s in [
            "rounds=10",
            "eval_every=5",
            "batch=64",
            "eval_episodes=3",
            schedule.as_str(),
        ] {
            args.extend(["--set", s]);
        }
        args.extend_from_slice(extra);
        macca(&args)
    };
    for schedule in ["tcb", "tcpa"] {
        let run = d.join(format!("run-{schedule}"));
        let o = train(&run, &fit_a, schedule, &[]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stdout(&o).contains("causal model: team MSE"), "{}", stdout(&o));
        let cfg: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
        let digest = cfg["causal_init"]["digest"].as_str().unwrap().to_string();
        assert_eq!(cfg["causal_init"]["steps"], 30);
        let want = std::fs::read(fit_a.join("model.safetensors")).unwrap();
        assert!(digest.starts_with(&format!("{}:", want.len())), "{digest}");
        // The same command finds it finished; another fitted model is another run.
        assert!(stdout(&train(&run, &fit_a, schedule, &[])).contains("already finished"));
        assert_bad_input(
            &train(&run, &fit_b, schedule, &[]),
            "finished with another configuration",
        );
    }
    // TCB takes the model as it is: its masks and rewards are the fit's.
    let fitted: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fit_a.join("masks.json")).unwrap()).unwrap();
    let used: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("run-tcb/causal/masks.json")).unwrap()).unwrap();
    assert_eq!(fitted["steps"], used["steps"]);
    assert_eq!(fitted["state_to_reward"], used["state_to_reward"]);
    // TCPA trains on from it: 10 more steps.
    let trained: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("run-tcpa/causal/masks.json")).unwrap()).unwrap();
    assert_eq!(trained["steps"], 40);
    // A model of another dataset shape, and a run directory that is not one, are refused.
    let synth = d.join("synth");
    assert!(macca(&[
        "causal",
        "synth",
        "--task",
        "linear",
        "--out",
        synth.to_str().unwrap(),
        "--transitions",
        "500"
    ])
    .status
    .success());
    let other = d.join("fit-synth");
    let sets = [
        "steps=5",
        "batch_size=64",
        "hidden=16",
        "mask_hidden=16",
        "snapshot_rows=64",
    ];
    assert!(causal_fit(&synth, &other, &sets, &[]).status.success());
    assert_bad_input(
        &train(&d.join("x"), &other, "tcb", &[]),
        "the checkpoint is for 3 agents, joint state 18",
    );
    assert_bad_input(
        &train(&d.join("y"), &d.join("nowhere"), "tcb", &[]),
        "not a run directory",
    );
    let o = macca(&[
        "train",
        "--algo",
        "omar",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        d.join("z").to_str().unwrap(),
        "--causal",
        fit_a.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "only reward mode macca uses a causal model");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn smac_info_rollouts_render_and_bench() {
    let o = macca(&["env", "info", "--scenario", "smac:MMM2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["obs_size"], 176);
    assert_eq!(v["state_size"], 322);
    assert_eq!(v["n_actions"], 18);

    let o = macca(&[
        "env",
        "rollouts",
        "--scenario",
        "smac:3m",
        "--policy",
        "scripted",
        "--episodes",
        "20",
        "--seed",
        "3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    assert!(
        out.starts_with("smac:3m scripted policy, 20 episodes (seed 3): win rate "),
        "{out}"
    );
    // Seeded: the same command prints the same line.
    let again = macca(&[
        "env",
        "rollouts",
        "--scenario",
        "smac:3m",
        "--policy",
        "scripted",
        "--episodes",
        "20",
        "--seed",
        "3",
    ]);
    assert_eq!(stdout(&again), out);

    let d = tmpdir("smac-render");
    let gif = d.join("ep.gif");
    let o = macca(&[
        "env",
        "render",
        "--scenario",
        "smac:2s3z",
        "--seed",
        "0",
        "--policy",
        "random",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");

    let o = macca(&[
        "bench",
        "env",
        "--scenario",
        "smac:3m",
        "--envs",
        "16",
        "--seconds",
        "0.1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("env steps/s"), "{}", stdout(&o));

    // Bad input: one line, exit 2, nothing written.
    assert_bad_input(
        &macca(&["env", "info", "--scenario", "smac:4m"]),
        "unknown scenario 'smac:4m'",
    );
    assert_bad_input(
        &macca(&["env", "rollouts", "--scenario", "smac:3m", "--policy", "clever"]),
        "--policy: expected random, scripted or spread, got 'clever'",
    );
    assert_bad_input(
        &macca(&["env", "rollouts", "--scenario", "smac:3m", "--episodes", "0"]),
        "--episodes",
    );
    let none = d.join("none.gif");
    assert_bad_input(
        &macca(&[
            "env",
            "render",
            "--scenario",
            "smac:9m",
            "--out",
            none.to_str().unwrap(),
        ]),
        "unknown scenario",
    );
    assert!(!none.exists());
    assert_bad_input(
        &macca(&["bench", "env", "--scenario", "smac:2s4z", "--seconds", "0.1"]),
        "unknown scenario",
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn causal_benchmark_families_synth_and_resume() {
    let d = tmpdir("causal-bench");
    let data = d.join("weak");
    let o = macca(&[
        "causal",
        "synth",
        "--task",
        "weak-3",
        "--transitions",
        "500",
        "--out",
        data.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("identifiability per-agent"), "{}", stdout(&o));
    let card: serde_json::Value = serde_json::from_slice(&std::fs::read(data.join("card.json")).unwrap()).unwrap();
    assert_eq!(card["extra"]["family"], "weak-3");
    assert_bad_input(
        &macca(&[
            "causal",
            "synth",
            "--task",
            "weak-0",
            "--out",
            d.join("x").to_str().unwrap(),
        ]),
        "unknown benchmark task 'weak-0'",
    );
    assert!(!d.join("x").exists());

    let out = d.join("bench");
    let args = [
        "causal",
        "bench",
        "--tasks",
        "small",
        "--set",
        "steps=30",
        "--set",
        "hidden=16",
        "--set",
        "mask_hidden=16",
        "--set",
        "batch_size=64",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = macca(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("| small | per-agent | 3 | 24 | 10000 |"), "{text}");
    assert!(text.contains("targets met on "), "{text}");
    for ext in ["md", "csv", "json"] {
        assert!(d.join(format!("bench.{ext}")).exists());
    }
    assert!(!d.join("bench.partial.json").exists());
    // A record of finished families (what an interrupted run leaves) is resumed.
    std::fs::copy(d.join("bench.json"), d.join("bench.partial.json")).unwrap();
    let again = macca(&args);
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(
        stdout(&again).contains("resuming: 1 families already in"),
        "{}",
        stdout(&again)
    );
    assert_eq!(
        std::fs::read_to_string(d.join("bench.md")).unwrap().lines().count(),
        3,
        "one family's table"
    );
    assert_bad_input(
        &macca(&["causal", "bench", "--tasks", "bogus"]),
        "unknown benchmark task 'bogus'",
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn smac_random_tier_collects_a_discrete_dataset_and_other_tiers_say_why_not() {
    let dir = tmpdir("smac-collect");
    let out = dir.join("3m-random");
    let o = macca(&[
        "collect",
        "--env",
        "smac:3m",
        "--tier",
        "random",
        "--episodes",
        "20",
        "--seed",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("collected smac:3m random: 20 episodes"),
        "{}",
        stdout(&o)
    );
    let info = macca(&["dataset", "info", out.to_str().unwrap()]);
    let text = stdout(&info);
    assert!(info.status.success(), "{}", stderr(&info));
    for needle in [
        "format: macca-dataset version 2",
        "actions: discrete, one of 9 per agent",
        "battles: ",
        "metric: win_rate",
        "validation: ok",
    ] {
        assert!(text.contains(needle), "lacks {needle:?}: {text}");
    }
    let e = dir.join("3m-expert");
    let none = dir.join("no-policies");
    assert_bad_input(
        &macca(&[
            "collect",
            "--env",
            "smac:3m",
            "--tier",
            "expert",
            "--policies",
            none.to_str().unwrap(),
            "--out",
            e.to_str().unwrap(),
        ]),
        "cannot read behaviour record",
    );
    assert!(!e.exists(), "nothing written");
    assert_bad_input(
        &macca(&[
            "collect",
            "--env",
            "cn",
            "--tier",
            "random",
            "--episodes",
            "3",
            "--out",
            e.to_str().unwrap(),
        ]),
        "--episodes: only for the SMAC maps",
    );
    // An empty collection or rollout is refused before any work, every tier alike.
    for tier in ["random", "expert"] {
        assert_bad_input(
            &macca(&[
                "collect",
                "--env",
                "smac:3m",
                "--tier",
                tier,
                "--episodes",
                "0",
                "--out",
                e.to_str().unwrap(),
            ]),
            "--episodes: expected at least 1",
        );
        assert!(!e.exists(), "nothing written");
    }
    assert_bad_input(
        &macca(&["env", "rollouts", "--scenario", "smac:3m", "--episodes", "0"]),
        "--episodes: expected at least 1",
    );
    // OMAR's layout is continuous: a discrete dataset is refused.
    assert_bad_input(
        &macca(&[
            "dataset",
            "export",
            "--format",
            "omar",
            out.to_str().unwrap(),
            e.to_str().unwrap(),
        ]),
        "OMAR's layout holds continuous actions",
    );
    // The causal model fits it (one-hot actions over the available ones).
    let o = causal_fit(&out, &e, &["steps=20", "batch_size=64"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let masks = std::fs::read_to_string(e.join("masks.json")).unwrap();
    assert!(masks.contains("\"agent2.attack.enemy1\""), "SMAC's action names");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `macca behaviour train --env smac:3m` (a tiny QMIX run), interrupted by a
/// kill and resumed by the same command, then every tier collected from it.
#[test]
fn smac_behaviour_trains_resumes_and_collects_every_tier() {
    let dir = tmpdir("smac-behaviour");
    let run = dir.join("qmix-3m");
    let args = |out: &std::path::Path| -> Vec<String> { tiny_qmix_3m(out, 400) };
    let a: Vec<String> = args(&run);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let o = macca(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("behaviour smac:3m: greedy win rate (mean return) over 8 battles"),
        "{}",
        stdout(&o)
    );
    // Each snapshot's measurement for the tiers is logged.
    assert!(
        stderr(&o).contains("tiers: the snapshot at         0 steps over    8 greedy battles"),
        "{}",
        stderr(&o)
    );
    for f in [
        "behaviour.json",
        "expert.safetensors",
        "medium.safetensors",
        "checkpoint/checkpoint.json",
        "medium-replay.episodes",
    ] {
        assert!(run.join(f).is_file(), "{f}");
    }
    // Once the tiers are chosen the episode log may go: a finished run asked
    // again trains nothing more, writes the same record and keeps its
    // Medium-Replay episodes.
    let episodes = std::fs::read(run.join("medium-replay.episodes")).unwrap();
    std::fs::remove_file(run.join("episodes.log")).unwrap();
    let record = std::fs::read_to_string(run.join("behaviour.json")).unwrap();
    let o = macca(&a);
    assert!(o.status.success(), "{}", stderr(&o));
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("behaviour.json")).unwrap()).unwrap();
    let first: serde_json::Value = serde_json::from_str(&record).unwrap();
    assert_eq!(first["snapshots"], again["snapshots"]);
    assert_eq!(std::fs::read(run.join("medium-replay.episodes")).unwrap(), episodes);
    assert_eq!(
        first["curve"].as_array().unwrap().len(),
        again["curve"].as_array().unwrap().len()
    );
    // A different setting is refused by name.
    let mut b = a.clone();
    b.push("--set");
    b.push("lr=0.01");
    assert_bad_input(&macca(&b), "lr: the checkpoint has 0.001");
    for tier in ["expert", "medium", "medium-replay"] {
        let out = dir.join(format!("3m-{tier}"));
        // Medium-Replay is the training's buffer: its size is not asked for.
        let episodes: &[&str] = if tier == "medium-replay" {
            &[]
        } else {
            &["--episodes", "10"]
        };
        let o = macca(
            &[
                &["collect", "--env", "smac:3m", "--tier", tier][..],
                episodes,
                &["--policies", run.to_str().unwrap(), "--out", out.to_str().unwrap()],
            ]
            .concat(),
        );
        assert!(o.status.success(), "{tier}: {}", stderr(&o));
        let info = macca(&["dataset", "info", out.to_str().unwrap()]);
        assert!(stdout(&info).contains("validation: ok"), "{tier}: {}", stdout(&info));
        let card: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("card.json")).unwrap()).unwrap();
        let policy = card["behaviour_policy"].as_str().unwrap();
        assert!(policy.contains("QMIX"), "{tier}: {policy}");
        if tier == "medium-replay" {
            // From the run's episode log: no re-run.
            assert!(policy.contains("from the run's episode log"), "{policy}");
            assert!(!dir.join("3m-medium-replay.rerun").exists());
        } else {
            assert_eq!(card["episodes"], 10, "{tier}");
        }
    }
    // Without the run's Medium-Replay episodes (as with the shipped policies),
    // collect re-runs the training to Medium, to the same data; the re-run's
    // checkpoints are gone once the dataset is written.
    std::fs::remove_file(run.join("medium-replay.episodes")).unwrap();
    let out = dir.join("3m-medium-replay-rerun");
    let o = macca(&[
        "collect",
        "--env",
        "smac:3m",
        "--tier",
        "medium-replay",
        "--policies",
        run.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("card.json")).unwrap()).unwrap();
    let policy = card["behaviour_policy"].as_str().unwrap();
    assert!(policy.contains("reproduced the Medium snapshot exactly"), "{policy}");
    assert!(!dir.join("3m-medium-replay-rerun.rerun").exists());
    let logged: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("3m-medium-replay").join("card.json")).unwrap())
            .unwrap();
    for k in ["episodes", "transitions", "returns"] {
        assert_eq!(card[k], logged[k], "{k}");
    }
    // Ctrl-C: a checkpoint, then the stopped exit code with how to resume.
    let long = dir.join("qmix-3m-long");
    let mut a: Vec<String> = args(&long);
    let at = a.iter().position(|s| s == "steps=1600").unwrap();
    a[at] = "steps=1000000".into();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_macca"))
        .args(&a)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while !long.join("checkpoint/checkpoint.json").is_file() {
        assert!(start.elapsed().as_secs() < 120, "no checkpoint");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let o = child.wait_with_output().unwrap();
    assert_stopped(&o);
    assert!(
        stdout(&o).contains("interrupted; resume with the same command"),
        "{}",
        stdout(&o)
    );
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(long.join("checkpoint/checkpoint.json")).unwrap()).unwrap();
    assert!(state["counters"]["steps"].as_u64().unwrap() < 1_000_000);
    // A run in training can be plotted from its checkpoint's record.
    let png = dir.join("long.png");
    let plot = |env: &str| {
        let (l, p) = (long.to_str().unwrap(), png.to_str().unwrap());
        macca(&["behaviour", "plot", l, "--env", env, "--out", p])
    };
    let o = plot("smac:3m");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("smac:3m (in training)"), "{}", stdout(&o));
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    let o = plot("smac:2s3z");
    assert_bad_input(&o, "map: the checkpoint is of smac:3m, expected smac:2s3z");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `pp-credit` and `world-credit` collect from the shipped `pp` and `world`
/// policies, with cards that record the reward rule, the team metric, `pp`'s
/// reference scores and the true parents; `--accept-drift` is refused off the
/// particle environments.
#[test]
fn credit_variants_collect_from_the_shipped_policies() {
    let d = tmpdir("credit");
    for (env, base) in [("pp-credit", "pp"), ("world-credit", "world")] {
        let out = d.join(env);
        let o = collect_tiny(env, "expert", 500, &out);
        assert!(o.status.success(), "{}", stderr(&o));
        let card: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("card.json")).unwrap()).unwrap();
        assert_eq!(card["env"], env);
        assert_eq!(card["metric"], "team");
        assert!(
            card["team_reward"]
                .as_str()
                .unwrap()
                .contains("its own distance to the prey"),
            "{card}"
        );
        assert_eq!(card["true_parents"]["state"].as_array().unwrap().len(), 3);
        let base_card: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(
                std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join(format!("../../assets/behaviour/{base}/behaviour.json")),
            )
            .unwrap(),
        )
        .unwrap();
        assert_eq!(card["reference_scores"], base_card["reference_scores"]);
    }
    let smac = d.join("smac");
    let o = macca(&[
        "collect",
        "--env",
        "smac:3m",
        "--tier",
        "random",
        "--episodes",
        "4",
        "--accept-drift",
        "--out",
        smac.to_str().unwrap(),
    ]);
    assert_bad_input(&o, "--accept-drift: only for the particle scenarios' medium-replay");
    assert!(!smac.exists(), "no partial output");
    std::fs::remove_dir_all(&d).unwrap();
}

/// The learners' numbers on two threads are the same run after run, and those
/// of one thread: the fused kernels' split, the tasks run beside CQL's fused
/// head, and MACCA's causal step beside the critics (TCPA) all compute what one
/// thread computes. (The second holds where libtorch's own ops give the same
/// numbers on one and two threads at these sizes, as on this project's machines;
/// only the first is promised everywhere.)
#[test]
fn learners_give_one_threads_numbers_on_two() {
    let (d, data) = tiny_cn_random("threads");
    let fit = d.join("fit");
    assert!(tiny_fit(&data, &fit, "seed=0").status.success());
    for (algo, reward) in [("omar", "team"), ("icql", "team"), ("omar", "macca")] {
        let actors = |threads: &str, tag: &str| {
            let run = d.join(format!("{algo}-{reward}-{threads}{tag}"));
            let mut args = vec![
                "train",
                "--algo",
                algo,
                "--reward",
                reward,
                "--dataset",
                data.to_str().unwrap(),
                "--out",
                run.to_str().unwrap(),
                "--threads",
                threads,
            ];
            if reward == "macca" {
                args.extend(["--causal", fit.to_str().unwrap(), "--set", "schedule=tcpa"]);
            }
            for s in ["rounds=12", "eval_every=6", "batch=256", "eval_episodes=2"] {
                args.extend(["--set", s]);
            }
            let o = macca(&args);
            assert!(o.status.success(), "{algo} {reward} on {threads}: {}", stderr(&o));
            std::fs::read(run.join("actors.safetensors")).unwrap()
        };
        let two = actors("2", "");
        assert!(
            two == actors("2", "-again"),
            "{algo} on {reward} rewards: 2 threads, two runs, two results"
        );
        assert!(
            two == actors("1", ""),
            "{algo} on {reward} rewards: 2 threads changed the actors"
        );
    }
}

#[test]
fn write_errors_exit_1_in_one_line_naming_the_output() {
    let (d, data) = tiny_cn_random("write-errors");
    // /proc takes no new entries, whoever runs the test (root included).
    for (args, out) in [
        (
            vec![
                "dataset",
                "export",
                "--format",
                "omar",
                data.to_str().unwrap(),
                "/proc/macca-x/y",
            ],
            "/proc/macca-x",
        ),
        (
            vec![
                "collect",
                "--env",
                "cn",
                "--tier",
                "random",
                "--transitions",
                "50",
                "--out",
                "/proc/self/ds",
            ],
            "/proc/self/ds",
        ),
    ] {
        let o = macca(&args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.starts_with(&format!("error: {out}: cannot write: ")), "{err}");
        assert_eq!(err.matches("os error").count(), 1, "the cause is said once: {err}");
        assert!(!err.contains(".tmp-"), "the output is named, not its temporary: {err}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn the_help_examples_of_set_are_accepted() {
    let (d, data) = tiny_cn_random("help-examples");
    let card = macca_data::Dataset::load_card(&data).unwrap();
    let help = stdout(&macca(&["train", "--help"])) + &stdout(&macca(&["causal", "fit", "--help"]));
    // "... e.g. `--set seed=1` (train: `--set rounds=500`, ...; causal fit: `--set steps=5000`)."
    let text = help.split_whitespace().collect::<Vec<_>>().join(" ");
    let ex = |s: &str| -> Vec<String> {
        s.split("`--set ")
            .skip(1)
            .map(|e| e.split('`').next().unwrap().to_string())
            .collect()
    };
    let line = text.split("Override one option").nth(1).expect("the --set help");
    let (both, rest) = line.split_once("(train: ").expect("train's examples");
    let (t, f) = rest.split_once("; causal fit: ").expect("causal fit's examples");
    let (mut train, mut fit) = (ex(both), ex(f.split(')').next().unwrap()));
    fit.extend(train.clone());
    train.extend(ex(t));
    assert!(
        train.iter().any(|k| k.starts_with("rounds=")) && fit.iter().any(|k| k.starts_with("steps=")),
        "{train:?} {fit:?}"
    );
    for kv in &train {
        // As `macca train --algo omar --reward macca --set KV` (no --seed).
        let flags = macca_learn::Flags {
            seed: None,
            ..macca_learn::Flags::all(macca_learn::Algo::Omar, macca_learn::RewardMode::Macca, 0)
        };
        macca_learn::TrainConfig::resolve(flags, &card, None, std::slice::from_ref(kv))
            .unwrap_or_else(|e| panic!("train's help example --set {kv}: {e}"));
    }
    for kv in &fit {
        macca_causal::CausalConfig::resolve_options(card.tier, None, std::slice::from_ref(kv))
            .unwrap_or_else(|e| panic!("causal fit's help example --set {kv}: {e}"));
    }
    std::fs::remove_dir_all(&d).unwrap();
}

/// The discrete learners give the same numbers on one and two threads (MKL's
/// strict mode for the matrix products, the gradient norm summed in an order
/// the thread count does not change): batches big enough that libtorch would
/// split their sums (128 of 5,000 Expert episodes, where the critic's gradient
/// is clipped and its 256 x 256 layer's square norm was a sum libtorch splits),
/// and under MACCA rewards the causal model too (psi_r's output bias).
#[test]
fn discrete_learners_give_one_threads_numbers_on_two() {
    let d = tmpdir("smac-threads");
    let data = d.join("2s3z-expert");
    let o = macca(&[
        "collect",
        "--env",
        "smac:2s3z",
        "--tier",
        "expert",
        "--seed",
        "0",
        "--out",
        data.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for (algo, reward) in [
        ("icql", "team"),
        ("omar", "team"),
        ("maicq", "team"),
        ("omar", "individual"),
        ("qmix-cql", "team"),
        ("shaq", "team"),
        ("shaq-cql", "team"),
        ("sqddpg", "team"),
        ("omar", "macca"),
    ] {
        // MACCA's causal batches pass libtorch's 32,768-entry grain after a
        // few rounds (psi_r's output bias summed over agent rows): 8 rounds.
        let transitions = if reward == "macca" {
            "episodes.transitions=52000"
        } else {
            "episodes.transitions=13000"
        };
        let actors = |threads: &str| {
            let run = d.join(format!("{algo}-{reward}-{threads}"));
            let mut args = vec![
                "train",
                "--algo",
                algo,
                "--reward",
                reward,
                "--dataset",
                data.to_str().unwrap(),
                "--out",
                run.to_str().unwrap(),
                "--threads",
                threads,
                "--quiet",
            ];
            for s in [
                "batch=128",
                "eval_episodes=2",
                transitions,
                "episodes.eval_transitions=6500",
                "episodes.final_battles=2",
            ] {
                args.extend(["--set", s]);
            }
            let o = macca(&args);
            assert!(o.status.success(), "{algo} {reward} on {threads}: {}", stderr(&o));
            let mut files = vec![std::fs::read(run.join("actors.safetensors")).unwrap()];
            if reward == "macca" {
                for f in ["causal/model.safetensors", "causal/optim.safetensors"] {
                    files.push(std::fs::read(run.join(f)).unwrap());
                }
            }
            files
        };
        assert!(
            actors("1") == actors("2"),
            "{algo} on {reward} rewards: 2 threads changed the agents or the causal model"
        );
    }
    std::fs::remove_dir_all(&d).unwrap();
}

/// A one-seed smoke sweep of the nine SMAC methods (I-CQL, OMAR and MA-ICQ on
/// team, oracle and MACCA rewards) on a few 2s3z Expert battles at a tiny
/// budget: every run finishes with its metrics and final test, and the table
/// reads them as win rates.
#[test]
fn a_smoke_sweep_of_the_nine_smac_methods_runs_and_the_table_reads_it() {
    let d = tmpdir("smac-smoke");
    let data = d.join("2s3z-expert");
    let o = macca(&[
        "collect",
        "--env",
        "smac:2s3z",
        "--tier",
        "expert",
        "--episodes",
        "12",
        "--seed",
        "0",
        "--out",
        data.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let grid = d.join("grid.toml");
    let runs = d.join("runs");
    std::fs::write(
        &grid,
        format!(
            "algos = [\"icql\", \"omar\", \"maicq\"]\nrewards = [\"team\", \"individual\", \"macca\"]\n\
             datasets = [\"{}\"]\nseeds = [0]\nout = \"{}\"\n[set]\nbatch = 4\neval_episodes = 2\n\
             [set.episodes]\ntransitions = 1200\neval_transitions = 600\nfinal_battles = 4\n",
            data.display(),
            runs.display()
        ),
    )
    .unwrap();
    let o = macca(&["sweep", grid.to_str().unwrap(), "--workers", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut found = 0;
    for algo in ["icql", "omar", "maicq"] {
        for reward in ["team", "individual", "macca"] {
            let run = runs.join(format!("smac:2s3z-expert/{algo}-{reward}/seed0"));
            let s: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
            assert_eq!(s["final_test"]["battles"], 4, "{algo}-{reward}");
            assert!(s["final_win_rate"].is_number(), "{algo}-{reward}");
            let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
            assert!(metrics.lines().count() >= 2, "{algo}-{reward}: {metrics}");
            assert_eq!(run.join("causal/masks.json").is_file(), reward == "macca");
            found += 1;
        }
    }
    assert_eq!(found, 9);
    let out = d.join("table");
    let o = macca(&[
        "table",
        "--layout",
        "rewards",
        runs.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(out.with_extension("md")).unwrap();
    let header = md.lines().next().unwrap();
    for col in [
        "I-CQL",
        "GT-CQL",
        "MACCA-CQL",
        "OMAR",
        "GT-OMAR",
        "MACCA-OMAR",
        "MA-ICQ",
        "GT-ICQ",
        "MACCA-ICQ",
    ] {
        assert!(header.contains(&format!(" {col} |")), "{header}");
    }
    // The compact record holds the win rates and final tests: its table is the same.
    let record = d.join("record.json.gz");
    let o = macca(&["record", "--out", record.to_str().unwrap(), runs.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = macca(&["table", "--layout", "rewards", record.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stdout(&o).trim(), md.trim(), "the record's table");
    // One row, nine cells of win rates in [0, 1] with two decimals.
    let row = md.lines().nth(2).unwrap();
    let cells: Vec<&str> = row
        .split('|')
        .map(str::trim)
        .filter(|c| !c.is_empty())
        .skip(1)
        .collect();
    assert_eq!(cells.len(), 9, "{row}");
    for c in cells {
        let v: f64 = c.split(" ± ").next().unwrap().parse().unwrap();
        assert!(
            (0.0..=1.0).contains(&v) && c.split(" ± ").next().unwrap().len() == 4,
            "{row}"
        );
    }
    // The causal model alone on the same battles, in each input form: fitted,
    // drawn, and scored against the simulator's credit beside the equal split.
    for form in ["joint", "own-first", "shared"] {
        let fit = d.join(format!("fit-{form}"));
        let inputs = format!("inputs={form}");
        let o = causal_fit(&data, &fit, &["steps=30", "batch_size=64", &inputs], &[]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(stdout(&o).contains("(equal split ["), "{}", stdout(&o));
        let o = macca(&["causal", "plot", fit.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        let o = causal_eval(&fit, &data);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(
            stdout(&o).contains("no true parents: scored against the simulator's per-agent credit"),
            "{}",
            stdout(&o)
        );
        let e: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(fit.join("eval.json")).unwrap()).unwrap();
        assert_eq!(e["per_agent_mse"].as_array().unwrap().len(), 5);
        assert_eq!(e["equal_split_mae"].as_array().unwrap().len(), 5);
        let masks = std::fs::read_to_string(fit.join("masks.json")).unwrap();
        assert!(masks.contains("\"ally3.health\"") && masks.contains("\"agent4.attack.enemy2\""));
    }
    std::fs::remove_dir_all(&d).unwrap();
}
