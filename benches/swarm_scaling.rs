//! Swarm scaling: the real multi-process swarm (one murmur-world, N murmur-agent processes,
//! iceoryx2, and with `--transports iceoryx2,zenoh` also Zenoh over loopback TCP, the world
//! its router) in realtime on the circle scenario, for N = 4 … 64 agents, orca-intent (and
//! with `--policies orca-intent,learned` the learned policy too) with selective and with
//! broadcast messaging. Per run: request round-trip percentiles, deadline
//! misses, CPU per agent process, bytes per tick (observations, requests, replies). Writes
//! swarm_scaling.csv, swarm_scaling.md and swarm_scaling.png.
//!
//!     cargo build --release --bins && \
//!     cargo bench --bench swarm_scaling -- [--agents 4,8,16,32,64] [--seed 1] [--out DIR] \
//!         [--transports iceoryx2,zenoh] [--policies orca-intent,learned]
//!
//! (`scripts/bench.sh` does both.) Each run takes up to 500 ticks × 100 ms of wall clock; the
//! two comm modes alternate for each N so that machine load falls on both alike.

use anyhow::{Context, Result, bail};
use murmur_world::Scores;
use murmur_world::swarm::stats::{AgentCpu, BytesPerTick, Latency, MeanMax, Requests, Summary};
use std::path::{Path, PathBuf};
use std::process::Command;

/// One finished run's figures, as summary.json reports them.
#[derive(Debug, Clone)]
struct Run {
    agents: usize,
    policy: String,
    comm: String,
    transport: String,
    ticks: u64,
    sr: f64,
    ncr: f64,
    /// p50, p90, p99, p99.9, max (µs); `None` when nobody asked anyone (the learned policy's
    /// own link choice may ask nobody).
    rtt: Option<[f64; 5]>,
    requests: u64,
    timed_out: u64,
    deadline_misses: u64,
    cpu_share_mean: f64,
    cpu_share_max: f64,
    bytes: [f64; 4], // observations, requests, replies, total per tick
    wall_s: f64,
}

/// A figure the report cannot do without: `null` in summary.json is an error here.
/// A comma-separated list flag's value (`usage` names the flag and example values), each name
/// accepted by `ok`, else an error naming the first refused one as `refused`.
fn names(
    value: Option<String>,
    usage: &str,
    ok: impl Fn(&str) -> bool,
    refused: &str,
) -> Result<Vec<String>> {
    let list: Vec<String> = value
        .context(usage.to_string())?
        .split(',')
        .map(|t| t.trim().to_string())
        .collect();
    if let Some(bad) = list.iter().find(|t| !ok(t)) {
        let (flag, examples) = usage.split_once(' ').unwrap_or((usage, ""));
        bail!(
            "{flag}: {bad:?}: {refused} ({})",
            examples.replace(',', ", ")
        );
    }
    Ok(list)
}

fn need<T>(v: Option<T>, key: &str) -> Result<T> {
    v.with_context(|| format!("summary.json: `{key}` is null"))
}

fn parse_run(agents: usize, policy: &str, comm: &str, transport: &str, s: &Summary) -> Result<Run> {
    let l = &s.latency_us;
    let cpu = need(s.cpu, "cpu")?.per_agent_share;
    let b = &s.bytes_per_tick;
    let rtt = if s.requests.sent == 0 {
        None
    } else {
        Some([
            need(l.p50, "latency_us.p50")? as f64,
            need(l.p90, "latency_us.p90")? as f64,
            need(l.p99, "latency_us.p99")? as f64,
            need(l.p999, "latency_us.p999")? as f64,
            need(l.max, "latency_us.max")? as f64,
        ])
    };
    Ok(Run {
        agents,
        policy: policy.to_string(),
        comm: comm.to_string(),
        transport: transport.to_string(),
        ticks: u64::from(s.ticks),
        sr: s.scores.sr,
        ncr: s.scores.ncr.unwrap_or(0.0),
        rtt,
        requests: s.requests.sent,
        timed_out: s.requests.timed_out,
        deadline_misses: s.deadline_misses,
        cpu_share_mean: need(cpu.mean, "cpu.per_agent_share.mean")?,
        cpu_share_max: need(cpu.max, "cpu.per_agent_share.max")?,
        bytes: [b.observations, b.requests, b.replies, b.total],
        wall_s: s.wall_s,
    })
}

