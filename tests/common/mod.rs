//! What several integration tests check against.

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
