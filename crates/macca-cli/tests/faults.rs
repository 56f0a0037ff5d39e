//! Faults a long job meets on a shared machine: a second job on the same
//! output, a full disk, and SIGKILL at any moment of any writer.

mod common;

use common::{macca, stderr, stdout, tiny_cn_random, tiny_qmix_3m};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The lock file of output directory `dir` (`.NAME.lock` beside it).
fn lock_of(dir: &Path) -> PathBuf {
    dir.with_file_name(format!(".{}.lock", dir.file_name().unwrap().to_string_lossy()))
}

/// `macca ARGS` in a process group of its own (so that the group, the job and
/// any runs it started, can be killed as one, as when a node dies).
fn spawn(args: &[String]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_macca"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .process_group(0)
        .spawn()
        .unwrap()
}

fn signal_group(child: &Child, signal: &str) {
    Command::new("kill")
        .args([&format!("-{signal}"), "--", &format!("-{}", child.id())])
        .stderr(Stdio::null())
        .status()
        .unwrap();
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn owned(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// Waits (at most two minutes) until `ready()`, failing if `child` ends first.
fn wait_until(child: &mut Child, what: &str, ready: impl Fn() -> bool) {
    let start = Instant::now();
    while !ready() {
        assert!(child.try_wait().unwrap().is_none(), "{what} ended before it was ready");
        assert!(start.elapsed() < Duration::from_secs(120), "{what}: never ready");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Refused because `holder` holds `out`: the busy exit code (73), one line
/// naming the output and the holder's process.
fn assert_busy(o: &Output, out: &Path, holder: &Child) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(73), "stdout: {} stderr: {err}", stdout(o));
    assert_eq!(err.trim_end().lines().count(), 1, "one line expected: {err}");
    let want = format!("error: {}: in use by process {} on ", out.display(), holder.id());
    assert!(err.starts_with(&want), "expected '{want}' in: {err}");
}

/// While one job writes an output (a run, a fit, a sweep, a QMIX training, a
/// collection), a second on the same output is refused naming the first; once
/// the first is killed with SIGKILL, the next job takes the output.
#[test]
fn a_second_job_on_one_output_is_refused_naming_the_holder() {
    let (d, data) = tiny_cn_random("busy");
    let data = data.display().to_string();
    let run = d.join("run");
    let train = owned(&[
        "train",
        "--algo",
        "omar",
        "--reward",
        "team",
        "--dataset",
        &data,
        "--out",
        run.to_str().unwrap(),
        "--set",
        "rounds=100000",
        "--set",
        "eval_every=10",
        "--set",
        "batch=64",
        "--set",
        "eval_episodes=2",
    ]);
    let fit = d.join("fit");
    let fit_args = owned(&[
        "causal",
        "fit",
        "--dataset",
        &data,
        "--out",
        fit.to_str().unwrap(),
        "--set",
        "steps=200000",
        "--set",
        "batch_size=64",
        "--set",
        "hidden=16",
        "--set",
        "mask_hidden=16",
    ]);
    let qmix = d.join("qmix");
    let qmix_args = owned(&[
        "behaviour",
        "train",
        "--env",
        "smac:3m",
        "--threads",
        "1",
        "--set",
        "steps=10000000",
        "--set",
        "n_envs=4",
        "--set",
        "batch=8",
        "--set",
        "buffer=16",
        "--out",
        qmix.to_str().unwrap(),
    ]);
    let big = d.join("big");
    let collect_args = owned(&[
        "collect",
        "--env",
        "cn",
        "--tier",
        "random",
        "--transitions",
        "1000000",
        "--out",
        big.to_str().unwrap(),
    ]);
    let grid = d.join("grid.toml");
    let sweep_out = d.join("sweep");
    std::fs::write(
        &grid,
        format!(
            "algos = [\"omar\"]\nrewards = [\"team\"]\ndatasets = [{data:?}]\nseeds = [0]\nout = {:?}\n\
             set = {{ rounds = 100000, eval_every = 10, batch = 64, eval_episodes = 2 }}\n",
            sweep_out.display().to_string()
        ),
    )
    .unwrap();
    let sweep_args = owned(&["sweep", grid.to_str().unwrap(), "--workers", "1"]);
    for (args, out) in [
        (&train, &run),
        (&fit_args, &fit),
        (&qmix_args, &qmix),
        (&collect_args, &big),
        (&sweep_args, &sweep_out),
    ] {
        let mut first = spawn(args);
        wait_until(&mut first, &args[0], || lock_of(out).is_file());
        assert_busy(&macca(&strs(args)), out, &first);
        signal_group(&first, "KILL");
        first.wait().unwrap();
    }
    // The run killed with SIGKILL left its lock file, unlocked: the next job on it takes it.
    let mut again = train.clone();
    again.extend(owned(&["--stop-after", "1"]));
    let o = macca(&strs(&again));
    assert_eq!(o.status.code(), Some(75), "{}", stderr(&o));
    assert!(!lock_of(&run).exists(), "a job that ended leaves no lock");
    std::fs::remove_dir_all(&d).unwrap();
}

/// `sh -c` with a file-size limit of `blocks` 512-byte blocks and SIGXFSZ
/// ignored, so that a write past it fails (EFBIG) as a full disk's does (ENOSPC).
fn macca_limited(blocks: u64, args: &[&str]) -> Output {
    Command::new("sh")
        .arg("-c")
        .arg(format!("trap '' XFSZ; ulimit -f {blocks}; exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_macca"))
        .args(args)
        .output()
        .unwrap()
}

/// The names of `dir`'s entries that start with a dot (temporaries, locks).
fn dot_entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect()
}

fn read_files(dir: &Path, names: &[&str]) -> Vec<Vec<u8>> {
    names.iter().map(|n| std::fs::read(dir.join(n)).unwrap()).collect()
}

/// A write that cannot go on (a file-size limit, as a full disk) is a one-line
/// error with exit 1 that names the output; the previous dataset or checkpoint
/// is intact, nothing half-written remains, and the job resumes once there is room.
#[test]
fn a_write_that_runs_out_of_room_keeps_the_old_output() {
    let (d, data) = tiny_cn_random("full");
    let before = read_files(&data, &["card.json", "data.npz"]);
    let o = macca_limited(
        64,
        &[
            "collect",
            "--env",
            "cn",
            "--tier",
            "random",
            "--transitions",
            "20000",
            "--overwrite",
            "--out",
            data.to_str().unwrap(),
        ],
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.starts_with(&format!("error: {}", data.display())) && err.contains("cannot write: "),
        "{err}"
    );
    assert!(!err.contains(".tmp-"), "the output is named, not its temporary: {err}");
    assert_eq!(
        read_files(&data, &["card.json", "data.npz"]),
        before,
        "the old dataset is intact"
    );
    assert_eq!(dot_entries(&d), Vec::<String>::new(), "nothing half-written beside it");
    // A run's checkpoint: the first round's stays when the second's cannot be written.
    let run = d.join("run");
    let args = |stop: &str| -> Vec<String> {
        owned(&[
            "train",
            "--algo",
            "icql",
            "--reward",
            "team",
            "--dataset",
            data.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--set",
            "rounds=50",
            "--set",
            "eval_every=10",
            "--set",
            "batch=64",
            "--set",
            "eval_episodes=2",
            "--stop-after",
            stop,
        ])
    };
    let o = macca(&strs(&args("1")));
    assert_eq!(o.status.code(), Some(75), "{}", stderr(&o));
    let ckpt = ["checkpoint.safetensors", "checkpoint.json"];
    let first = read_files(&run, &ckpt);
    let size = first[0].len() as u64;
    let o = macca_limited(size / 512 - 1, &strs(&args("2")));
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    // The resume's note, then the one error line.
    let last = err.trim_end().lines().last().unwrap_or("");
    assert_eq!(err.lines().filter(|l| l.starts_with("error")).count(), 1, "{err}");
    assert_eq!(
        last,
        format!(
            "error: {}: cannot write: File too large (os error 27)",
            run.join("checkpoint.safetensors").display()
        ),
        "{err}"
    );
    assert_eq!(read_files(&run, &ckpt), first, "the last checkpoint is intact");
    assert_eq!(
        dot_entries(&run),
        Vec::<String>::new(),
        "nothing half-written in the run"
    );
    let o = macca(&strs(&args("2")));
    assert_eq!(o.status.code(), Some(75), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("resuming from the checkpoint at round 1"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&d).unwrap();
}

/// One writer of the kill harness: the command, the directory it writes, and
/// the files whose final bytes an interrupted job must reproduce.
struct Writer {
    name: &'static str,
    args: Vec<String>,
    out: PathBuf,
    /// Files under `out` compared byte for byte with the uninterrupted job's.
    compare: Vec<&'static str>,
    /// JSON-lines files under `out` compared without their `seconds`.
    compare_lines: Vec<&'static str>,
}

/// `text`'s lines as JSON, each without its `seconds` (and, for a sweep's
/// results, without the summary's).
fn lines_without_seconds(text: &str) -> Vec<serde_json::Value> {
    text.lines()
        .map(|l| {
            let mut v: serde_json::Value =
                serde_json::from_str(l).unwrap_or_else(|e| panic!("a torn line ({e}): {l:?}"));
            strip_seconds(&mut v);
            v
        })
        .collect()
}

fn strip_seconds(v: &mut serde_json::Value) {
    if let Some(o) = v.as_object_mut() {
        o.remove("seconds");
        for x in o.values_mut() {
            strip_seconds(x);
        }
    }
}

/// Every file under `dir` that the job may leave after a kill is whole: its
/// JSON parses, its JSON lines parse one by one, its safetensors header
/// accounts for the file's length. Temporaries (dot files) are skipped: the
/// next job removes those of dead writers.
fn assert_whole(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        if p.is_dir() {
            assert_whole(&p);
            continue;
        }
        let bytes = std::fs::read(&p).unwrap();
        if name.ends_with(".jsonl") {
            let _ = lines_without_seconds(&String::from_utf8(bytes).unwrap());
        } else if name.ends_with(".json") {
            serde_json::from_slice::<serde_json::Value>(&bytes)
                .unwrap_or_else(|e| panic!("{}: torn ({e})", p.display()));
        } else if name.ends_with(".safetensors") {
            assert!(bytes.len() >= 8, "{}: torn", p.display());
            let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
            assert!(8 + n <= bytes.len(), "{}: torn header", p.display());
            let h: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n])
                .unwrap_or_else(|e| panic!("{}: torn header ({e})", p.display()));
            let end = h
                .as_object()
                .unwrap()
                .iter()
                .filter(|(k, _)| *k != "__metadata__")
                .map(|(_, t)| t["data_offsets"][1].as_u64().unwrap() as usize)
                .max()
                .unwrap_or(0);
            assert_eq!(8 + n + end, bytes.len(), "{}: torn data", p.display());
        } else if name.ends_with(".npz") || name.ends_with(".gz") {
            let tail = &bytes[bytes.len().saturating_sub(22)..];
            let whole = if name.ends_with(".npz") {
                tail.starts_with(&[0x50, 0x4b, 0x05, 0x06])
            } else {
                bytes.starts_with(&[0x1f, 0x8b]) && bytes.len() > 18
            };
            assert!(whole, "{}: torn", p.display());
        }
    }
}

