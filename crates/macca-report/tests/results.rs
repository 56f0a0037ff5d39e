//! The committed tables of results/ regenerate byte for byte from the committed
//! record of every run's curve, and the record and marl-eval JSON read back
//! what was written.

use std::path::{Path, PathBuf};

use macca_data::Tier;
use macca_learn::{EvalRow, RunSummary};
use macca_report::runs::Run;
use macca_report::{build, record, Pick};

fn results() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../results")
}

fn committed(name: &str) -> String {
    let p = results().join(name);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn the_committed_tables_regenerate_from_the_committed_record() {
    let runs = record::read(&results().join("curves.json.gz")).unwrap();
    assert_eq!(runs.len(), 372, "Table 1's 360 runs and the 12 oracle runs");
    let tasks: Vec<String> = ["cn-expert", "cn-medium", "pp-expert", "world-expert"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    for (name, layout, pick, tasks) in [
        ("table1", "mpe", Pick::Final, None),
        ("table1-last20", "mpe", Pick::Last(20), None),
        ("rewards", "rewards", Pick::Final, Some(tasks.as_slice())),
        ("rewards-best", "rewards", Pick::Best, Some(tasks.as_slice())),
    ] {
        let t = build(&runs, layout, pick, tasks).unwrap();
        assert_eq!(t.markdown, committed(&format!("{name}.md")), "{name}.md");
        assert_eq!(t.csv, committed(&format!("{name}.csv")), "{name}.csv");
    }
    // CN-Expert's MACCA-OMAR cell rerun with the robust causal default (issue 18).
    let robust = record::read(&results().join("curves-robust.json.gz")).unwrap();
    assert_eq!(robust.len(), 5, "seeds 0-4");
    let cn = ["cn-expert".to_string()];
    for (name, pick) in [
        ("table1-cn-robust", Pick::Final),
        ("table1-cn-robust-last20", Pick::Last(20)),
    ] {
        let t = build(&robust, "mpe", pick, Some(&cn)).unwrap();
        assert_eq!(t.markdown, committed(&format!("{name}.md")), "{name}.md");
        assert_eq!(t.csv, committed(&format!("{name}.csv")), "{name}.csv");
    }
    // pp-credit and world-credit (issue 23), as far as the sweep has gone.
    let credit = record::read(&results().join("curves-credit.json.gz")).unwrap();
    assert!(credit.len() >= 36, "{} runs", credit.len());
    for (name, layout) in [("table1-credit", "mpe"), ("table1-credit-rewards", "rewards")] {
        let t = build(&credit, layout, Pick::Final, None).unwrap();
        assert_eq!(t.markdown, committed(&format!("{name}.md")), "{name}.md");
        assert_eq!(t.csv, committed(&format!("{name}.csv")), "{name}.csv");
    }
    // The first SMAC results (issue 43): win rates of the final tests.
    for (name, runs) in [("smac-first/table", 18), ("smac-first/table-own-first", 3 * 2)] {
        let record = name.replace("table", "record") + ".json.gz";
        let smac = record::read(&results().join(record)).unwrap();
        assert_eq!(smac.len(), runs, "{name}");
        assert!(smac
            .iter()
            .all(|r| r.summary.final_test.as_ref().is_some_and(|t| t.battles == 640)));
        let t = build(&smac, "rewards", Pick::Final, None).unwrap();
        assert_eq!(t.markdown, committed(&format!("{name}.md")), "{name}.md");
        assert_eq!(t.csv, committed(&format!("{name}.csv")), "{name}.csv");
    }
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("macca-report-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A run of `column` (`OMAR`, `MACCA-OMAR`, ...) on pp-random with `scores` as (return, score).
fn run(column: &str, seed: u64, scores: &[(f64, f64)], label: &str) -> Run {
    let curve: Vec<EvalRow> = scores
        .iter()
        .enumerate()
        .map(|(k, &(ret, score))| EvalRow::point(10 * k, ret, Some(score)))
        .collect();
    let col = macca_report::runs::parse_column(column).unwrap();
    let summary: RunSummary =
        macca_report::runs::summary_of_curve(&curve, col, ("pp", Tier::Random), seed, label).unwrap();
    Run {
        label: label.into(),
        summary,
        curve,
        config: None,
    }
}

fn four() -> Vec<Run> {
    vec![
        run("OMAR", 0, &[(-3.0, 0.0), (-1.0, 40.0), (-2.0, 20.0)], "a"),
        run("OMAR", 1, &[(-3.5, -5.0), (-1.5, 30.0), (-0.5, 55.5)], "b"),
        run("MACCA-OMAR", 0, &[(-3.0, 0.1), (0.25, 70.125), (-0.75, 51.0)], "c"),
        run("MACCA-OMAR-TCB", 1, &[(-2.0, 10.0), (-1.0, 33.0), (0.5, 80.0)], "d"),
    ]
}

#[test]
fn records_and_marl_eval_json_read_back_the_same_tables() {
    let dir = scratch("roundtrip");
    let runs = four();
    let rec = dir.join("curves.json.gz");
    assert_eq!(record::write(&rec, &runs).unwrap(), 4);
    // The same run from two sources is one run.
    let twice: Vec<Run> = runs.iter().chain(&runs).cloned().collect();
    assert_eq!(record::write(&dir.join("twice.json.gz"), &twice).unwrap(), 4);
    let back = record::read(&rec).unwrap();
    for layout in ["mpe", "rewards"] {
        for pick in [Pick::Final, Pick::Best, Pick::Last(2)] {
            let a = build(&runs, layout, pick, None).unwrap();
            let b = build(&back, layout, pick, None).unwrap();
            assert_eq!((&a.markdown, &a.csv, &a.marl_eval), (&b.markdown, &b.csv, &b.marl_eval));
            let file = dir.join("t.marl-eval.json");
            std::fs::write(&file, serde_json::to_string_pretty(&a.marl_eval).unwrap()).unwrap();
            let c = build(&macca_report::marl_eval::import(&file).unwrap(), layout, pick, None).unwrap();
            assert_eq!((&a.markdown, &a.csv, &a.marl_eval), (&c.markdown, &c.csv, &c.marl_eval));
        }
    }
    let t = build(&runs, "rewards", Pick::Final, None).unwrap();
    assert_eq!(t.columns, vec!["OMAR", "MACCA-OMAR", "MACCA-OMAR-TCB"]);
    assert!(
        t.csv.contains("Rand(PP),37.8 ± 17.8,51.0 ± 0.0,80.0 ± 0.0"),
        "{}",
        t.csv
    );
    // A task filter keeps only its rows; a task no run has is an error, not an empty table.
    let all = build(&runs, "mpe", Pick::Final, None).unwrap();
    let e = build(&runs, "mpe", Pick::Final, Some(&["pp-random".to_string()])).unwrap();
    assert_eq!(e.rows, all.rows);
    let err = build(&runs, "mpe", Pick::Final, Some(&["cn-expert".to_string()]))
        .unwrap_err()
        .to_string();
    assert_eq!(err, "--tasks: no run of task 'cn-expert' (the runs have: pp-random)");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn conflicts_duplicates_and_malformed_files_are_named() {
    let dir = scratch("bad");
    let mut runs = four();
    // Two different curves for one run.
    let mut other = runs[0].clone();
    other.curve[1].ret = -0.5;
    other.label = "z".into();
    runs.push(other.clone());
    let e = record::write(&dir.join("r.json.gz"), &runs).unwrap_err().to_string();
    assert!(
        e.contains("OMAR seed 0 of pp random: two different curves, in a and in z"),
        "{e}"
    );
    // A seed given twice to a table.
    let e = build(&runs, "mpe", Pick::Final, None).unwrap_err().to_string();
    assert!(e.contains("Rand(PP) OMAR seed 0: given twice, in a and in z"), "{e}");
    // Ablation layouts need run directories.
    let e = build(&four(), "lambda1", Pick::Final, None).unwrap_err().to_string();
    assert!(e.contains("needs run directories"), "{e}");
    let e = build(&four(), "table2", Pick::Final, None).unwrap_err().to_string();
    assert!(e.contains("unknown table layout 'table2'"), "{e}");
    // Malformed records and JSON: one line naming the file and the field.
    let f = dir.join("x.json.gz");
    std::fs::write(&f, b"not gzip").unwrap();
    let e = record::read(&f).unwrap_err().to_string();
    assert!(e.contains("x.json.gz: not a gzip'd curve record"), "{e}");
    let gz = |text: &str, p: &Path| {
        use std::io::Write;
        let mut g = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        g.write_all(text.as_bytes()).unwrap();
        std::fs::write(p, g.finish().unwrap()).unwrap();
    };
    gz(r#"{"format":"macca-curves","version":2,"runs":[]}"#, &f);
    let e = record::read(&f).unwrap_err().to_string();
    assert!(
        e.contains("field format: expected \"macca-curves\" version 1, got \"macca-curves\" version 2"),
        "{e}"
    );
    gz(
        r#"{"format":"macca-curves","version":1,"runs":[{"env":"cn","tier":"expert","algo":"omar","reward":"team","schedule":"tcpa","seed":0,"round":[0,10],"return":[1.0],"score":[null,null]}]}"#,
        &f,
    );
    let e = record::read(&f).unwrap_err().to_string();
    assert!(e.contains("runs[0].return: expected 2 values"), "{e}");
    let t = build(&four(), "rewards", Pick::Final, None).unwrap();
    let text = serde_json::to_string(&t.marl_eval).unwrap();
    let file = dir.join("rewards.marl-eval.json");
    for (bad, want) in [
        (
            text.replace("Rand(PP)", "Rand[PP]"),
            "Rand[PP]: expected a row name like Exp(CN)",
        ),
        (
            text.replace("\"OMAR\"", "\"QMIX\""),
            "Rand(PP).QMIX: expected a column like MACCA-OMAR",
        ),
        (text.replacen("seed_0", "seed_x", 1), "seed_x: expected a key seed_N"),
        (
            text.replacen("\"step_count\":0", "\"step_count\":-1", 1),
            "step_0.step_count: expected a round count",
        ),
        (text[..text.len() / 2].to_string(), "not marl-eval JSON"),
    ] {
        assert_ne!(bad, text, "{want}");
        std::fs::write(&file, bad).unwrap();
        let e = macca_report::marl_eval::import(&file).unwrap_err().to_string();
        assert!(e.contains(want) && e.contains("rewards.marl-eval.json"), "{e}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
