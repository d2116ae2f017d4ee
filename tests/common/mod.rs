//! What several integration tests share: the contract's keys, and where the built binaries are.
// Each test crate compiles this module and uses part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The directory of the built binaries (target/<profile>/): `cargo test --workspace` builds
/// murmur-world and murmur-agent there beside `murmur`.
pub fn bin_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_murmur"))
        .parent()
        .expect("murmur has a directory")
        .to_path_buf()
}

/// A workspace binary beside `murmur` (`murmur-world`, `murmur-agent`), or a failure that
/// says how to build it.
pub fn binary(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} is not built: run `cargo build -p {name}` (or `cargo test --workspace`)",
        p.display()
    );
    p
}

/// The `summary.json` / `results.json` keys of architecture §6 (contract).
pub const DESIGN_KEYS: &[&str] = &[
    "scenario",
    "agents",
    "policy",
    "comm",
    "mode",
    "seed",
    "ticks",
    "sr",
    "cr",
    "tr",
    "tg_total",
    "tg_agent",
    "path_ratio",
    "ncr",
    "requests",
    "latency_us",
    "cycle_ms",
    "deadline_misses",
    "bytes_per_tick",
    "faults",
];
