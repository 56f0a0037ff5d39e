//! What a user asks for is what runs. Every settable key of `macca train`,
//! `macca causal fit` and `macca behaviour train` (each option of the saved
//! configuration, nested ones included), of a sweep grid, and every option
//! of `macca collect`, either changes both the saved configuration and what
//! the job does, or is refused with a one-line error naming it; a key given
//! by `--set` and in the TOML file resolves alike; the keys a flag also sets
//! (`--algo`, `--reward`, `--seed`) come from either, never silently from one.
//!
//! "What the job does" is everything it leaves and reports, timings aside:
//! every file of its output directory but the configuration, and every
//! progress report (checkpoints included). The jobs run in this process
//! through the libraries the commands call (the commands only parse and
//! print), on budgets of a second or less.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use macca_data::Tier;
use macca_learn::records::read_config;
use macca_learn::run::{train_request, TrainProgress, TrainRequest};
use macca_learn::{Algo, EvalRow, Flags, RewardMode, TrainConfig};
use serde_json::Value;

/// libtorch's generator and thread count are global: one job at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("macca-settings-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

struct Silent;
impl macca_behaviour::Progress for Silent {
    fn transitions(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, _: &macca_behaviour::matd3::EvalPoint) {}
}

/// A small CN Expert dataset of the shipped behaviour policy.
fn cn_dataset(root: &Path) -> PathBuf {
    let dir = root.join("cn-expert");
    let ds = macca_behaviour::tiers::collect_dataset("cn", "expert", 400, 3, 0.1, 1, None, false, &mut Silent).unwrap();
    ds.save(&dir, true).unwrap();
    dir
}

/// 40 battles of 3m by the shipped expert.
fn smac_dataset(root: &Path) -> PathBuf {
    let dir = root.join("3m-expert");
    let ds = macca_behaviour::tiers::collect_smac(
        "smac:3m",
        "expert",
        40,
        1,
        1,
        None,
        None,
        &mut macca_behaviour::qmix::Silent,
    )
    .unwrap();
    ds.save(&dir, true).unwrap();
    dir
}

/// A checkpoint file (named tensors and a `checkpoint.meta` JSON entry) as
/// what the job did: every tensor's bytes, and the meta without its timings
/// and its copy of the configuration.
fn checkpoint_contents(bytes: &[u8]) -> Option<Vec<u8>> {
    let n = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?) as usize;
    let header: Value = serde_json::from_slice(bytes.get(8..8 + n)?).ok()?;
    let data = &bytes[8 + n..];
    let mut out = Vec::new();
    for (name, info) in header.as_object()? {
        if name == "__metadata__" {
            continue;
        }
        let (a, b) = (
            info["data_offsets"][0].as_u64()? as usize,
            info["data_offsets"][1].as_u64()? as usize,
        );
        let part = data.get(a..b)?;
        out.extend(name.as_bytes());
        if name == macca_nn::checkpoint::META {
            let mut v: Value = serde_json::from_slice(part).ok()?;
            strip_timings(&mut v);
            if let Value::Object(m) = &mut v {
                m.remove("config");
            }
            out.extend(v.to_string().into_bytes());
        } else {
            out.extend(part);
        }
    }
    Some(out)
}

fn strip_timings(v: &mut Value) {
    match v {
        Value::Object(m) => {
            m.retain(|k, _| !k.contains("seconds"));
            m.values_mut().for_each(strip_timings);
        }
        Value::Array(a) => a.iter_mut().for_each(strip_timings),
        _ => {}
    }
}

/// What a job did: its files but `config` (JSON and JSON lines without
/// timings), and its progress reports.
type Behaviour = BTreeMap<String, Vec<u8>>;

fn behaviour(out: &Path, config: &str, reports: &[String]) -> Behaviour {
    let mut m = BTreeMap::new();
    let mut stack = vec![out.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let rel = p.strip_prefix(out).unwrap().display().to_string();
            if rel == config {
                continue;
            }
            let bytes = std::fs::read(&p).unwrap();
            let kept = match String::from_utf8(bytes.clone()) {
                Ok(t) if rel.ends_with(".json") => {
                    let mut v: Value = serde_json::from_str(&t).unwrap();
                    strip_timings(&mut v);
                    // A record's copy of the configuration is not what the job did.
                    if let Value::Object(m) = &mut v {
                        m.remove("config");
                        m.remove("macca_version");
                    }
                    v.to_string().into_bytes()
                }
                Ok(t) if rel.ends_with(".jsonl") => {
                    let lines: Vec<String> = t
                        .lines()
                        .filter(|l| !l.trim().is_empty())
                        .map(|l| match serde_json::from_str::<Value>(l) {
                            Ok(mut v) => {
                                strip_timings(&mut v);
                                v.to_string()
                            }
                            Err(_) => l.to_string(),
                        })
                        .collect();
                    lines.join("\n").into_bytes()
                }
                _ if rel.ends_with(".safetensors") => checkpoint_contents(&bytes).unwrap_or(bytes),
                _ => bytes,
            };
            m.insert(rel, kept);
        }
    }
    m.insert("(progress)".into(), reports.join("\n").into_bytes());
    m
}

/// Every key of a configuration, dotted, with its value.
fn keys(v: &Value, prefix: &str, out: &mut Vec<(String, Value)>) {
    if let Value::Object(m) = v {
        for (k, x) in m {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            if x.is_object() {
                keys(x, &key, out);
            } else {
                out.push((key, x.clone()));
            }
        }
    }
}

fn at<'a>(v: &'a Value, key: &str) -> &'a Value {
    key.split('.').fold(v, |v, k| &v[k])
}

/// The same option as a TOML file says it.
fn toml_of(key: &str, value: &str) -> String {
    match key.rsplit_once('.') {
        Some((table, leaf)) => format!("[{table}]\n{leaf} = {value}\n"),
        None => format!("{key} = {value}\n"),
    }
}

