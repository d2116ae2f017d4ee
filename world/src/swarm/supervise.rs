//! Signals: the stop flag of the world, and running a child that gets our SIGINT/SIGTERM
//! forwarded (what `murmur run` does with `murmur-world`).

use anyhow::{Context, Result};
use std::process::{Command, ExitStatus};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicUsize, Ordering};
use std::time::Duration;

/// The last stop signal received (0 = none), for the exit code.
static LAST_STOP: AtomicI32 = AtomicI32::new(0);

/// A flag that SIGINT and SIGTERM set (instead of killing the process).
pub fn stop_flag() -> Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&flag))
            .with_context(|| format!("installing the handler of signal {sig}"))?;
        // SAFETY: the handler only stores into an atomic (async-signal-safe).
        unsafe {
            signal_hook::low_level::register(sig, move || LAST_STOP.store(sig, Ordering::SeqCst))
        }
        .with_context(|| format!("installing the handler of signal {sig}"))?;
    }
    Ok(flag)
}

/// The exit code of a run a stop signal ended, as a shell reports a process that signal
/// killed: 130 after SIGINT, 143 after SIGTERM (130 when none was seen).
pub fn interrupted_exit_code() -> u8 {
    match LAST_STOP.load(Ordering::SeqCst) {
        0 => 130,
        s => u8::try_from(128 + s).unwrap_or(130),
    }
}

/// Spawns `cmd`, forwards every SIGINT/SIGTERM this process receives to it, and returns its
/// exit status once it has exited (polled every 50 ms). The child gets SIGTERM if this
/// process dies first.
pub fn run_forwarding_signals(cmd: &mut Command) -> Result<ExitStatus> {
    // The last signal received (0 = none) and how many have been forwarded.
    let last = Arc::new(AtomicUsize::new(0));
    let mut ids = vec![];
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let last = Arc::clone(&last);
        // SAFETY: the handler only stores into an atomic (async-signal-safe).
        let id = unsafe {
            signal_hook::low_level::register(sig, move || {
                last.store(sig as usize, Ordering::SeqCst)
            })
        }
        .with_context(|| format!("installing the handler of signal {sig}"))?;
        ids.push(id);
    }
    let parent = unsafe { libc::getpid() };
    // SAFETY: only async-signal-safe calls between fork and exec. The child gets SIGTERM
    // should this process die first (it then shuts down in order instead of running on).
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(cmd, move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    let result = (|| {
        let mut child = cmd.spawn().with_context(|| format!("spawning {cmd:?}"))?;
        loop {
            let sig = last.swap(0, Ordering::SeqCst);
            if sig != 0 {
                unsafe {
                    libc::kill(child.id() as i32, sig as i32);
                }
            }
            if let Some(status) = child.try_wait().context("waiting for the child")? {
                return Ok(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    })();
    for id in ids {
        signal_hook::low_level::unregister(id);
    }
    result
}
