//! CSV, Markdown, PNG and machine.txt.

use crate::util::sh;
use crate::{Kind, Mode, Stats};
use anyhow::{Result, anyhow};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Duration;

pub struct Context {
    pub date: String,
    pub cmdline: String,
    pub load_before: String,
    pub load_after: String,
    pub wall: Duration,
    pub iox_before: (usize, usize),
    pub iox_after: (usize, usize),
    pub spin_us: u64,
    pub obs_gap_us: u64,
    pub blocks: usize,
    pub iterations: usize,
    pub warmup: usize,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

pub struct Row<'a> {
    pub s: &'a Stats,
    pub n: u64,
    pub p: [f64; 5], // p50 p90 p99 p99.9 max, us
    pub ratio: Option<f64>,
}

fn p50(s: &Stats) -> Option<f64> {
    (!s.hist.is_empty()).then(|| us(s.hist.value_at_quantile(0.5)))
}

/// Reference for the ratio column: iceoryx2 event/WaitSet for round trips (murmur's blocking
/// request path), iceoryx2 pub/sub of the same size for observation delivery.
fn reference<'a>(all: &'a [Stats], s: &Stats) -> Option<&'a Stats> {
    all.iter().find(|r| {
        if s.case.is_obs() {
            r.case.kind == Kind::ObsIox && r.case.payload == s.case.payload
        } else {
            r.case.kind == Kind::IoxRr(Mode::Wait)
        }
    })
}

pub fn rows(all: &[Stats]) -> Vec<Row<'_>> {
    all.iter()
        .filter(|s| !s.hist.is_empty())
        .map(|s| {
            let h = &s.hist;
            let p = [
                us(h.value_at_quantile(0.5)),
                us(h.value_at_quantile(0.9)),
                us(h.value_at_quantile(0.99)),
                us(h.value_at_quantile(0.999)),
                us(h.max()),
            ];
            let ratio = reference(all, s).and_then(p50).map(|r| p[0] / r);
            Row {
                s,
                n: h.len(),
                p,
                ratio,
            }
        })
        .collect()
}

pub fn csv(all: &[Stats]) -> String {
    let mut o = String::from(
        "transport,mode,payload_bytes,n,p50_us,p90_us,p99_us,p999_us,max_us,ratio_p50_to_iceoryx2\n",
    );
    for r in rows(all) {
        let c = &r.s.case;
        let _ = writeln!(
            o,
            "{},{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{}",
            c.transport,
            c.mode,
            c.payload,
            r.n,
            r.p[0],
            r.p[1],
            r.p[2],
            r.p[3],
            r.p[4],
            r.ratio.map(|x| format!("{x:.3}")).unwrap_or_default()
        );
    }
    o
}

fn f(x: f64) -> String {
    if x >= 1000.0 {
        format!("{x:.0}")
    } else if x >= 100.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.2}")
    }
}

fn table(o: &mut String, rows: &[&Row], ratio_title: &str) {
    let _ = writeln!(
        o,
        "| transport | mode | payload B | n | p50 µs | p90 µs | p99 µs | p99.9 µs | max µs | {ratio_title} | block p50 min–max µs |"
    );
    let _ = writeln!(o, "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|");
    for r in rows {
        let c = &r.s.case;
        let (lo, hi) =
            r.s.block_p50_ns
                .iter()
                .fold((u64::MAX, 0), |(a, b), &x| (a.min(x), b.max(x)));
        let _ = writeln!(
            o,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {}–{} |",
            c.transport,
            c.mode,
            c.payload,
            r.n,
            f(r.p[0]),
            f(r.p[1]),
            f(r.p[2]),
            f(r.p[3]),
            f(r.p[4]),
            r.ratio.map(|x| format!("{x:.2}×")).unwrap_or("–".into()),
            f(us(lo)),
            f(us(hi))
        );
    }
}

