//! What several integration tests share: the contract's keys, and where the built binaries are.
// Each test crate compiles this module and uses part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::Duration;

/// A fresh directory for one test, `murmur-test-PID-NAME` under the temp dir (tests run in
/// parallel, each with its own).
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("murmur-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Reads a child's pipe to its end on a thread, so that a chatty child never blocks on a
/// full pipe while the test waits for it; join for the bytes (empty if the read failed).
pub fn drain(mut pipe: impl std::io::Read + Send + 'static) -> JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut v = vec![];
        pipe.read_to_end(&mut v).ok();
        v
    })
}

/// Pauses each process in turn: SIGSTOP, `ms` milliseconds, SIGCONT, then `settle_ms` before
/// the next (what Ctrl-Z and `fg`, `docker pause` or a debugger do to a process).
pub fn pause(pids_and_ms: &[(u32, u64)], settle_ms: u64) {
    for &(pid, ms) in pids_and_ms {
        // SAFETY: plain kill(2) on a pid the test found among its run's processes.
        unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(ms));
        unsafe { libc::kill(pid as i32, libc::SIGCONT) };
        std::thread::sleep(Duration::from_millis(settle_ms));
    }
}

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
