//! Clock, stop flags, signal handling and the peer process (the benchmark spawns itself).

use anyhow::{Context, Result, anyhow, bail};
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

/// CLOCK_MONOTONIC in ns. The same clock in every process on the machine, so a timestamp
/// written by one process can be compared with a reading in another (one-way latency).
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Set by the signal thread (parent) or the stdin watcher (peer): every wait loop checks it.
pub static STOP: AtomicBool = AtomicBool::new(false);

pub fn stopped() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// How long one request / one message may take before we call the peer dead.
pub const OP_TIMEOUT: Duration = Duration::from_secs(10);

/// Fails when the stop flag is set or `t0_ns + OP_TIMEOUT` has passed.
#[inline]
pub fn check_alive(t0_ns: u64, what: &str) -> Result<()> {
    if stopped() {
        bail!("interrupted while waiting for {what}");
    }
    if now_ns().saturating_sub(t0_ns) > OP_TIMEOUT.as_nanos() as u64 {
        bail!("timeout: no {what} within {OP_TIMEOUT:?}");
    }
    Ok(())
}

// ------------------------------------------------------------------ children registry + signals

static CHILDREN: Mutex<Vec<i32>> = Mutex::new(Vec::new());

fn kill_all_children() {
    let pids = CHILDREN.lock().map(|v| v.clone()).unwrap_or_default();
    for pid in pids {
        unsafe { libc::kill(pid, libc::SIGKILL) };
    }
}

fn term_signals() -> libc::sigset_t {
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for s in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT] {
            libc::sigaddset(&mut set, s);
        }
        set
    }
}

/// Parent only, first thing in main (before any thread exists): block SIGINT/TERM/HUP/QUIT in
/// every thread and handle them in one thread with `sigwait`: SIGKILL every peer, set STOP so
/// the main thread unwinds normally (drops iceoryx2 nodes, removes stale peer resources), and
/// exit hard after 5 s if it has not. A second signal exits at once.
pub fn install_parent_signal_thread() {
    let set = term_signals();
    unsafe { libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) };
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            let mut first = true;
            loop {
                let mut sig: libc::c_int = 0;
                if unsafe { libc::sigwait(&set, &mut sig) } != 0 {
                    continue;
                }
                kill_all_children();
                if !first {
                    unsafe { libc::_exit(130) };
                }
                first = false;
                eprintln!("\nsignal {sig}: peers killed, stopping (again to exit at once)");
                STOP.store(true, Ordering::SeqCst);
                std::thread::spawn(|| {
                    std::thread::sleep(Duration::from_secs(5));
                    kill_all_children();
                    unsafe { libc::_exit(130) };
                });
            }
        })
        .expect("signal thread");
}

/// Peer only: die with the parent (PR_SET_PDEATHSIG is also set before exec; this closes the
/// race where the parent died before that), and stop when stdin reaches EOF (the parent closes
/// it at the end of a block), exiting hard if the main loop does not return within 3 s.
pub fn peer_setup(parent_pid: i32) {
    if parent_pid > 0 && unsafe { libc::getppid() } != parent_pid {
        std::process::exit(3);
    }
    std::thread::spawn(|| {
        let mut sink = Vec::new();
        let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut sink);
        STOP.store(true, Ordering::SeqCst);
        std::thread::sleep(Duration::from_secs(3));
        std::process::exit(0);
    });
}

// ------------------------------------------------------------------ peer process

/// The peer: this same binary with `--role server ...`. Killed (SIGKILL) on drop unless it
/// already exited, so every exit path of the parent (`?`, panic, signal) leaves no orphan.
pub struct Peer {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
    pid: i32,
    done: bool,
}

impl Peer {
    pub fn spawn(args: &[String]) -> Result<Peer> {
        if stopped() {
            bail!("interrupted");
        }
        let exe = std::env::current_exe().context("current_exe")?;
        let mut cmd = Command::new(exe);
        cmd.args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            // own process group: a terminal Ctrl-C reaches only the parent, which then kills us
            .process_group(0);
        unsafe {
            cmd.pre_exec(|| {
                // die with the parent; undo the parent's blocked signal mask (inherited by exec)
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                let mut empty: libc::sigset_t = std::mem::zeroed();
                libc::sigemptyset(&mut empty);
                libc::sigprocmask(libc::SIG_SETMASK, &empty, std::ptr::null_mut());
                Ok(())
            });
        }
        let mut child = cmd.spawn().context("spawning peer")?;
        let pid = child.id() as i32;
        CHILDREN.lock().unwrap().push(pid);
        let stdin = child.stdin.take();
        let out = child
            .stdout
            .take()
            .ok_or_else(|| anyhow!("no peer stdout"))?;
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        Ok(Peer {
            child,
            stdin,
            lines: rx,
            pid,
            done: false,
        })
    }

    /// Waits for the peer's `READY [info]` line and returns `info`.
    pub fn ready(&mut self, timeout: Duration) -> Result<String> {
        let deadline = Instant::now() + timeout;
        loop {
            if stopped() {
                bail!("interrupted");
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                bail!("peer not READY within {timeout:?}");
            }
            match self
                .lines
                .recv_timeout(left.min(Duration::from_millis(200)))
            {
                Ok(l) if l.starts_with("READY") => return Ok(l[5..].trim().to_string()),
                Ok(l) => eprintln!("  [peer] {l}"),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    let st = self.child.wait().ok();
                    self.done = true;
                    bail!("peer exited before READY ({st:?})");
                }
            }
        }
    }

    /// Closes the peer's stdin (its stop signal), waits up to 5 s for it to exit, kills it
    /// otherwise. Fails if it had to be killed or exited with an error.
    pub fn finish(mut self) -> Result<()> {
        drop(self.stdin.take());
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            if let Some(st) = self.child.try_wait()? {
                self.done = true;
                self.unregister();
                if !st.success() {
                    bail!("peer exited with {st}");
                }
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!("peer did not exit within 5 s after stdin closed (killed)");
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn unregister(&self) {
        if let Ok(mut v) = CHILDREN.lock() {
            v.retain(|p| *p != self.pid);
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if !self.done {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        self.unregister();
    }
}

// ------------------------------------------------------------------ misc

pub fn sh(cmd: &str) -> String {
    match Command::new("sh").arg("-c").arg(cmd).output() {
        Ok(o) => String::from_utf8_lossy(&o.stdout).trim_end().to_string(),
        Err(e) => format!("({cmd}: {e})"),
    }
}

pub fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .trim()
        .to_string()
}

/// Pin the calling thread to one CPU (used only for the in-process floor threads).
pub fn pin_to_cpu(cpu: usize) {
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// Pins the calling thread to one CPU until dropped, then restores its previous affinity.
pub struct PinGuard(libc::cpu_set_t);

impl PinGuard {
    pub fn pin(cpu: usize) -> PinGuard {
        let mut old: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut old) };
        pin_to_cpu(cpu);
        PinGuard(old)
    }
}

impl Drop for PinGuard {
    fn drop(&mut self) {
        unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.0) };
    }
}