pub fn markdown(all: &[Stats], ctx: &Context) -> String {
    let rs = rows(all);
    let mut o = String::new();
    let _ = writeln!(o, "# murmur transport benchmark ({})\n", ctx.date);
    let _ = writeln!(
        o,
        "`{}` — {} blocks × ({} warm-up + {} timed) per case, round-robin, fresh peer process per block; \
         wall {:.0} s; load {} → {}.\n",
        ctx.cmdline,
        ctx.blocks,
        ctx.warmup,
        ctx.iterations,
        ctx.wall.as_secs_f64(),
        ctx.load_before,
        ctx.load_after
    );
    let rtt: Vec<&Row> = rs.iter().filter(|r| !r.s.case.is_obs()).collect();
    let obs: Vec<&Row> = rs.iter().filter(|r| r.s.case.is_obs()).collect();
    if !rtt.is_empty() {
        let _ = writeln!(
            o,
            "## Request → reply round trip (u64 → 32×f32 + u64, two processes)\n"
        );
        table(&mut o, &rtt, "p50 / iceoryx2 wait");
        let _ = writeln!(o);
    }
    if !obs.is_empty() {
        let _ = writeln!(
            o,
            "## One-way observation delivery (sender timestamp in payload → receiver has it; sender idles {} µs before each)\n",
            ctx.obs_gap_us
        );
        table(&mut o, &obs, "p50 / iceoryx2 same size");
        let _ = writeln!(o);
    }
    // goals
    let get = |pred: &dyn Fn(&Stats) -> bool| all.iter().find(|s| pred(s)).and_then(p50);
    let wait = get(&|s| s.case.kind == Kind::IoxRr(Mode::Wait));
    let spin = get(&|s| s.case.kind == Kind::IoxRr(Mode::Spin));
    let spin_pinned = get(&|s| s.case.kind == Kind::IoxRr(Mode::SpinPinned));
    let spin_name = format!("spin {}us+block", ctx.spin_us);
    let spin_pinned_name = format!("spin {}us+block (pinned)", ctx.spin_us);
    let uds = get(&|s| s.case.kind == Kind::Uds);
    let zget = get(&|s| s.case.kind == Kind::ZenohGet);
    let zpub = get(&|s| s.case.kind == Kind::ZenohPub);
    let _ = writeln!(o, "## Goals\n");
    let yn = |b: bool| if b { "**met**" } else { "**not met**" };
    for (name, v) in [
        ("event/WaitSet", wait),
        (spin_name.as_str(), spin),
        (spin_pinned_name.as_str(), spin_pinned),
    ] {
        if let (Some(v), Some(u)) = (v, uds) {
            let _ = writeln!(
                o,
                "- iceoryx2 {name} p50 {} µs vs blocking Unix socket {} µs (≤): {}",
                f(v),
                f(u),
                yn(v <= u)
            );
        }
        for (zn, z) in [("get", zget), ("pub/sub", zpub)] {
            if let (Some(v), Some(z)) = (v, z) {
                let _ = writeln!(
                    o,
                    "- iceoryx2 {name} vs Zenoh {zn} p50 {} µs: {:.1}× lower (≥ 20×): {}",
                    f(z),
                    z / v,
                    yn(z / v >= 20.0)
                );
            }
        }
    }
    for (name, k) in [("iceoryx2", Kind::ObsIox), ("Unix socket", Kind::ObsUds)] {
        let mut v: Vec<(usize, f64)> = all
            .iter()
            .filter(|s| s.case.kind == k)
            .filter_map(|s| p50(s).map(|p| (s.case.payload, p)))
            .collect();
        v.sort_by_key(|x| x.0);
        if v.len() >= 2 {
            let (a, b) = (v[0], v[v.len() - 1]);
            let _ = writeln!(
                o,
                "- {name} observation delivery p50 {} B → {} B: {} → {} µs ({:.2}×)",
                a.0,
                b.0,
                f(a.1),
                f(b.1),
                b.1 / a.1
            );
        }
    }
    let _ = writeln!(o, "{}", SETUP);
    let errs: Vec<String> = all
        .iter()
        .flat_map(|s| {
            s.errors
                .iter()
                .map(move |e| format!("- {} {}: {e}", s.case.id, s.case.payload))
        })
        .collect();
    if !errs.is_empty() {
        let _ = writeln!(o, "\n## Failures\n\n{}", errs.join("\n"));
    }
    let _ = writeln!(
        o,
        "\niceoryx2 files (/tmp/iceoryx2, /dev/shm/iox2_*) before → after: {:?} → {:?}",
        ctx.iox_before, ctx.iox_after
    );
    o
}

pub fn iox_file_count() -> (usize, usize) {
    fn walk(p: &Path) -> usize {
        std::fs::read_dir(p)
            .map(|rd| {
                rd.flatten()
                    .map(|e| {
                        if e.path().is_dir() {
                            walk(&e.path())
                        } else {
                            1
                        }
                    })
                    .sum()
            })
            .unwrap_or(0)
    }
    let shm = std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with("iox2_"))
                .count()
        })
        .unwrap_or(0);
    (walk(Path::new("/tmp/iceoryx2")), shm)
}

