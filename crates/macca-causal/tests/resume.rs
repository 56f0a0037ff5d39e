//! A fit interrupted at a checkpoint and resumed gives the uninterrupted fit's
//! numbers. Its own test binary: libtorch's generator is global to the process,
//! and tests in one binary run in parallel threads.

use std::path::PathBuf;

use macca_causal::fit_run::{self, METRICS_FILE};
use macca_causal::*;

mod common;
use common::{tiny, tmp};

/// Stops a fit after the checkpoint of step `at`.
struct StopAt(usize);
impl FitProgress for StopAt {
    fn stop_after_checkpoint(&mut self, step: usize) -> bool {
        step == self.0
    }
}

#[test]
fn an_interrupted_fit_resumes_to_the_same_numbers() {
    set_threads(1);
    let ds = synth(SynthTask::Interaction, 1000, 3, SYNTH_NOISE).unwrap();
    let cfg = tiny(50);
    let whole = tmp("resume-whole");
    let split = tmp("resume-split");
    let a = fit(&ds, &cfg, Some(&whole), &mut NoProgress).unwrap();
    assert!(!resumable(&whole), "a finished fit is not resumable");
    let e = fit(&ds, &cfg, Some(&split), &mut StopAt(40)).err().unwrap();
    assert!(matches!(e, CausalError::Interrupted(_)), "{e}");
    assert!(resumable(&split));
    // Another configuration is refused.
    let other = CausalConfig {
        lambda1: 0.5,
        ..cfg.clone()
    };
    let e = resume_fit(&ds, &other, &split, &mut NoProgress).err().unwrap();
    assert!(matches!(e, CausalError::Mismatch(_)), "{e}");
    // So is another thread count, which would change the numbers.
    set_threads(2);
    let e = resume_fit(&ds, &cfg, &split, &mut NoProgress).err().unwrap();
    set_threads(1);
    assert!(
        matches!(e, CausalError::Mismatch(_)) && e.to_string().contains("resume with --threads 1"),
        "{e}"
    );
    // A checkpoint of the format before the one checkpoint format (its meta
    // under `fit.meta`) resumes the same.
    let file = split.join(fit_run::FIT_CHECKPOINT_FILE);
    let renamed: Vec<(String, tch::Tensor)> = tch::Tensor::read_safetensors(&file)
        .unwrap()
        .into_iter()
        .map(|(k, v)| {
            (
                if k == macca_nn::checkpoint::META {
                    "fit.meta".to_string()
                } else {
                    k
                },
                v,
            )
        })
        .collect();
    assert!(renamed.iter().any(|(k, _)| k == "fit.meta"));
    tch::Tensor::write_safetensors(&renamed, &file).unwrap();
    let b = resume_fit(&ds, &cfg, &split, &mut NoProgress).unwrap();
    assert_eq!(a.masks, b.masks, "masks.json differs after resuming");
    assert_eq!(a.last, b.last);
    let rows = |d: &PathBuf| -> Vec<serde_json::Value> {
        std::fs::read_to_string(d.join(METRICS_FILE))
            .unwrap()
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                v.as_object_mut().unwrap().remove("seconds");
                v
            })
            .collect()
    };
    assert_eq!(rows(&whole).len(), 5);
    assert_eq!(rows(&whole), rows(&split), "metrics.jsonl differs after resuming");
    assert!(!resumable(&split));
    // A kill after the checkpoint file's rename, before its copies to read are
    // written (a cut-off model file and fit state), with a dead writer's
    // temporary file: the fit resumes from the checkpoint file alone, to the same
    // numbers, and removes the leftover.
    let torn = tmp("resume-torn");
    assert!(fit(&ds, &cfg, Some(&torn), &mut StopAt(40)).is_err());
    assert!(torn.join(fit_run::FIT_CHECKPOINT_FILE).is_file());
    std::fs::write(torn.join("model.safetensors"), b"cut off").unwrap();
    std::fs::write(torn.join(fit_run::FIT_STATE_FILE), b"{").unwrap();
    let stale = torn.join(".fit-checkpoint.safetensors.tmp-9999999999");
    std::fs::write(&stale, b"cut off").unwrap();
    let t = resume_fit(&ds, &cfg, &torn, &mut NoProgress).unwrap();
    assert_eq!(a.masks, t.masks, "resumed from the checkpoint file");
    assert_eq!(rows(&whole), rows(&torn));
    assert!(!stale.exists() && !torn.join(fit_run::FIT_CHECKPOINT_FILE).exists());
    for d in [&whole, &split, &torn] {
        let _ = std::fs::remove_dir_all(d);
    }
}