/// Values to try instead of `v` for `key`, as `--set` writes them.
fn candidates(key: &str, v: &Value) -> Vec<String> {
    let named: &[&str] = match key.rsplit('.').next().unwrap() {
        "graph" => &["\"full\"", "\"fixed\""],
        "supervision" => &["\"individual\""],
        "mask_train" => &["\"soft\"", "\"gumbel\"", "\"straight-through\""],
        "reward_loss" => &["\"mse\"", "\"variance\"", "\"log\""],
        "preset" => &["\"paper\"", "\"robust\""],
        "schedule" => &["\"tcb\"", "\"tcpa\""],
        "inputs" => &["\"own-first\"", "\"shared\"", "\"joint\""],
        "prey_freeze_at" => &["1000", "null"],
        "cql_draws" => &["\"macca-code\"", "\"available\""],
        "optimizer" => &["\"rmsprop\"", "\"adam\""],
        _ => &[],
    };
    if !named.is_empty() {
        return named
            .iter()
            .map(|s| s.to_string())
            .filter(|s| serde_json::from_str::<Value>(s).unwrap() != *v)
            .collect();
    }
    match v {
        Value::Bool(b) => vec![(!b).to_string()],
        Value::Number(n) if n.is_u64() => {
            let x = n.as_u64().unwrap();
            let mut c = vec![x * 2 + 1, x / 2, x + 1, 1, 3];
            c.retain(|&y| y != x);
            c.dedup();
            c.iter().map(|y| y.to_string()).collect()
        }
        Value::Number(n) => {
            let x = n.as_f64().unwrap();
            let mut c = vec![x * 0.5, x * 2.0, 0.5, 0.9, 0.05, x + 1.0];
            c.retain(|&y| y != x);
            c.iter().map(|y| format!("{y:?}")).collect()
        }
        _ => vec![],
    }
}

/// One context a job's keys are walked in.
trait Context {
    fn name(&self) -> String;
    /// The small budget every job of this context takes.
    fn base(&self) -> Vec<String>;
    /// The configuration `file` and `sets` resolve to, as JSON, or the error.
    fn resolve(&self, file: Option<&Path>, sets: &[String]) -> Result<Value, String>;
    /// Why `key` would change nothing in this context (`None`: it is used).
    fn unused(&self, key: &str) -> Option<String>;
    /// Runs with the base options and `extra`: the saved configuration and
    /// what it did. `checked`: resolved as the command resolves them; else
    /// every option applied and none refused (to see what a refused one would do).
    fn run(&self, extra: &[String], checked: bool) -> Result<(Value, Behaviour), String>;
}

/// The files (and `(progress)`) in which two jobs differ.
fn differing(a: &Behaviour, b: &Behaviour) -> Vec<String> {
    let mut d: Vec<String> = a
        .keys()
        .chain(b.keys())
        .filter(|k| a.get(*k) != b.get(*k))
        .cloned()
        .collect();
    d.dedup();
    d
}

/// Walks every key of `all` (but `skip`) through every context: refused where
/// the context says it is unused, else saved and changing the job. Returns
/// the failures and the (key, context) pairs that ran.
fn walk(all: &[(String, Value)], skip: &[&str], contexts: &[&dyn Context], root: &Path) -> (Vec<String>, usize) {
    let bases: Vec<(Value, Behaviour)> = contexts
        .iter()
        .map(|c| c.run(&[], true).unwrap_or_else(|e| panic!("{}: {e}", c.name())))
        .collect();
    let mut failures = Vec::new();
    let mut exercised = 0;
    let file = root.join("options.toml");
    for (key, _) in all {
        if skip.contains(&key.as_str()) {
            continue;
        }
        let mut tested = false;
        for (ctx, (base_cfg, base_beh)) in contexts.iter().zip(&bases) {
            let name = ctx.name();
            let cands = candidates(key, at(base_cfg, key));
            if cands.is_empty() {
                failures.push(format!("{name} {key}: no value to try"));
                break;
            }
            let mut base = ctx.base();
            base.retain(|s| !s.starts_with(&format!("{key}=")));
            if let Some(why) = ctx.unused(key) {
                // Refused, naming the key, by --set and by the file alike.
                let mut sets = base.clone();
                sets.push(format!("{key}={}", cands[0]));
                match ctx.resolve(None, &sets) {
                    Err(e) if e.contains(&format!("{key}: ")) && e.contains(&why) && !e.contains('\n') => {}
                    other => failures.push(format!("{name} {key}: not refused as unused: {other:?}")),
                }
                std::fs::write(&file, toml_of(key, &cands[0])).unwrap();
                match ctx.resolve(Some(&file), &base) {
                    Err(e) if e.contains(&format!("{key}: ")) => {}
                    other => failures.push(format!("{name} {key}: not refused in a file: {other:?}")),
                }
                // And rightly: applied all the same, it changes nothing here.
                let set = format!("{key}={}", cands[0]);
                match ctx.run(std::slice::from_ref(&set), false) {
                    Ok((_, beh)) if beh == *base_beh => {}
                    Ok((_, beh)) => failures.push(format!(
                        "{name} {key}: refused, but {set} changes the job ({})",
                        differing(&beh, base_beh).join(", ")
                    )),
                    Err(e) => failures.push(format!("{name} {set}, applied unchecked: {e}")),
                }
                continue;
            }
            let mut changed = None;
            for c in &cands {
                let set = format!("{key}={c}");
                let mut sets = ctx.base();
                sets.push(set.clone());
                // An out-of-range value is refused naming the key; try the next.
                if let Err(e) = ctx.resolve(None, &sets) {
                    if !e.contains(key.rsplit('.').next().unwrap()) || e.contains('\n') {
                        failures.push(format!("{name} {set}: refused without naming it: {e}"));
                    }
                    continue;
                }
                let (cfg, beh) = match ctx.run(std::slice::from_ref(&set), true) {
                    Ok(r) => r,
                    Err(e) => {
                        failures.push(format!("{name} {set}: {e}"));
                        changed = Some(true);
                        break;
                    }
                };
                let want: Value = serde_json::from_str(c).unwrap();
                if at(&cfg, key) != &want {
                    failures.push(format!("{name} {set}: the saved configuration says {}", at(&cfg, key)));
                }
                // The same key in a file resolves to the same configuration.
                std::fs::write(&file, toml_of(key, c)).unwrap();
                if ctx.resolve(None, &sets) != ctx.resolve(Some(&file), &base) {
                    failures.push(format!("{name} {key}: --set and the file resolve differently"));
                }
                if beh != *base_beh {
                    changed = Some(true);
                    break;
                }
                changed = Some(false);
            }
            match changed {
                Some(true) => {
                    tested = true;
                    exercised += 1;
                }
                Some(false) => failures.push(format!("{name} {key}: saved, but no value ({cands:?}) changed the job")),
                // Every value conflicts with this context's own options (schedule
                // = "tcpa" beside the fit-only options of a TCB context): the
                // key must then have been exercised in another context.
                None => {}
            }
        }
        if !tested && !failures.iter().any(|f| f.contains(&format!(" {key}:"))) {
            failures.push(format!("{key}: exercised in none of the contexts"));
        }
    }
    eprintln!("{} keys, {exercised} (key, context) pairs run", all.len());
    (failures, exercised)
}