/// Removes what `w` wrote (the record and the table share a directory: their files alone).
fn clear(w: &Writer) {
    for f in &w.compare {
        let _ = std::fs::remove_file(w.out.join(f));
    }
    if w.name != "record" && w.name != "table" {
        let _ = std::fs::remove_dir_all(&w.out);
    }
}

/// What the uninterrupted job left: the compared files' bytes and lines.
fn outcome(w: &Writer) -> (Vec<Vec<u8>>, Vec<Vec<serde_json::Value>>) {
    let bytes = w
        .compare
        .iter()
        .map(|f| std::fs::read(w.out.join(f)).unwrap())
        .collect();
    let lines = w
        .compare_lines
        .iter()
        .map(|f| lines_without_seconds(&std::fs::read_to_string(w.out.join(f)).unwrap()))
        .collect();
    (bytes, lines)
}

/// SIGKILL at random moments of every writer (dataset save, checkpoints,
/// causal fit output, QMIX's snapshots, episode log and checkpoint, a sweep's
/// results.jsonl, record and table regeneration), at a moment drawn uniformly
/// over the job's uninterrupted duration, until `MACCA_KILLS` kills per writer
/// (3 unless set; 29 for the 203 of docs/reliability.md) came while the job
/// ran. After each kill every file on disk is whole, and the same command then
/// finishes to the uninterrupted job's bytes.
#[test]
fn sigkill_anywhere_leaves_whole_files_and_the_rerun_finishes_as_an_uninterrupted_job() {
    let kills: usize = std::env::var("MACCA_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let (d, data) = tiny_cn_random("kills");
    let data = data.display().to_string();
    let run = d.join("run");
    let fit = d.join("fit");
    let qmix = d.join("qmix");
    let ds = d.join("ds");
    let sweep = d.join("sweep");
    let reports = d.join("reports");
    let grid = d.join("grid.toml");
    std::fs::write(
        &grid,
        format!(
            "algos = [\"icql\"]\nrewards = [\"team\"]\ndatasets = [{data:?}]\nseeds = [0, 1, 2]\nout = {:?}\n\
             set = {{ rounds = 20, eval_every = 10, batch = 64, eval_episodes = 2, checkpoint_every = 5 }}\n",
            sweep.display().to_string()
        ),
    )
    .unwrap();
    let path = |p: &Path| p.display().to_string();
    let mut writers = vec![
        Writer {
            name: "collect",
            // --overwrite: the rerun after a kill that came after the rename finds the dataset there.
            args: owned(&[
                "collect",
                "--env",
                "cn",
                "--tier",
                "random",
                "--transitions",
                "40000",
                "--overwrite",
                "--out",
            ])
            .into_iter()
            .chain([path(&ds.join("cn-random"))])
            .collect(),
            out: ds.join("cn-random"),
            compare: vec!["card.json", "data.npz"],
            compare_lines: vec![],
        },
        Writer {
            name: "train",
            args: owned(&[
                "train",
                "--algo",
                "omar",
                "--reward",
                "team",
                "--dataset",
                &data,
                "--out",
                &path(&run),
                "--set",
                "rounds=60",
                "--set",
                "eval_every=10",
                "--set",
                "checkpoint_every=3",
                "--set",
                "batch=64",
                "--set",
                "eval_episodes=2",
            ]),
            out: run.clone(),
            compare: vec!["actors.safetensors"],
            compare_lines: vec!["metrics.jsonl"],
        },
        Writer {
            name: "causal fit",
            args: owned(&[
                "causal",
                "fit",
                "--dataset",
                &data,
                "--out",
                &path(&fit),
                "--set",
                "steps=400",
                "--set",
                "checkpoint_every=20",
                "--set",
                "batch_size=64",
                "--set",
                "hidden=16",
                "--set",
                "mask_hidden=16",
                "--set",
                "snapshot_rows=256",
            ]),
            out: fit.clone(),
            compare: vec!["masks.json"],
            compare_lines: vec!["metrics.jsonl"],
        },
        Writer {
            name: "behaviour train (QMIX)",
            args: tiny_qmix_3m(&qmix, 200),
            out: qmix.clone(),
            compare: vec![
                "expert.safetensors",
                "medium.safetensors",
                "medium-replay.episodes",
                "episodes.log",
            ],
            compare_lines: vec![],
        },
        Writer {
            name: "sweep",
            args: owned(&["sweep", &path(&grid), "--workers", "1"]),
            out: sweep.clone(),
            compare: vec![],
            compare_lines: vec!["results.jsonl"],
        },
    ];
    // The record and the table read the sweep's runs, once it has finished.
    let runs: Vec<String> = (0..3)
        .map(|k| path(&sweep.join(format!("cn-random/icql-team/seed{k}"))))
        .collect();
    writers.push(Writer {
        name: "record",
        args: owned(&["record", "--out", &path(&reports.join("record.json.gz"))])
            .into_iter()
            .chain(runs.iter().cloned())
            .collect(),
        out: reports.clone(),
        compare: vec!["record.json.gz"],
        compare_lines: vec![],
    });
    writers.push(Writer {
        name: "table",
        args: owned(&[
            "table",
            "--layout",
            "rewards",
            "--marl-eval",
            "--out",
            &path(&reports.join("table")),
        ])
        .into_iter()
        .chain(runs.iter().cloned())
        .collect(),
        out: reports.clone(),
        compare: vec!["table.md", "table.csv", "table.marl-eval.json"],
        compare_lines: vec![],
    });
    std::fs::create_dir_all(&reports).unwrap();
    let mut rng = 0x9E37_79B9_7F4A_7C15u64;
    let mut total = 0;
    for w in &writers {
        // The uninterrupted job, then again from nothing, timed with the
        // machine's caches warm (the same bytes both times).
        let o = macca(&strs(&w.args));
        assert!(o.status.success(), "{}: {}", w.name, stderr(&o));
        let want = outcome(w);
        clear(w);
        let start = Instant::now();
        let o = macca(&strs(&w.args));
        let took = start.elapsed();
        assert!(
            o.status.success() && outcome(w) == want,
            "{} (again): {}",
            w.name,
            stderr(&o)
        );
        // Kills until `kills` of them came while the job ran.
        let (mut mid_job, mut k) = (0, 0);
        while mid_job < kills {
            assert!(k < 4 * kills + 4, "{}: {k} kills, only {mid_job} while it ran", w.name);
            k += 1;
            clear(w);
            rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let at = took.mul_f64((rng >> 33) as f64 / (1u64 << 31) as f64);
            let mut child = spawn(&w.args);
            let started = Instant::now();
            while started.elapsed() < at && child.try_wait().unwrap().is_none() {
                std::thread::sleep(Duration::from_millis(2));
            }
            let running = child.try_wait().unwrap().is_none();
            signal_group(&child, "KILL");
            child.wait().unwrap();
            total += 1;
            mid_job += usize::from(running);
            assert_whole(&w.out);
            // The same command finishes the job (a finished one finds it finished).
            let o = macca(&strs(&w.args));
            assert!(
                o.status.success(),
                "{} after a kill at {at:?} (kill {k}): {}",
                w.name,
                stderr(&o)
            );
            assert!(
                outcome(w) == want,
                "{} after a kill at {at:?} (kill {k}): not the uninterrupted job's outputs",
                w.name
            );
            let left = dot_entries(w.out.parent().unwrap());
            assert!(
                left.iter()
                    .all(|n| !n.contains(".tmp-") && !n.contains(".old-") && !n.ends_with(".lock")),
                "{}: left beside the output: {left:?}",
                w.name
            );
        }
        eprintln!(
            "kills: {}: {k} kills, {mid_job} while the job ran (it takes {:.2} s uninterrupted)",
            w.name,
            took.as_secs_f64()
        );
    }
    assert!(total >= kills * writers.len());
    std::fs::remove_dir_all(&d).unwrap();
}

/// A sweep's line that does not fit (a file-size limit, as a full disk) is
/// taken back: `results.jsonl` keeps whole lines, and the next sweep, with
/// room, records the run that finished.
#[test]
fn a_results_line_that_does_not_fit_is_taken_back_whole() {
    let (d, data) = tiny_cn_random("results-full");
    let out = d.join("sweep");
    std::fs::create_dir_all(&out).unwrap();
    let grid = d.join("grid.toml");
    std::fs::write(
        &grid,
        format!(
            "algos = [\"icql\"]\nrewards = [\"team\"]\ndatasets = [{:?}]\nseeds = [0]\nout = {:?}\n\
             set = {{ rounds = 10, eval_every = 10, batch = 64, eval_episodes = 2, hidden = 16 }}\n",
            data.display().to_string(),
            out.display().to_string()
        ),
    )
    .unwrap();
    // Whole lines of other runs up to 150 bytes below a 400-block limit.
    let limit = 400u64;
    let mut filler = String::new();
    let mut k = 0;
    while filler.len() < (limit * 512 - 150) as usize {
        let room = (limit * 512 - 150) as usize - filler.len();
        let head = format!("{{\"run\":\"elsewhere/{k}\",\"pad\":\"");
        let pad = room.saturating_sub(head.len() + 3).min(900);
        filler.push_str(&format!("{head}{}\"}}\n", "x".repeat(pad)));
        k += 1;
    }
    let results = out.join("results.jsonl");
    std::fs::write(&results, &filler).unwrap();
    let o = macca_limited(limit, &["sweep", grid.to_str().unwrap(), "--workers", "1"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("results.jsonl") && err.contains("File too large"), "{err}");
    assert_eq!(
        std::fs::read_to_string(&results).unwrap(),
        filler,
        "only whole lines remain"
    );
    let o = macca(&["sweep", grid.to_str().unwrap(), "--workers", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&results).unwrap();
    assert!(
        text.starts_with(&filler) && text[filler.len()..].lines().count() == 1,
        "{text}"
    );
    assert!(text[filler.len()..].contains("icql-team/seed0"), "{text}");
    std::fs::remove_dir_all(&d).unwrap();
}