pub fn machine(ctx: &Context) -> String {
    let lscpu = sh(
        "lscpu | grep -E '^(Architecture|Model name|CPU\\(s\\)|Thread\\(s\\) per core|Core\\(s\\) per socket|Socket\\(s\\)|CPU max MHz|CPU MHz|BogoMIPS|L1d cache|L2 cache|L3 cache|Hypervisor vendor|Virtualization type|NUMA node\\(s\\))'",
    );
    format!(
        "date: {}\ncommand: {}\nnproc: {}\nuname -a: {}\nrustc -V: {}\nload average before: {}\nload average after: {}\nwall: {:.1} s\nclocksource: {}\n\nlscpu:\n{}\n",
        ctx.date,
        ctx.cmdline,
        sh("nproc"),
        sh("uname -a"),
        sh("rustc -V 2>/dev/null || echo unknown"),
        ctx.load_before,
        ctx.load_after,
        ctx.wall.as_secs_f64(),
        sh("cat /sys/devices/system/clocksource/clocksource0/current_clocksource 2>/dev/null"),
        lscpu
    )
}

// ------------------------------------------------------------------ PNG

pub fn png(all: &[Stats], path: &Path) -> Result<()> {
    use plotters::prelude::*;
    let font = std::fs::read("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf")
        .map_err(|e| anyhow!("font /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf: {e}"))?;
    let font: &'static [u8] = Box::leak(font.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, font)
        .map_err(|_| anyhow!("bad font"))?;

    let rs = rows(all);
    type Bars = Vec<(String, f64, f64)>; // label, p50, p99
    let groups: Vec<(String, Bars)> = [
        (
            "Request → reply round trip, two processes (p50 bar, p99 dot)",
            false,
        ),
        ("One-way observation delivery (p50 bar, p99 dot)", true),
    ]
    .into_iter()
    .map(|(t, obs)| {
        let v = rs
            .iter()
            .filter(|r| r.s.case.is_obs() == obs)
            .rev() // plotted bottom-up: first case on top
            .map(|r| (r.s.case.label.clone(), r.p[0], r.p[2]))
            .collect::<Vec<_>>();
        (t.to_string(), v)
    })
    .filter(|(_, v)| !v.is_empty())
    .collect();
    if groups.is_empty() {
        return Err(anyhow!("nothing to plot"));
    }
    let row_h = 34u32;
    let heights: Vec<u32> = groups
        .iter()
        .map(|(_, v)| 110 + row_h * v.len() as u32)
        .collect();
    let (w, h) = (1400u32, heights.iter().sum::<u32>());
    let root = BitMapBackend::new(path, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e:?}"))?;
    let mut rest = root.clone();
    for (gi, (title, v)) in groups.iter().enumerate() {
        let (area, r) = rest.split_vertically(heights[gi]);
        rest = r;
        let lo = v.iter().map(|x| x.1).fold(f64::MAX, f64::min).max(0.01);
        let hi = v.iter().map(|x| x.2).fold(0.0, f64::max).max(lo * 2.0);
        let xmin = 10f64.powf((lo / 2.0).log10().floor());
        let xmax = 10f64.powf((hi * 30.0).log10().ceil());
        let n = v.len();
        let mut ch = ChartBuilder::on(&area)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(290)
            .build_cartesian_2d((xmin..xmax).log_scale(), (0..n).into_segmented())
            .map_err(|e| anyhow!("{e:?}"))?;
        ch.configure_mesh()
            .x_desc("latency, µs (log scale)")
            .x_label_formatter(&|x| {
                if *x >= 1000.0 {
                    format!("{}k", x / 1000.0)
                } else {
                    format!("{x}")
                }
            })
            .y_labels(n)
            .y_label_formatter(&|y| match y {
                SegmentValue::CenterOf(i) => v.get(*i).map(|x| x.0.clone()).unwrap_or_default(),
                _ => String::new(),
            })
            .label_style(("sans-serif", 16))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(|e| anyhow!("{e:?}"))?;
        let blue = RGBColor(60, 110, 200);
        ch.draw_series(v.iter().enumerate().map(|(i, x)| {
            let mut r = Rectangle::new(
                [
                    (xmin, SegmentValue::Exact(i)),
                    (x.1, SegmentValue::Exact(i + 1)),
                ],
                blue.mix(0.75).filled(),
            );
            r.set_margin(7, 7, 0, 0);
            r
        }))
        .map_err(|e| anyhow!("{e:?}"))?
        .label("p50")
        .legend(move |(x, y)| {
            Rectangle::new([(x, y - 6), (x + 16, y + 6)], blue.mix(0.75).filled())
        });
        ch.draw_series(v.iter().enumerate().map(|(i, x)| {
            PathElement::new(
                vec![
                    (x.1, SegmentValue::CenterOf(i)),
                    (x.2, SegmentValue::CenterOf(i)),
                ],
                RED.stroke_width(2),
            )
        }))
        .map_err(|e| anyhow!("{e:?}"))?;
        ch.draw_series(
            v.iter()
                .enumerate()
                .map(|(i, x)| Circle::new((x.2, SegmentValue::CenterOf(i)), 5, RED.filled())),
        )
        .map_err(|e| anyhow!("{e:?}"))?
        .label("p99")
        .legend(|(x, y)| Circle::new((x + 8, y), 5, RED.filled()));
        ch.draw_series(v.iter().enumerate().map(|(i, x)| {
            Text::new(
                format!("p50 {}  p99 {} µs", f(x.1), f(x.2)),
                (x.2 * 1.25, SegmentValue::CenterOf(i)),
                ("sans-serif", 14).into_font().color(&BLACK).pos(
                    plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Left,
                        plotters::style::text_anchor::VPos::Center,
                    ),
                ),
            )
        }))
        .map_err(|e| anyhow!("{e:?}"))?;
        ch.configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(|e| anyhow!("{e:?}"))?;
    }
    root.present().map_err(|e| anyhow!("{e:?}"))?;
    Ok(())
}