// ---------------------------------------------------------------- train

/// Every progress report of a run, in order.
#[derive(Default)]
struct Recorder(Vec<String>);
impl TrainProgress for Recorder {
    fn round(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, r: &EvalRow) {
        let mut v = serde_json::to_value(r).unwrap();
        strip_timings(&mut v);
        self.0.push(format!("eval {v}"));
    }
    fn note(&mut self, msg: &str) {
        self.0.push(format!("note {msg}"));
    }
}

struct Train<'a> {
    ds: &'a Path,
    card: &'a macca_data::Card,
    out: PathBuf,
    algo: Algo,
    reward: RewardMode,
    tcb: bool,
}

impl Context for Train<'_> {
    fn name(&self) -> String {
        format!(
            "train {} {}{} on {}",
            self.algo.name(),
            self.reward.name(),
            if self.tcb { " tcb" } else { "" },
            self.card.env
        )
    }
    fn base(&self) -> Vec<String> {
        if self.card.action_space.n_discrete().is_some() {
            // (3m's expert battles last about 26 steps: 8 of them about 200 transitions a round.)
            return [
                "episodes.transitions=1600",
                "batch=8",
                "episodes.eval_transitions=800",
                "eval_episodes=2",
                "hidden=16",
                "episodes.final_battles=2",
                // Target updates (and SQDDPG's soft ones) inside so short a run.
                "episodes.target_every=3",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
        }
        let mut v = vec!["rounds=4", "batch=32", "eval_every=2", "eval_episodes=2", "hidden=16"];
        if self.reward == RewardMode::Macca {
            // The masks train from the second round (the warm-up would otherwise
            // cover the whole of so short a run).
            v.extend(["causal.l1_warmup=1", "causal.l1_ramp=2"]);
        }
        if self.tcb {
            v.extend([
                "schedule=\"tcb\"",
                "causal.steps=12",
                "causal.batch_size=64",
                "causal.log_every=4",
                "causal.checkpoint_every=6",
                "causal.snapshots=2",
                "causal.snapshot_rows=64",
            ]);
        }
        v.iter().map(|s| s.to_string()).collect()
    }
    fn resolve(&self, file: Option<&Path>, sets: &[String]) -> Result<Value, String> {
        TrainConfig::resolve(Flags::all(self.algo, self.reward, 0), self.card, file, sets)
            .map(|c| serde_json::to_value(c).unwrap())
            .map_err(|e| e.to_string())
    }
    fn unused(&self, key: &str) -> Option<String> {
        let cfg = TrainConfig::resolve(Flags::all(self.algo, self.reward, 0), self.card, None, &self.base()).unwrap();
        cfg.unused(key, false)
    }
    fn run(&self, extra: &[String], checked: bool) -> Result<(Value, Behaviour), String> {
        let _ = std::fs::remove_dir_all(&self.out);
        let mut sets = self.base();
        sets.extend(extra.iter().cloned());
        if !checked {
            let (cfg, _) = TrainConfig::resolve_all(Flags::all(self.algo, self.reward, 0), self.card, None, &sets)
                .map_err(|e| e.to_string())?;
            cfg.validate().map_err(|e| e.to_string())?;
            let opts = macca_learn::RunOptions {
                out: Some(&self.out),
                dataset_label: self.ds.display().to_string(),
                fresh: true,
                stop_after: None,
                causal_init: None,
            };
            let mut rec = Recorder::default();
            if cfg.discrete {
                let ds = macca_data::Dataset::load(self.ds).unwrap();
                let data = macca_learn::discrete::EpisodeData::new(&ds)
                    .unwrap()
                    .subset(cfg.episodes.subset, cfg.seed);
                macca_learn::run::train_episodes(&data, &cfg, &opts, &mut rec).map_err(|e| e.to_string())?;
                return Ok((
                    serde_json::to_value(cfg).unwrap(),
                    behaviour(&self.out, "config.json", &rec.0),
                ));
            }
            let data = macca_learn::OfflineData::new(macca_causal::DatasetTensors::new(
                macca_data::Dataset::load(self.ds).unwrap(),
            ))
            .unwrap();
            let mut env = macca_behaviour::eval_env(self.card.env_id().unwrap(), cfg.eval_episodes, cfg.seed).unwrap();
            macca_learn::train(&data, &cfg, &mut env, &opts, &mut rec).map_err(|e| e.to_string())?;
            return Ok((
                serde_json::to_value(cfg).unwrap(),
                behaviour(&self.out, "config.json", &rec.0),
            ));
        }
        let req = TrainRequest {
            algo: Some(self.algo.name()),
            reward: Some(self.reward.name()),
            dataset: self.ds,
            seed: Some(0),
            out: &self.out,
            causal: None,
            config: None,
            sets: &sets,
            fresh: true,
            stop_after: None,
        };
        let mut rec = Recorder::default();
        train_request(&req, &mut rec).map_err(|e| e.to_string())?;
        let cfg = serde_json::to_value(read_config(&self.out).unwrap().config).unwrap();
        Ok((cfg, behaviour(&self.out, "config.json", &rec.0)))
    }
}

