//! Helpers shared by the black-box tests that drive the real `demsweep` binary.
#![allow(dead_code)] // each test crate uses its own subset

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub const BIN: &str = env!("CARGO_BIN_EXE_demsweep");

/// A ~470-grain bed, fast enough for a test (L + d_max = 12 mm of travel).
pub const SMALL: &str = "[bed]\nwidth = 0.026\nlength = 0.026\nheight = 0.022\nseed = 5\n\
                         [intruder]\nradius = 0.0045\nheight = 0.008\nvelocity = 0.05\n";

/// A bed cache shared by the tests (beds are keyed, so sharing is safe and saves a settle).
pub fn bed_cache() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("cli-bed-cache")
}

/// A fresh, empty folder `group/name-pid` under the target's temporary folder.
pub fn temp_dir(group: &str, name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(group)
        .join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs the binary with the shared bed cache and quiet logs.
pub fn demsweep(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env("DEMSWEEP_BED_CACHE", bed_cache())
        .env("RUST_LOG", "warn")
        .output()
        .unwrap()
}

/// Writes `text` to `dir/name` and returns the path.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}
