//! Helpers shared by unit tests.

use std::path::PathBuf;

/// The parity fixtures of `../shared/fixtures` (or `MOTIONGLOT_FIXTURES`); `None`, with a
/// message, where they are absent so that a checkout without them still tests the rest. With
/// `MOTIONGLOT_REQUIRE_FIXTURES=1` (CI sets it) a missing folder fails the test instead.
pub fn fixtures_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("MOTIONGLOT_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures")
        });
    if dir.is_dir() {
        Some(dir)
    } else if std::env::var_os("MOTIONGLOT_REQUIRE_FIXTURES").is_some() {
        panic!(
            "parity fixtures not found at {} (MOTIONGLOT_REQUIRE_FIXTURES is set)",
            dir.display()
        )
    } else {
        eprintln!("skipping: parity fixtures not found at {}", dir.display());
        None
    }
}

/// A random bundle of the tiny preset, written to a temporary folder (kept alive by the first
/// value) and loaded back as the service loads one.
pub fn random_tiny_bundle(seed: u64) -> (tempfile::TempDir, crate::model::bundle::ModelBundle) {
    let dir = tempfile::tempdir().unwrap();
    let bundle = crate::model::presets::random_bundle(crate::model::presets::Preset::Tiny, seed)
        .unwrap()
        .write(dir.path())
        .unwrap();
    (dir, bundle)
}