#[test]
fn every_train_key_changes_the_saved_config_and_the_run_or_is_refused() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    macca_nn::set_threads(1);
    let root = scratch("train");
    let ds = cn_dataset(&root);
    let card = macca_data::Dataset::load_card(&ds).unwrap();
    let smac = smac_dataset(&root);
    let smac_card = macca_data::Dataset::load_card(&smac).unwrap();
    let ctx = |algo, reward, tcb| Train {
        ds: &ds,
        card: &card,
        out: root.join("run"),
        algo,
        reward,
        tcb,
    };
    let on_smac = |algo, reward| Train {
        ds: &smac,
        card: &smac_card,
        out: root.join("run"),
        algo,
        reward,
        tcb: false,
    };
    let contexts = [
        ctx(Algo::Icql, RewardMode::Team, false),
        ctx(Algo::Omar, RewardMode::Team, false),
        ctx(Algo::Maicq, RewardMode::Individual, false),
        ctx(Algo::Omar, RewardMode::Macca, false),
        ctx(Algo::Omar, RewardMode::Macca, true),
        on_smac(Algo::Icql, RewardMode::Team),
        on_smac(Algo::Maicq, RewardMode::Individual),
        on_smac(Algo::ShaqCql, RewardMode::Team),
        on_smac(Algo::Sqddpg, RewardMode::Team),
    ];
    let mut all = Vec::new();
    let cfg = TrainConfig::for_task(Algo::Omar, RewardMode::Macca, card.env_id(), card.tier);
    keys(&serde_json::to_value(&cfg).unwrap(), "", &mut all);
    let refs: Vec<&dyn Context> = contexts.iter().map(|c| c as &dyn Context).collect();
    // The flags' keys have a test of their own (below); `discrete` is the
    // dataset card's, never an option (its refusal: macca-learn's discrete tests).
    let (failures, exercised) = walk(&all, &["algo", "reward", "seed", "discrete"], &refs, &root);
    assert!(
        failures.is_empty(),
        "{} keys fail:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(exercised >= 130, "only {exercised} (key, context) pairs exercised");
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn the_flags_keys_come_from_the_flag_or_the_options_never_both_differently() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let root = scratch("flags");
    let ds = cn_dataset(&root);
    let card = macca_data::Dataset::load_card(&ds).unwrap();
    let none = Flags::default();
    let sets = |s: &[&str]| s.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    // --set alone: what it says runs (and is saved).
    let c = TrainConfig::resolve(none, &card, None, &sets(&["algo=icql", "reward=individual", "seed=7"])).unwrap();
    assert_eq!(
        (c.algo, c.reward, c.seed, c.causal.seed),
        (Algo::Icql, RewardMode::Individual, 7, 7)
    );
    // The defaults follow the algorithm the options name (I-CQL's table), as the flag's would.
    let by_flag = TrainConfig::resolve(Flags::all(Algo::Icql, RewardMode::Individual, 7), &card, None, &[]).unwrap();
    assert_eq!(c, by_flag);
    // A file alone.
    let f = root.join("c.toml");
    std::fs::write(&f, "seed = 5\nalgo = \"maicq\"\n").unwrap();
    let c = TrainConfig::resolve(none, &card, Some(&f), &[]).unwrap();
    assert_eq!((c.algo, c.seed, c.reward), (Algo::Maicq, 5, RewardMode::Team));
    // Both, agreeing: fine; disagreeing: refused, naming both.
    let agree = Flags {
        seed: Some(5),
        algo: Some(Algo::Maicq),
        ..none
    };
    assert_eq!(TrainConfig::resolve(agree, &card, Some(&f), &[]).unwrap().seed, 5);
    let e = TrainConfig::resolve(Flags { seed: Some(0), ..agree }, &card, Some(&f), &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("seed = 5 disagrees with --seed 0"), "{e}");
    let e = TrainConfig::resolve(
        Flags::all(Algo::Omar, RewardMode::Team, 0),
        &card,
        None,
        &sets(&["algo=icql"]),
    )
    .unwrap_err()
    .to_string();
    assert_eq!(
        e,
        "--set algo=icql: algo = \"icql\" disagrees with --algo omar; give it once"
    );
    let e = TrainConfig::resolve(none, &card, None, &[]).unwrap_err().to_string();
    assert!(e.starts_with("--algo: required"), "{e}");
    // The causal model's seed is the run's unless set, and a set one is used.
    let macca = Flags::all(Algo::Omar, RewardMode::Macca, 3);
    assert_eq!(TrainConfig::resolve(macca, &card, None, &[]).unwrap().causal.seed, 3);
    assert_eq!(
        TrainConfig::resolve(macca, &card, None, &sets(&["causal.seed=9"]))
            .unwrap()
            .causal
            .seed,
        9
    );
    // And a run of --set seed=7 is seed 7's run: its actors are another seed's than seed 0's.
    macca_nn::set_threads(1);
    let one = |out: &str, seed: Option<u64>, extra: &[&str]| {
        let mut s = sets(&["rounds=3", "batch=32", "eval_episodes=2", "hidden=16"]);
        s.extend(sets(extra));
        let req = TrainRequest {
            algo: Some("icql"),
            reward: None,
            dataset: &ds,
            seed,
            out: &root.join(out),
            causal: None,
            config: None,
            sets: &s,
            fresh: true,
            stop_after: None,
        };
        train_request(&req, &mut Recorder::default()).unwrap();
        std::fs::read(root.join(out).join(macca_learn::records::ACTORS_FILE)).unwrap()
    };
    let by_set = one("a", None, &["seed=7"]);
    assert_eq!(by_set, one("b", Some(7), &[]), "--set seed=7 and --seed 7 are one run");
    assert_ne!(by_set, one("c", None, &[]), "seed 7 is not seed 0");
    assert_eq!(read_config(&root.join("a")).unwrap().config.seed, 7);
    std::fs::remove_dir_all(&root).unwrap();
}

