//! Report inputs, whatever their form: run directories, marl-eval JSON files
//! and compact curve records.

use std::path::PathBuf;

use crate::runs::{find_runs, Run};
use crate::ReportError;

/// Reads report inputs: directories (searched for finished runs), marl-eval
/// JSON files (`.json`) and compact records (`.json.gz`).
pub fn read_inputs(inputs: &[PathBuf]) -> Result<Vec<Run>, ReportError> {
    let (files, dirs): (Vec<&PathBuf>, Vec<&PathBuf>) = inputs.iter().partition(|p| p.is_file());
    let dirs: Vec<PathBuf> = dirs.into_iter().cloned().collect();
    let mut runs = if dirs.is_empty() { Vec::new() } else { find_runs(&dirs)? };
    for f in files {
        if f.to_string_lossy().ends_with(".gz") {
            runs.extend(crate::record::read(f)?);
        } else {
            runs.extend(crate::marl_eval::import(f)?);
        }
    }
    Ok(runs)
}