fn world_bin() -> Result<PathBuf> {
    let dir = Path::new(env!("CARGO_BIN_EXE_murmur"))
        .parent()
        .context("murmur has a directory")?
        .to_path_buf();
    let p = dir.join("murmur-world");
    if !p.is_file() || !dir.join("murmur-agent").is_file() {
        bail!(
            "{} or murmur-agent is not built: run `cargo build --release --bins` first",
            p.display()
        );
    }
    Ok(p)
}

impl Run {
    /// The series the run belongs to in the figure.
    fn series(&self) -> String {
        let mut name = if self.policy == "orca-intent" {
            self.comm.clone()
        } else {
            format!("{} {}", self.policy, self.comm)
        };
        if self.transport != "iceoryx2" {
            name = format!("{name} {}", self.transport);
        }
        name
    }

    /// RTT figure `k` as text, `missing` when nobody asked ("-" in the table, empty in CSV).
    fn rtt_or(&self, k: usize, missing: &str) -> String {
        self.rtt
            .map_or(missing.to_string(), |r| format!("{}", r[k]))
    }
}

fn run_one(
    world: &Path,
    agents: usize,
    policy: &str,
    comm: &str,
    transport: &str,
    seed: u64,
    out: &Path,
) -> Result<Run> {
    let dir = out
        .join("runs")
        .join(format!("n{agents}-{policy}-{comm}-{transport}"));
    // Run ids have at most 48 characters: the comm mode and transport by their initials.
    let run_id = format!(
        "scaling-{}-{agents}-{policy}-{}-{}",
        std::process::id(),
        &comm[..1],
        &transport[..1]
    );
    let o = Command::new(world)
        .args(["--scenario", "circle", "--agents", &agents.to_string()])
        .args([
            "--policy",
            policy,
            "--comm",
            comm,
            "--mode",
            "realtime",
            "--transport",
            transport,
        ])
        .args(["--seed", &seed.to_string(), "--run-id", &run_id, "--out"])
        .arg(&dir)
        .output()
        .with_context(|| format!("spawning {}", world.display()))?;
    if !o.status.success() {
        bail!(
            "murmur-world with {agents} agents, {policy}, {comm}, {transport}: {}\n{}",
            o.status,
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let path = dir.join("summary.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let summary: Summary =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    parse_run(agents, policy, comm, transport, &summary)
}

fn main() -> Result<()> {
    let mut counts = vec![4usize, 8, 16, 32, 64];
    let mut seed = 1u64;
    let mut out = PathBuf::from("benches/results/scaling");
    let mut transports = vec!["iceoryx2".to_string()];
    let mut policies = vec!["orca-intent".to_string()];
    // `cargo bench` passes --bench; `cargo test --all-targets` runs bench targets without it,
    // and a whole realtime sweep (minutes) has no place in the test suite: check the report
    // path on canned figures instead.
    if !std::env::args().any(|a| a == "--bench") {
        return smoke();
    }
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--agents" => {
                counts = args
                    .next()
                    .context("--agents N,N,…")?
                    .split(',')
                    .map(|s| s.trim().parse().with_context(|| format!("--agents: {s:?}")))
                    .collect::<Result<_>>()?
            }
            "--seed" => seed = args.next().context("--seed S")?.parse()?,
            "--out" => out = args.next().context("--out DIR")?.into(),
            "--transports" => {
                transports = names(
                    args.next(),
                    "--transports iceoryx2,zenoh",
                    |t| t.parse::<murmur_protocol::Transport>().is_ok(),
                    "unknown transport",
                )?
            }
            "--policies" => {
                policies = names(
                    args.next(),
                    "--policies orca-intent,learned",
                    |p| {
                        p.parse::<murmur_protocol::PolicyKind>()
                            .is_ok_and(|k| k.communicates())
                    },
                    "not a policy that communicates",
                )?
            }
            "--bench" => {}
            other => {
                bail!(
                    "unknown argument {other:?} (expected --agents, --seed, --out, --transports, --policies)"
                )
            }
        }
    }
    if let Some(&n) = counts
        .iter()
        .find(|&&n| n == 0 || n > murmur_protocol::MAX_AGENTS)
    {
        bail!(
            "--agents: {n} is outside 1..={}",
            murmur_protocol::MAX_AGENTS
        );
    }
    let world = world_bin()?;
    std::fs::create_dir_all(&out)?;
    let mut runs = Vec::new();
    // Policies, transports and comm modes alternate for each N, so that machine load falls on
    // all alike.
    for &n in &counts {
        for policy in &policies {
            for comm in ["selective", "broadcast"] {
                for t in &transports {
                    eprintln!("swarm_scaling: {n} agents, {policy}, {comm}, {t} …");
                    let r = run_one(&world, n, policy, comm, t, seed, &out)?;
                    eprintln!(
                        "  {} ticks in {:.1} s, RTT p50 {} µs p99 {} µs, {} misses",
                        r.ticks,
                        r.wall_s,
                        r.rtt_or(0, "-"),
                        r.rtt_or(2, "-"),
                        r.deadline_misses
                    );
                    runs.push(r);
                }
            }
        }
    }
    let mut csv = String::from(
        "agents,policy,comm,transport,ticks,sr,ncr,rtt_p50_us,rtt_p90_us,rtt_p99_us,rtt_p999_us,rtt_max_us,requests,timed_out,deadline_misses,cpu_share_mean,cpu_share_max,bytes_obs,bytes_requests,bytes_replies,bytes_total,wall_s\n",
    );
    let mut md = String::from(
        "| agents | policy | comm | transport | ticks | NCR | RTT p50 / p90 / p99 / p99.9 µs | timed out | deadline misses | CPU per agent (mean / max, % of a core) | KB per tick (obs + req + rep = total) |\n|---:|---|---|---|---:|---:|---|---:|---:|---|---|\n",
    );
    for r in &runs {
        csv += &format!(
            "{},{},{},{},{},{:.3},{:.4},{},{},{},{},{},{},{},{},{:.5},{:.5},{:.1},{:.1},{:.1},{:.1},{:.2}\n",
            r.agents,
            r.policy,
            r.comm,
            r.transport,
            r.ticks,
            r.sr,
            r.ncr,
            r.rtt_or(0, ""),
            r.rtt_or(1, ""),
            r.rtt_or(2, ""),
            r.rtt_or(3, ""),
            r.rtt_or(4, ""),
            r.requests,
            r.timed_out,
            r.deadline_misses,
            r.cpu_share_mean,
            r.cpu_share_max,
            r.bytes[0],
            r.bytes[1],
            r.bytes[2],
            r.bytes[3],
            r.wall_s
        );
        md += &format!(
            "| {} | {} | {} | {} | {} | {:.3} | {} / {} / {} / {} | {} of {} | {} | {:.2} / {:.2} | {:.1} + {:.1} + {:.1} = {:.1} |\n",
            r.agents,
            r.policy,
            r.comm,
            r.transport,
            r.ticks,
            r.ncr,
            r.rtt_or(0, "-"),
            r.rtt_or(1, "-"),
            r.rtt_or(2, "-"),
            r.rtt_or(3, "-"),
            r.timed_out,
            r.requests,
            r.deadline_misses,
            100.0 * r.cpu_share_mean,
            100.0 * r.cpu_share_max,
            r.bytes[0] / 1e3,
            r.bytes[1] / 1e3,
            r.bytes[2] / 1e3,
            r.bytes[3] / 1e3
        );
    }
    std::fs::write(out.join("swarm_scaling.csv"), &csv)?;
    std::fs::write(out.join("swarm_scaling.md"), &md)?;
    println!("{md}");
    png(&runs, &out.join("swarm_scaling.png"))?;
    eprintln!("wrote {}/swarm_scaling.{{csv,md,png}}", out.display());
    Ok(())
}