// ---------------------------------------------------------------- causal fit

/// Every step report and checkpoint of a fit.
#[derive(Default)]
struct FitRecorder(Vec<String>);
impl macca_causal::FitProgress for FitRecorder {
    fn step(&mut self, m: &macca_causal::StepMetrics, total: usize) {
        let mut v = serde_json::to_value(m).unwrap();
        strip_timings(&mut v);
        self.0.push(format!("step {total} {v}"));
    }
    fn note(&mut self, msg: &str) {
        self.0.push(format!("note {msg}"));
    }
    fn stop_after_checkpoint(&mut self, step: usize) -> bool {
        self.0.push(format!("checkpoint {step}"));
        false
    }
}

struct Fit<'a> {
    data: &'a macca_causal::DatasetTensors,
    tier: Tier,
    out: PathBuf,
    extra: Vec<String>,
}

impl Context for Fit<'_> {
    fn name(&self) -> String {
        format!("causal fit {}", self.extra.join(" "))
    }
    fn base(&self) -> Vec<String> {
        let mut v: Vec<String> = [
            "steps=40",
            "batch_size=64",
            "hidden=16",
            "mask_hidden=16",
            "log_every=10",
            "checkpoint_every=20",
            "snapshots=2",
            "snapshot_rows=128",
            "l1_warmup=10",
            "l1_ramp=10",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(self.extra.iter().cloned());
        // Without the options this context's graph does not use.
        let cfg = macca_causal::CausalConfig::resolve_preset(self.tier, |d| macca_data::settings::resolve(d, None, &v))
            .unwrap();
        v.retain(|kv| cfg.unused(kv.split('=').next().unwrap()).is_none());
        v
    }
    fn resolve(&self, file: Option<&Path>, sets: &[String]) -> Result<Value, String> {
        macca_causal::CausalConfig::resolve_options(self.tier, file, sets)
            .map(|c| serde_json::to_value(c).unwrap())
            .map_err(|e| e.to_string())
    }
    fn unused(&self, key: &str) -> Option<String> {
        macca_causal::CausalConfig::resolve_options(self.tier, None, &self.base())
            .unwrap()
            .unused(key)
    }
    fn run(&self, extra: &[String], checked: bool) -> Result<(Value, Behaviour), String> {
        let _ = std::fs::remove_dir_all(&self.out);
        let mut sets = self.base();
        sets.extend(extra.iter().cloned());
        let cfg = if checked {
            macca_causal::CausalConfig::resolve_options(self.tier, None, &sets).map_err(|e| e.to_string())?
        } else {
            let c = macca_causal::CausalConfig::resolve_preset(self.tier, |d| {
                macca_data::settings::resolve(d, None, &sets)
            })
            .map_err(|e| e.to_string())?;
            c.validate().map_err(|e| e.to_string())?;
            c
        };
        let mut rec = FitRecorder::default();
        macca_causal::fit_run::fit_run_dir(self.data, &cfg, &self.out, false, &mut rec).map_err(|e| e.to_string())?;
        let text = std::fs::read_to_string(self.out.join("config.toml")).unwrap();
        let saved: macca_causal::CausalConfig = toml::from_str(&text).unwrap();
        Ok((
            serde_json::to_value(saved).unwrap(),
            behaviour(&self.out, "config.toml", &rec.0),
        ))
    }
}

#[test]
fn every_causal_fit_key_changes_the_saved_config_and_the_fit_or_is_refused() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    macca_nn::set_threads(1);
    let root = scratch("fit");
    let ds =
        macca_causal::families::family_dataset(macca_causal::families::Family::parse("linear").unwrap(), 1000, 1, 0.1)
            .unwrap();
    let tier = ds.card.tier;
    let data = macca_causal::DatasetTensors::new(ds);
    let ctx = |extra: &[&str]| Fit {
        data: &data,
        tier,
        out: root.join("fit"),
        extra: extra.iter().map(|s| s.to_string()).collect(),
    };
    let contexts = [
        ctx(&[]),
        ctx(&["mask_train=\"gumbel\""]),
        ctx(&["mask_train=\"soft\""]),
        ctx(&["mask_train=\"straight-through\""]),
        ctx(&["graph=\"fixed\""]),
        ctx(&["graph=\"full\""]),
        ctx(&["graph=\"true-parents\""]),
    ];
    let mut all = Vec::new();
    keys(
        &serde_json::to_value(contexts[0].resolve(None, &[]).unwrap()).unwrap(),
        "",
        &mut all,
    );
    let refs: Vec<&dyn Context> = contexts.iter().map(|c| c as &dyn Context).collect();
    let (failures, exercised) = walk(&all, &[], &refs, &root);
    assert!(
        failures.is_empty(),
        "{} keys fail:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(exercised >= 150, "only {exercised} (key, context) pairs exercised");
    // A fit's saved configuration, given back as --config, is the same fit
    // (its options at their defaults pass, used or not).
    for ctx in &contexts {
        let (cfg, _) = ctx.run(&[], true).unwrap();
        let saved = ctx.out.join("config.toml");
        let again = macca_causal::CausalConfig::resolve_options(tier, Some(&saved), &[]).unwrap();
        assert_eq!(serde_json::to_value(again).unwrap(), cfg, "{}", ctx.name());
    }
    std::fs::remove_dir_all(&root).unwrap();
}

