//! `macca sweep --backend slurm` against a real Slurm: a one-node cluster on
//! this machine (scripts/slurm-local.sh, Debian's slurm-wlm and munge). Set
//! MACCA_SKIP_SLURM=1 to skip it where no cluster can be started (no root, no
//! apt); CI runs it.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn slurm_conf() -> PathBuf {
    std::env::temp_dir().join("macca-slurm-test").join("slurm.conf")
}

fn macca(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_macca"))
        .args(args)
        .env("SLURM_CONF", slurm_conf())
        .output()
        .expect("macca runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn slurm(cmd: &str, args: &[&str]) -> Output {
    Command::new(cmd)
        .args(args)
        .env("SLURM_CONF", slurm_conf())
        .output()
        .unwrap_or_else(|e| panic!("{cmd}: {e}"))
}

fn cluster(action: &str) -> Output {
    Command::new(root().join("scripts/slurm-local.sh"))
        .arg(action)
        .env("MACCA_SLURM_DIR", slurm_conf().parent().unwrap())
        .output()
        .expect("scripts/slurm-local.sh runs")
}

/// Waits until Slurm queues no task of `job` (bounded).
fn wait_for(job: &str, limit: Duration) {
    let start = Instant::now();
    loop {
        let o = slurm("squeue", &["-h", "-j", job, "-o", "%i %T"]);
        let q = String::from_utf8_lossy(&o.stdout).to_string();
        if o.status.success() && q.trim().is_empty() {
            return;
        }
        assert!(
            start.elapsed() < limit,
            "Slurm job {job} still queued after {limit:?}: {q}; logs under the sweep's slurm/logs"
        );
        std::thread::sleep(Duration::from_millis(300));
    }
}

/// The results of a sweep, keyed by run path relative to the sweep, timings removed.
fn results(sweep: &Path) -> Vec<(String, serde_json::Value)> {
    let text = std::fs::read_to_string(sweep.join("results.jsonl")).unwrap();
    let mut v: Vec<(String, serde_json::Value)> = text
        .lines()
        .map(|l| {
            let mut r: serde_json::Value = serde_json::from_str(l).unwrap();
            let run = r["run"].as_str().unwrap().to_string();
            let rel = Path::new(&run).strip_prefix(sweep).unwrap().display().to_string();
            r["summary"].as_object_mut().unwrap().remove("seconds");
            (rel, r["summary"].clone())
        })
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// A run's evaluations, timings removed.
fn metrics(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("seconds");
            v
        })
        .collect()
}

