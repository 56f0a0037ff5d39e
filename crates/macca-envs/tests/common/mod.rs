use std::path::PathBuf;

/// The reference trajectories committed in the repository. A missing file fails
/// the test that asks for it: conformance is never skipped.
pub fn reference_path() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/reference/mpe/omar_fork_trajectories.json");
    assert!(
        p.is_file(),
        "the reference trajectories {} are missing from the checkout",
        p.display()
    );
    p
}