// ---------------------------------------------------------------- behaviour train

/// Every evaluation and tier measurement of a behaviour training.
#[derive(Default)]
struct BehaviourRecorder(Vec<String>);
impl macca_behaviour::Progress for BehaviourRecorder {
    fn transitions(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, p: &macca_behaviour::matd3::EvalPoint) {
        let mut v = serde_json::to_value(p).unwrap();
        strip_timings(&mut v);
        self.0.push(format!("eval {v}"));
    }
}
impl macca_behaviour::qmix::QmixProgress for BehaviourRecorder {
    fn steps(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, p: &macca_behaviour::qmix::QmixPoint) {
        let mut v = serde_json::to_value(p).unwrap();
        strip_timings(&mut v);
        self.0.push(format!("eval {v}"));
    }
    fn measured(&mut self, steps: usize, g: &macca_behaviour::qmix::Greedy) {
        self.0
            .push(format!("measured {steps} {}", serde_json::to_value(g).unwrap()));
    }
}

/// The saved configuration of a behaviour record (`behaviour.json`).
fn record_config(out: &Path) -> Value {
    let text = std::fs::read_to_string(out.join("behaviour.json")).unwrap();
    serde_json::from_str::<Value>(&text).unwrap()["config"].clone()
}

/// `macca behaviour train --env ENV` (MATD3) with a small budget.
struct Matd3<'a> {
    env: &'a str,
    out: PathBuf,
}

impl Context for Matd3<'_> {
    fn name(&self) -> String {
        format!("behaviour train {}", self.env)
    }
    fn base(&self) -> Vec<String> {
        [
            "transitions=1000",
            "n_envs=4",
            "warmup=200",
            "buffer=1000",
            "batch=32",
            "eval_every=500",
            "eval_episodes=2",
            "hidden=16",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    }
    fn resolve(&self, file: Option<&Path>, sets: &[String]) -> Result<Value, String> {
        let env = macca_data::EnvId::parse(self.env).unwrap();
        macca_behaviour::resolve_matd3(env, None, file, sets)
            .map(|c| serde_json::to_value(c).unwrap())
            .map_err(|e| e.to_string())
    }
    fn unused(&self, key: &str) -> Option<String> {
        macca_behaviour::matd3_unused(macca_data::EnvId::parse(self.env).unwrap(), key)
    }
    fn run(&self, extra: &[String], checked: bool) -> Result<(Value, Behaviour), String> {
        let _ = std::fs::remove_dir_all(&self.out);
        let mut sets = self.base();
        sets.extend(extra.iter().cloned());
        let env = macca_data::EnvId::parse(self.env).unwrap();
        let cfg = if checked {
            macca_behaviour::resolve_matd3(env, None, None, &sets).map_err(|e| e.to_string())?
        } else {
            macca_data::settings::resolve(macca_behaviour::default_config(env, 0), None, &sets)
                .map_err(|e| e.to_string())?
        };
        let mut rec = BehaviourRecorder::default();
        let b = macca_behaviour::train_behaviour(env, &cfg, 1, &mut rec).map_err(|e| e.to_string())?;
        b.write(&self.out).map_err(|e| e.to_string())?;
        Ok((record_config(&self.out), behaviour(&self.out, "config.toml", &rec.0)))
    }
}

/// `macca behaviour train --env smac:MAP` (QMIX, then the tiers) with a small budget.
struct Qmix {
    out: PathBuf,
    extra: Vec<String>,
}

