//! What an MCAP file holds, read with the `mcap` crate: each channel's topic, schema and
//! message count, and the metadata records. For checking an export without Foxglove:
//!
//! ```sh
//! cargo run --release --example mcap_info -- runs/c16/run.mcap
//! ```

use anyhow::{Context, Result};
use std::collections::BTreeMap;

fn main() -> Result<()> {
    let path = std::env::args()
        .nth(1)
        .context("usage: mcap_info FILE.mcap")?;
    let bytes = std::fs::read(&path).with_context(|| format!("reading {path}"))?;
    let summary = mcap::Summary::read(&bytes)
        .with_context(|| format!("{path}: not an MCAP file"))?
        .with_context(|| format!("{path}: no summary section"))?;
    let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes)? {
        *counts.entry(m?.channel.id).or_default() += 1;
    }
    let mut channels: Vec<_> = summary.channels.values().collect();
    channels.sort_by(|a, b| a.topic.cmp(&b.topic));
    // Per-agent topics folded into one line per kind (agent/I/pose ...), with their total.
    let mut kinds: BTreeMap<String, (String, usize, u64)> = BTreeMap::new();
    for c in &channels {
        let schema = c
            .schema
            .as_ref()
            .map_or("-".to_string(), |s| format!("{} ({})", s.name, s.encoding));
        let kind = match c.topic.split('/').collect::<Vec<_>>()[..] {
            ["", "agent", _, what] => format!("/agent/*/{what}"),
            _ => c.topic.clone(),
        };
        let e = kinds.entry(kind).or_insert((schema, 0, 0));
        e.1 += 1;
        e.2 += counts.get(&c.id).copied().unwrap_or(0);
    }
    println!(
        "{path}: {} bytes, {} channels, {} messages",
        bytes.len(),
        channels.len(),
        counts.values().sum::<u64>()
    );
    for (kind, (schema, n, msgs)) in &kinds {
        println!("  {kind:24} {n:4} channel(s) {msgs:8} messages  {schema}");
    }
    for idx in &summary.metadata_indexes {
        let md = mcap::read::metadata(&bytes, idx)?;
        println!(
            "  metadata {}: {} keys ({})",
            md.name,
            md.metadata.len(),
            md.metadata.keys().cloned().collect::<Vec<_>>().join(", ")
        );
    }
    Ok(())
}
