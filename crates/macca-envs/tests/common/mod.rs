use std::path::PathBuf;

/// The shared reference trajectories, or None (with a message) when `../shared` is absent.
pub fn reference_path() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/reference/mpe/omar_fork_trajectories.json");
    if p.exists() {
        Some(p)
    } else {
        eprintln!(
            "SKIPPED: reference file {} not found (../shared is absent)",
            p.display()
        );
        None
    }
}