impl Context for Qmix {
    fn name(&self) -> String {
        format!("behaviour train smac:3m {}", self.extra.join(" "))
    }
    fn base(&self) -> Vec<String> {
        let mut v: Vec<String> = [
            "steps=300",
            "n_envs=2",
            "batch=4",
            "buffer=16",
            "eval_every=150",
            "eval_episodes=2",
            "checkpoint_every=150",
            "tier_episodes=3",
            "eps_anneal=200",
            "target_every=10",
            "hidden=16",
            "mixer_embed=8",
            "hypernet=16",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(self.extra.iter().cloned());
        v
    }
    fn resolve(&self, file: Option<&Path>, sets: &[String]) -> Result<Value, String> {
        macca_behaviour::resolve_qmix(macca_envs::smac::SmacMap::M3, None, file, sets)
            .map(|c| serde_json::to_value(c).unwrap())
            .map_err(|e| e.to_string())
    }
    fn unused(&self, key: &str) -> Option<String> {
        macca_behaviour::resolve_qmix(macca_envs::smac::SmacMap::M3, None, None, &self.base())
            .unwrap()
            .unused(key)
    }
    fn run(&self, extra: &[String], checked: bool) -> Result<(Value, Behaviour), String> {
        let _ = std::fs::remove_dir_all(&self.out);
        let mut sets = self.base();
        sets.extend(extra.iter().cloned());
        let map = macca_envs::smac::SmacMap::M3;
        let cfg = if checked {
            macca_behaviour::resolve_qmix(map, None, None, &sets).map_err(|e| e.to_string())?
        } else {
            let d = macca_behaviour::qmix::QmixConfig::for_map(map);
            macca_data::settings::resolve(d, None, &sets).map_err(|e| e.to_string())?
        };
        let mut rec = BehaviourRecorder::default();
        macca_behaviour::smac_tiers::train_smac(map, &cfg, 1, &self.out, &mut rec).map_err(|e| e.to_string())?;
        Ok((record_config(&self.out), behaviour(&self.out, "config.toml", &rec.0)))
    }
}

#[test]
fn every_behaviour_train_key_changes_the_saved_config_and_the_training_or_is_refused() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    macca_nn::set_threads(1);
    let root = scratch("behaviour");
    let (cn, pp) = (
        Matd3 {
            env: "cn",
            out: root.join("cn"),
        },
        Matd3 {
            env: "pp",
            out: root.join("pp"),
        },
    );
    let mut all = Vec::new();
    keys(&cn.resolve(None, &[]).unwrap(), "", &mut all);
    let (failures, matd3) = walk(&all, &[], &[&cn, &pp], &root);
    assert!(
        failures.is_empty(),
        "{} keys fail:\n{}",
        failures.len(),
        failures.join("\n")
    );
    let qmix = |extra: &[&str]| Qmix {
        out: root.join("qmix"),
        extra: extra.iter().map(|s| s.to_string()).collect(),
    };
    let (plain, screened) = (qmix(&[]), qmix(&["tier_screen=2", "tier_finalists=1"]));
    let mut all = Vec::new();
    keys(&plain.resolve(None, &[]).unwrap(), "", &mut all);
    let (failures, q) = walk(&all, &[], &[&plain, &screened], &root);
    assert!(
        failures.is_empty(),
        "{} keys fail:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(
        matd3 >= 35 && q >= 42,
        "only {matd3} MATD3 and {q} QMIX (key, context) pairs exercised"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

// ---------------------------------------------------------------- collect and sweep (the command)

fn macca(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_macca"))
        .args(args)
        .output()
        .expect("the macca binary runs")
}

/// Exit 2 and one line naming `what`, and nothing at `out`.
fn refused(o: &std::process::Output, what: &str, out: &Path) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{what}: {err}");
    assert!(err.contains(what) && err.trim().lines().count() == 1, "{what}: {err}");
    assert!(!out.exists(), "{}: written though refused", out.display());
}

/// A dataset directory's arrays and card (timings aside) as bytes.
fn dataset_bytes(dir: &Path) -> Behaviour {
    behaviour(dir, "", &[])
}

#[test]
fn every_collect_option_changes_the_dataset_or_is_refused() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let root = scratch("collect");
    let out = |name: &str| root.join(name);
    let collect = |name: &str, args: &[&str]| {
        let dir = out(name);
        let o = macca(&[&["collect", "--out", dir.to_str().unwrap()], args].concat());
        (o, dir)
    };
    let ok = |name: &str, args: &[&str]| {
        let (o, dir) = collect(name, args);
        assert!(o.status.success(), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
        dataset_bytes(&dir)
    };
    // The particle scenarios: seed, transitions, noise and threads.
    let cn = ["--env", "cn", "--tier", "expert", "--transitions", "200"];
    let base = ok("cn", &cn);
    assert_ne!(ok("cn-seed", &[&cn[..], &["--seed", "1"]].concat()), base, "--seed");
    assert_ne!(
        ok("cn-noise", &[&cn[..], &["--noise", "0.3"]].concat()),
        base,
        "--noise"
    );
    assert_ne!(
        ok("cn-more", &["--env", "cn", "--tier", "expert", "--transitions", "250"]),
        base,
        "--transitions"
    );
    assert_ne!(
        ok("cn-tier", &["--env", "cn", "--tier", "medium", "--transitions", "200"]),
        base,
        "--tier"
    );
    // Threads change how fast, never what (the numbers do not depend on them).
    assert_eq!(
        ok("cn-threads", &[&cn[..], &["--threads", "1"]].concat()),
        base,
        "--threads"
    );
    // --overwrite replaces; without it an existing dataset is refused.
    let (o, _) = collect("cn", &cn);
    assert_eq!(o.status.code(), Some(2));
    assert_ne!(
        ok("cn", &[&cn[..], &["--overwrite", "--seed", "2"]].concat()),
        base,
        "--overwrite"
    );
    // Refused where they would change nothing.
    for (args, what) in [
        (
            vec!["--env", "cn", "--tier", "medium-replay", "--transitions", "500"],
            "--transitions: not for medium-replay",
        ),
        (
            vec!["--env", "cn", "--tier", "medium-replay", "--noise", "0.2"],
            "--noise: not for medium-replay",
        ),
        (
            vec!["--env", "cn", "--tier", "medium-replay", "--seed", "4"],
            "--seed: not for medium-replay",
        ),
        (
            vec!["--env", "cn", "--tier", "expert", "--episodes", "4"],
            "--episodes: only for the SMAC maps",
        ),
        (
            vec!["--env", "cn", "--tier", "expert", "--accept-drift"],
            "--accept-drift: only for",
        ),
        (
            vec!["--env", "smac:3m", "--tier", "random", "--transitions", "500"],
            "--transitions: only for the particle",
        ),
        (
            vec!["--env", "smac:3m", "--tier", "random", "--noise", "0.2"],
            "--noise: only for the particle",
        ),
        (
            vec!["--env", "smac:3m", "--tier", "random", "--policies", "assets"],
            "--policies: not for smac:3m's random",
        ),
        (
            vec!["--env", "smac:3m", "--tier", "medium-replay", "--episodes", "10"],
            "--episodes: not for medium-replay",
        ),
        (
            vec!["--env", "smac:3m", "--tier", "medium-replay", "--seed", "1"],
            "--seed: not for medium-replay",
        ),
        (
            vec!["--env", "smac:3m", "--tier", "random", "--accept-drift"],
            "--accept-drift: only for",
        ),
        (vec!["--env", "cn", "--tier", "expert", "--threads", "0"], "--threads"),
        (
            vec!["--env", "cn", "--tier", "expert", "--threads", "100000"],
            "expected at most",
        ),
    ] {
        let (o, dir) = collect("refused", &args);
        refused(&o, what, &dir);
    }
    // The SMAC maps: seed and episodes.
    let smac = ["--env", "smac:3m", "--tier", "random", "--episodes", "6"];
    let base = ok("3m", &smac);
    assert_ne!(ok("3m-seed", &[&smac[..], &["--seed", "1"]].concat()), base, "--seed");
    assert_ne!(
        ok("3m-more", &["--env", "smac:3m", "--tier", "random", "--episodes", "7"]),
        base,
        "--episodes"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn every_grid_key_changes_the_runs_or_is_refused_before_anything_starts() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let root = scratch("grid");
    let ds = cn_dataset(&root);
    let ds2 = root.join("cn-medium");
    macca_behaviour::tiers::collect_dataset("cn", "medium", 200, 1, 0.1, 1, None, false, &mut Silent)
        .unwrap()
        .save(&ds2, true)
        .unwrap();
    let grid = root.join("grid.toml");
    let sweep_out = root.join("sweep");
    let base = format!(
        "algos = [\"omar\"]\nrewards = [\"team\", \"macca\"]\ndatasets = [\"{}\"]\nseeds = [0]\nout = \"{}\"\n",
        ds.display(),
        sweep_out.display()
    );
    let jobs = |text: &str| -> Result<Vec<String>, String> {
        std::fs::write(&grid, text).unwrap();
        let g = macca_sweep::Grid::load(&grid).map_err(|e| e.to_string())?;
        let jobs = g.jobs(&grid).map_err(|e| e.to_string())?;
        for j in &jobs {
            j.check().map_err(|e| e.to_string())?;
        }
        Ok(jobs
            .iter()
            .map(|j| {
                format!(
                    "{} {} {} {} {} {:?}",
                    j.out.display(),
                    j.algo.name(),
                    j.reward.name(),
                    j.seed,
                    j.threads,
                    j.sets
                )
            })
            .collect())
    };
    let b = jobs(&base).unwrap();
    assert_eq!(b.len(), 2);
    let with = |from: &str, to: &str| base.replace(from, to);
    for (key, text) in [
        ("algos", with("[\"omar\"]", "[\"omar\", \"icql\"]")),
        ("rewards", with("[\"team\", \"macca\"]", "[\"team\"]")),
        (
            "datasets",
            with(
                &format!("[\"{}\"]", ds.display()),
                &format!("[\"{}\", \"{}\"]", ds.display(), ds2.display()),
            ),
        ),
        ("seeds", with("seeds = [0]", "seeds = [0, 1]")),
        (
            "out",
            with(
                &sweep_out.display().to_string(),
                &root.join("elsewhere").display().to_string(),
            ),
        ),
        ("threads", format!("{base}threads = 2\n")),
        ("tag", format!("{base}tag = \"x\"\n")),
        ("set", format!("{base}[set]\nrounds = 7\n")),
        (
            "variants",
            format!("{base}[[variants]]\ntag = \"v\"\nset = {{ lr = 0.02 }}\n"),
        ),
    ] {
        assert_ne!(jobs(&text).unwrap(), b, "grid key {key} changed no run");
    }
    // A set option goes to the runs it applies to; one that applies to none,
    // an unknown one, a bad value, or an unknown grid key is refused.
    let j = jobs(&format!("{base}[set]\ncausal = {{ lambda1 = 0.02 }}\n")).unwrap();
    assert!(
        j[0].contains("team") && !j[0].contains("lambda1") && j[1].contains("causal.lambda1"),
        "{j:?}"
    );
    for (text, what) in [
        (
            format!("{base}[set]\nicq = {{ beta = 0.2 }}\n"),
            "set icq.beta: applies to none of the grid's runs (only for --algo maicq",
        ),
        (format!("{base}[set]\nlrr = 0.2\n"), "unknown key 'lrr'"),
        (
            format!("{base}[set]\nseed = 3\n"),
            "set seed: the grid's seeds give every run its seed",
        ),
        (format!("{base}[set]\nlr = \"fast\"\n"), "lr"),
        (format!("{base}worker = 3\n"), "unknown field `worker`"),
        (format!("{base}threads = 0\n"), "threads: expected at least 1"),
        (format!("{base}threads = 100000\n"), "threads: expected at most"),
    ] {
        let e = jobs(&text).unwrap_err();
        assert!(e.contains(what) && !e.contains('\n'), "{what}: {e}");
        // The command refuses it too: exit 2, one line, no sweep directory.
        std::fs::write(&grid, &text).unwrap();
        let o = macca(&["sweep", grid.to_str().unwrap(), "--workers", "2"]);
        refused(&o, what, &sweep_out);
        assert!(!String::from_utf8_lossy(&o.stdout).contains("results in"));
    }
    // A SMAC dataset with an option of the continuous learners' budget:
    // refused before any worker starts.
    let smac = root.join("3m");
    let o = macca(&[
        "collect",
        "--env",
        "smac:3m",
        "--tier",
        "random",
        "--episodes",
        "3",
        "--out",
        smac.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    std::fs::write(
        &grid,
        with(&format!("[\"{}\"]", ds.display()), &format!("[\"{}\"]", smac.display())) + "[set]\nrounds = 7\n",
    )
    .unwrap();
    let o = macca(&["sweep", grid.to_str().unwrap()]);
    refused(
        &o,
        "set rounds: applies to none of the grid's runs (the recurrent learners' budget and evaluations are \
         counted in transitions",
        &sweep_out,
    );
    std::fs::remove_dir_all(&root).unwrap();
}
