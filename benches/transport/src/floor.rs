//! Physical floor: one cache line bounced between two threads of one process (AtomicU64,
//! busy spin both ways). Threads pinned to CPU 0 and CPU 1 so they never share a core.

use crate::util::{now_ns, pin_to_cpu, stopped};
use anyhow::{Result, bail};
use std::sync::atomic::{AtomicU64, Ordering};

#[repr(align(128))]
struct Line(AtomicU64);

pub fn run_block(warm: usize, n: usize) -> Result<Vec<u64>> {
    let ping = Line(AtomicU64::new(0));
    let pong = Line(AtomicU64::new(0));
    let total = (warm + n) as u64;
    let cpus = std::thread::available_parallelism()
        .map(|v| v.get())
        .unwrap_or(1);
    std::thread::scope(|sc| {
        let echo = sc.spawn(|| {
            if cpus > 1 {
                pin_to_cpu(1);
            }
            let mut last = 0u64;
            let mut spins: u64 = 0;
            while last < total {
                let v = ping.0.load(Ordering::Acquire);
                if v != last {
                    last = v;
                    pong.0.store(v, Ordering::Release);
                } else {
                    core::hint::spin_loop();
                    spins += 1;
                    if spins.is_multiple_of(65536) && stopped() {
                        break;
                    }
                }
            }
        });
        let measure = sc.spawn(|| -> Result<Vec<u64>> {
            pin_to_cpu(0);
            let mut v = Vec::with_capacity(n);
            for seq in 1..=total {
                let t0 = now_ns();
                ping.0.store(seq, Ordering::Release);
                let mut spins: u64 = 0;
                while pong.0.load(Ordering::Acquire) != seq {
                    core::hint::spin_loop();
                    spins += 1;
                    if spins.is_multiple_of(65536) && (stopped() || now_ns() - t0 > 10_000_000_000)
                    {
                        ping.0.store(total, Ordering::Release);
                        bail!("floor: echo thread did not answer");
                    }
                }
                let t1 = now_ns();
                if seq as usize > warm {
                    v.push(t1 - t0);
                }
            }
            Ok(v)
        });
        let r = measure.join().unwrap();
        let _ = echo.join();
        r
    })
}