/// The report path (summary parsing, PNG) on a canned summary: what `cargo test` runs.
fn smoke() -> Result<()> {
    let summary = Summary {
        ticks: 100,
        scores: Scores {
            sr: 1.0,
            ncr: Some(0.25),
            ..Scores::default()
        },
        wall_s: 10.0,
        latency_us: Latency {
            p50: Some(500),
            p90: Some(800),
            p99: Some(2000),
            p999: Some(5000),
            max: Some(9000),
        },
        requests: Requests {
            sent: 40,
            timed_out: 1,
            ..Requests::default()
        },
        cpu: Some(AgentCpu {
            per_agent_share: MeanMax {
                mean: Some(0.004),
                max: Some(0.005),
            },
            ..AgentCpu::default()
        }),
        bytes_per_tick: BytesPerTick {
            observations: 6912.0,
            requests: 10.0,
            replies: 200.0,
            total: 7122.0,
            broadcast: 0.0,
        },
        ..Summary::default()
    };
    let mut runs = Vec::new();
    for n in [4, 8] {
        for comm in ["selective", "broadcast"] {
            for t in ["iceoryx2", "zenoh"] {
                runs.push(parse_run(n, "orca-intent", comm, t, &summary)?);
            }
        }
    }
    // A run in which nobody asked anyone has no round trip, and is no error.
    let silent = Summary {
        latency_us: Latency::default(),
        requests: Requests::default(),
        ..summary.clone()
    };
    let r = parse_run(4, "learned", "selective", "iceoryx2", &silent)?;
    if r.rtt.is_some() || r.rtt_or(2, "-") != "-" || r.series() != "learned selective" {
        bail!("a run without requests must have no RTT: {r:?}");
    }
    runs.push(r);
    let no_latency = Summary {
        latency_us: Latency::default(),
        ..summary.clone()
    };
    if parse_run(4, "orca-intent", "selective", "iceoryx2", &no_latency).is_ok() {
        bail!("a summary without latency must be refused");
    }
    // What the world writes is what the report reads.
    let text = serde_json::to_string(&summary)?;
    parse_run(
        4,
        "orca-intent",
        "selective",
        "iceoryx2",
        &serde_json::from_str(&text)?,
    )?;
    let path = std::env::temp_dir().join(format!("murmur-scaling-{}.png", std::process::id()));
    png(&runs, &path)?;
    let size = std::fs::metadata(&path)?.len();
    let _ = std::fs::remove_file(&path);
    if size == 0 {
        bail!("empty PNG");
    }
    eprintln!("swarm_scaling: report path checked (run it with cargo bench)");
    Ok(())
}

