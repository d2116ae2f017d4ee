//! The agent processes the world spawned: start, liveness, SIGKILL, CPU time and reaping.
//!
//! A child's exit is detected with `waitid(WNOWAIT)`, which leaves it a zombie, so that its
//! CPU time can still be read from `/proc/<pid>/stat` before it is reaped.

use anyhow::{Context, Result};
use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// One spawned agent process.
#[derive(Debug)]
pub struct AgentChild {
    pub id: usize,
    child: Option<Child>,
    pid: i32,
    started: Instant,
    /// Set once the process has been reaped.
    pub exit: Option<ExitStatus>,
    /// utime + stime in seconds and the process's wall time, read just before reaping.
    pub cpu_s: Option<f64>,
    pub wall_s: Option<f64>,
    pub log: std::path::PathBuf,
}

impl AgentChild {
    /// Starts `bin args…` with stdout and stderr to `log`, in its own process group (a
    /// terminal's Ctrl-C reaches the world, which shuts the agents down in order), and with
    /// SIGTERM as its parent-death signal (so agents do not outlive a killed world).
    pub fn spawn(id: usize, bin: &Path, args: &[std::ffi::OsString], log: &Path) -> Result<Self> {
        let out = File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let err = out.try_clone().context("duplicating the log file handle")?;
        let parent = unsafe { libc::getpid() };
        let mut cmd = Command::new(bin);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .process_group(0);
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM, 0, 0, 0) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The world may have died between fork and prctl.
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("spawning agent {id}: {}", bin.display()))?;
        let pid = child.id() as i32;
        Ok(Self {
            id,
            child: Some(child),
            pid,
            started: Instant::now(),
            exit: None,
            cpu_s: None,
            wall_s: None,
            log: log.to_path_buf(),
        })
    }

    pub fn pid(&self) -> i32 {
        self.pid
    }

    /// Whether the process is still running (not yet exited). Never blocks; an exited child
    /// is measured and reaped here.
    pub fn poll(&mut self) -> bool {
        if self.child.is_none() {
            return false;
        }
        if has_exited(self.pid, false) {
            self.reap();
            false
        } else {
            true
        }
    }

    /// SIGKILLs the process, waits for it to die, measures and reaps it.
    pub fn kill(&mut self) {
        if self.child.is_none() {
            return;
        }
        unsafe {
            libc::kill(self.pid, libc::SIGKILL);
        }
        has_exited(self.pid, true);
        self.reap();
    }

    fn reap(&mut self) {
        if let Some(mut child) = self.child.take() {
            self.cpu_s = cpu_seconds(self.pid);
            self.wall_s = Some(self.started.elapsed().as_secs_f64());
            self.exit = child.wait().ok();
        }
    }

    /// A short description of how the process ended, for messages.
    pub fn describe_exit(&self) -> String {
        match self.exit {
            Some(s) => {
                use std::os::unix::process::ExitStatusExt;
                match (s.code(), s.signal()) {
                    (Some(c), _) => format!("exited with code {c}"),
                    (_, Some(sig)) => format!("was killed by signal {sig}"),
                    _ => format!("ended ({s})"),
                }
            }
            None => "is running".into(),
        }
    }
}

/// Whether `pid` (a child of ours) has exited, leaving it unreaped. `block` waits for it.
fn has_exited(pid: i32, block: bool) -> bool {
    let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
    let flags = libc::WEXITED | libc::WNOWAIT | if block { 0 } else { libc::WNOHANG };
    loop {
        let r = unsafe { libc::waitid(libc::P_PID, pid as libc::id_t, &mut info, flags) };
        if r == 0 {
            // With WNOHANG and nothing to report, si_pid stays 0.
            return unsafe { info.si_pid() } != 0;
        }
        let e = std::io::Error::last_os_error();
        if e.kind() == std::io::ErrorKind::Interrupted {
            continue;
        }
        // ECHILD: already reaped (by someone else) -- it is gone either way.
        return true;
    }
}

/// utime + stime of `pid` from `/proc/<pid>/stat`, seconds.
pub fn cpu_seconds(pid: i32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may contain spaces.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // rest starts at field 3 (state); utime and stime are fields 14 and 15.
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    let hz = if hz > 0 { hz as f64 } else { 100.0 };
    Some((utime + stime) / hz)
}

/// Waits up to `grace` for every child to exit by itself (polling every 20 ms), then
/// SIGKILLs the rest; every child is measured and reaped on return.
pub fn stop_all(children: &mut [AgentChild], grace: Duration) {
    let until = Instant::now() + grace;
    loop {
        let running = children.iter_mut().map(|c| c.poll()).filter(|&r| r).count();
        if running == 0 || Instant::now() >= until {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    for c in children.iter_mut() {
        if c.poll() {
            eprintln!(
                "murmur-world: agent {} (pid {}) did not exit within {:.1} s of shutdown; SIGKILL",
                c.id,
                c.pid,
                grace.as_secs_f64()
            );
            c.kill();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_is_seen_measured_and_reaped() {
        let dir = std::env::temp_dir().join(format!("murmur-children-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("a.log");
        let mut c = AgentChild::spawn(
            0,
            Path::new("/bin/sh"),
            &["-c".into(), "echo hi".into()],
            &log,
        )
        .unwrap();
        let t = Instant::now();
        while c.poll() {
            assert!(t.elapsed() < Duration::from_secs(5));
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(c.exit.map(|s| s.code()), Some(Some(0)));
        assert!(c.cpu_s.is_some());
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "hi\n");

        let mut c = AgentChild::spawn(1, Path::new("/bin/sleep"), &["30".into()], &log).unwrap();
        assert!(c.poll());
        c.kill();
        assert!(!c.poll());
        assert!(
            c.describe_exit().contains("signal 9"),
            "{}",
            c.describe_exit()
        );
        let _ = std::fs::remove_dir_all(dir);
    }
}