const SETUP: &str = "
## Setup

All rows except the floor are two processes (this binary spawns itself as the peer, a fresh
peer per block); the client/receiver side takes the timestamps. Request = u64, reply = 136 B
(u64 + 32×f32); round trip = send request → reply in hand.

- **iceoryx2 0.10** request-response (`max_active_requests_per_client 2`, response buffer 1),
  ipc service, explicit default `Config`, `SignalHandlingMode::Disabled`.
  *busy-poll*: both sides spin on `receive()`. *event/WaitSet*: client `notify()`s an event
  service named like the RR service after `send`, server `notify()`s the client's `…/rr_done`
  listener after replying; both block in a `WaitSet` (epoll). *event/Listener wait*: same, but
  blocking in `Listener::timed_wait` (SO_RCVTIMEO) instead of a WaitSet. *spin N us+block*:
  both sides always notify, spin on `receive()` up to N µs, then drain the listener, look again,
  block in the WaitSet; *pinned*: same with client on CPU 0 and server on CPU 1.
- **Unix socket**: `SOCK_STREAM`, blocking `write_all` / `read_exact`.
- **TCP**: 127.0.0.1, `TCP_NODELAY` both sides, blocking.
- **Zenoh 1.10** (features: `transport_tcp` only), peer mode, server listens on
  tcp/127.0.0.1:PORT, client connects and listens nowhere, multicast and gossip scouting off.
  *get*: pre-declared `Querier` (consolidation None, target All, express) → queryable whose
  callback replies (express). *pub/sub ping-pong*: z_ping/z_pong pattern, both publishers
  `CongestionControl::Block` + express, pong re-published from the subscriber callback, ping side
  blocking on its subscriber's FIFO channel.
- **floor**: two threads of one process pinned to CPU 0/1 bounce an `AtomicU64` cache line.
- **Observation delivery**: lock-step, one message in flight. Sender waits for the receiver's
  go/ack, sleeps the gap, writes the whole payload (iceoryx2: into the loaned shm sample in
  place; socket: into its buffer), stamps `CLOCK_MONOTONIC` + seq into the first 16 bytes, sends
  (iceoryx2: `send()` + `notify()`; socket: `write_all`). Receiver: iceoryx2 blocks in a WaitSet
  on the event, `receive()`s, timestamps (payload not copied); socket `read_exact`s the whole
  payload, then timestamps. Latency = receiver clock − stamped clock.
- Percentiles from an HDR histogram (3 significant digits) over all blocks. The ratio column
  divides by iceoryx2 event/WaitSet (round trips) or iceoryx2 pub/sub of the same size.
";