#[test]
fn slurm_sweep_equals_the_local_one_and_a_requeued_task_resumes_to_the_same_numbers() {
    if std::env::var("MACCA_SKIP_SLURM").is_ok_and(|v| v == "1") {
        eprintln!("MACCA_SKIP_SLURM=1: skipped");
        return;
    }
    let up = cluster("start");
    assert!(
        up.status.success(),
        "scripts/slurm-local.sh start failed: {}",
        text(&up)
    );
    let d = std::env::temp_dir().join(format!("macca-slurm-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let data = d.join("cn-random");
    let o = macca(&[
        "collect",
        "--env",
        "cn",
        "--tier",
        "random",
        "--transitions",
        "2500",
        "--out",
        data.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let grid = |name: &str, out: &Path| -> PathBuf {
        let g = d.join(name);
        std::fs::write(
            &g,
            format!(
                "algos = [\"omar\", \"maicq\"]\nrewards = [\"team\"]\ndatasets = [\"{}\"]\nseeds = [0, 1]\nout = \
                 \"{}\"\n[set]\nrounds = 400\neval_every = 100\ncheckpoint_every = 20\nbatch = 64\neval_episodes = 3\n",
                data.display(),
                out.display()
            ),
        )
        .unwrap();
        g
    };
    let (on_slurm, local) = (d.join("sweep-slurm"), d.join("sweep-local"));
    let (g_slurm, g_local) = (grid("slurm.toml", &on_slurm), grid("local.toml", &local));

    // --dry-run prints the script and writes nothing.
    let o = macca(&[
        "sweep",
        g_slurm.to_str().unwrap(),
        "--backend",
        "slurm",
        "--dry-run",
        "--max-parallel",
        "1",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let script = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        script.contains("#SBATCH --array=0-3%1") && script.contains("#SBATCH --requeue"),
        "{script}"
    );
    assert!(!on_slurm.exists());

    // One task at a time, so that the first can be requeued while it runs.
    let o = macca(&[
        "sweep",
        g_slurm.to_str().unwrap(),
        "--backend",
        "slurm",
        "--max-parallel",
        "1",
        "--time",
        "00:10:00",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let job: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(on_slurm.join("slurm/job.json")).unwrap()).unwrap();
    let id = job["job_id"].as_str().unwrap().to_string();
    assert!(
        text(&o).contains(&format!("submitted Slurm job {id}: 4 array tasks")),
        "{}",
        text(&o)
    );
    assert!(on_slurm.join("slurm/sweep.sbatch").is_file());

    // Requeue task 0 once its run has a checkpoint and before it finishes.
    let first = on_slurm.join("cn-random/omar-team/seed0");
    let start = Instant::now();
    loop {
        if first.join("checkpoint.json").is_file() && !first.join("summary.json").exists() {
            break;
        }
        assert!(
            !first.join("summary.json").exists(),
            "task 0 finished before it could be requeued (make its run longer)"
        );
        assert!(start.elapsed() < Duration::from_secs(180), "task 0 never checkpointed");
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = slurm("scontrol", &["requeue", &format!("{id}_0")]);
    assert!(o.status.success(), "scontrol requeue: {}", text(&o));
    let o = macca(&["sweep", g_slurm.to_str().unwrap(), "--status"]);
    assert!(text(&o).contains(&format!("(Slurm task {id}_0: ")), "{}", text(&o));
    wait_for(&id, Duration::from_secs(600));

    // The same grid on the local backend.
    let o = macca(&["sweep", g_local.to_str().unwrap(), "--workers", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    let (a, b) = (results(&on_slurm), results(&local));
    assert_eq!(a.len(), 4, "{a:?}");
    assert_eq!(a, b);
    // The requeued run stopped at a checkpoint on Slurm's signal, resumed from it,
    // and ended with the uninterrupted run's numbers.
    let log0 = std::fs::read_to_string(on_slurm.join(format!("slurm/logs/{id}_0.out"))).unwrap();
    assert!(
        log0.contains("stopped after round") && log0.contains("resuming from the checkpoint at round"),
        "{log0}"
    );
    assert_eq!(metrics(&first), metrics(&local.join("cn-random/omar-team/seed0")));
    for k in 1..4 {
        let log = std::fs::read_to_string(on_slurm.join(format!("slurm/logs/{id}_{k}.out"))).unwrap();
        assert!(log.contains("final score"), "task {k}: {log}");
    }
    // The tables built from both are the same.
    let (ta, tb) = (d.join("table-slurm"), d.join("table-local"));
    for (sweep, t) in [(&on_slurm, &ta), (&local, &tb)] {
        let o = macca(&[
            "table",
            sweep.to_str().unwrap(),
            "--layout",
            "rewards",
            "--out",
            t.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o));
    }
    assert_eq!(
        std::fs::read_to_string(ta.with_extension("md")).unwrap(),
        std::fs::read_to_string(tb.with_extension("md")).unwrap()
    );

    // Bad input: a grid naming a dataset that does not exist, sbatch missing, a rejected submission.
    let bad = d.join("bad.toml");
    let nowhere = d.join("sweep-bad");
    std::fs::write(
        &bad,
        format!(
            "algos = [\"omar\"]\ndatasets = [\"{}\"]\nseeds = [0]\nout = \"{}\"\n",
            d.join("missing").display(),
            nowhere.display()
        ),
    )
    .unwrap();
    let o = macca(&["sweep", bad.to_str().unwrap(), "--backend", "slurm"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(!nowhere.exists());
    let g2 = grid("again.toml", &nowhere);
    let o = Command::new(env!("CARGO_BIN_EXE_macca"))
        .args(["sweep", g2.to_str().unwrap(), "--backend", "slurm"])
        .env("PATH", "/nonexistent")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("sbatch is not on the PATH"), "{}", text(&o));
    assert!(!nowhere.exists());
    let o = macca(&[
        "sweep",
        g2.to_str().unwrap(),
        "--backend",
        "slurm",
        "--partition",
        "nosuchpartition",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("sbatch rejected the sweep"), "{}", text(&o));
    assert_eq!(text(&o).trim().lines().count(), 1, "{}", text(&o));
    assert!(!nowhere.exists(), "nothing is left of a rejected submission");
    let _ = std::fs::remove_dir_all(&d);
    let down = cluster("stop");
    assert!(down.status.success(), "{}", text(&down));
}