/// Two panels against the agent count (log scales): request RTT p50 and p99 per comm mode,
/// and bytes per tick per comm mode.
fn png(runs: &[Run], path: &Path) -> Result<()> {
    use plotters::prelude::*;
    let text = murmur::plot::fonts_available();
    let root = BitMapBackend::new(path, (1200, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, 2));
    let nmax = runs.iter().map(|r| r.agents).max().unwrap_or(64) as f64 * 1.3;
    let nmin = runs.iter().map(|r| r.agents).min().unwrap_or(4) as f64 / 1.3;
    let palette = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    let mut modes: Vec<(String, RGBColor)> = Vec::new();
    for r in runs {
        if !modes.iter().any(|(m, _)| *m == r.series()) {
            modes.push((r.series(), palette[modes.len() % palette.len()]));
        }
    }
    type Panel = (&'static str, &'static str, fn(&Run) -> Vec<(String, f64)>);
    let specs: [Panel; 2] = [
        ("Request round trip", "µs", |r| {
            r.rtt
                .map_or(vec![], |v| vec![("p50".into(), v[0]), ("p99".into(), v[2])])
        }),
        ("Bytes per tick", "bytes", |r| {
            vec![
                ("total".into(), r.bytes[3]),
                ("req+rep".into(), r.bytes[1] + r.bytes[2]),
            ]
        }),
    ];
    for (area, (title, unit, values)) in panels.iter().zip(specs) {
        let all: Vec<f64> = runs
            .iter()
            .flat_map(|r| values(r).into_iter().map(|(_, v)| v))
            .filter(|v| *v > 0.0)
            .collect();
        let lo = all.iter().copied().fold(f64::INFINITY, f64::min).max(1.0) / 1.5;
        let hi = all.iter().copied().fold(1.0, f64::max) * 1.5;
        let mut b = ChartBuilder::on(area);
        b.margin(16);
        if text {
            b.caption(title, ("sans-serif", 20))
                .x_label_area_size(36)
                .y_label_area_size(64);
        }
        let mut chart = b.build_cartesian_2d((nmin..nmax).log_scale(), (lo..hi).log_scale())?;
        if text {
            chart
                .configure_mesh()
                .x_desc("agents")
                .y_desc(unit)
                .x_label_formatter(&|x| format!("{x:.0}"))
                .y_label_formatter(&|y| format!("{y:.0}"))
                .draw()?;
        }
        for (mode, colour) in &modes {
            let colour = *colour;
            // Runs without this panel's figures (no requests: no round trip) are left out.
            let pts: Vec<&Run> = runs
                .iter()
                .filter(|r| r.series() == *mode && !values(r).is_empty())
                .collect();
            let series = pts.first().map_or(0, |r| values(r).len());
            for k in 0..series {
                let line: Vec<(f64, f64)> = pts
                    .iter()
                    .map(|r| (r.agents as f64, values(r)[k].1.max(lo)))
                    .collect();
                let name = format!(
                    "{mode} {}",
                    pts.first()
                        .map_or(String::new(), |r| values(r)[k].0.clone())
                );
                let style = if k == 0 {
                    colour.stroke_width(2)
                } else {
                    colour.mix(0.5).stroke_width(2)
                };
                chart.draw_series(line.iter().map(|&p| Circle::new(p, 3, colour.filled())))?;
                let s = chart.draw_series(LineSeries::new(line, style))?;
                if text {
                    s.label(name)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
                }
            }
        }
        if text {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
