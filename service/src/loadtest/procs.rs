//! The load test's child processes: spawning, CPU time, reaping with `wait4` (which
//! returns the child's exact resource usage), and killing whatever is left on drop.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

/// A child process, killed (SIGKILL) and reaped on drop if it is still running.
pub struct Kid {
    pub name: &'static str,
    pid: libc::pid_t,
    /// Exit status and CPU seconds (user + system), once reaped.
    exit: Option<(i32, f64)>,
    pub stdout_path: PathBuf,
    pub stderr_path: PathBuf,
}

impl Kid {
    /// Starts `program args`, stdout and stderr to `<dir>/<name>.{out,err}`.
    pub fn spawn(name: &'static str, program: &Path, args: &[String], dir: &Path) -> Result<Kid> {
        let stdout_path = dir.join(format!("{name}.out"));
        let stderr_path = dir.join(format!("{name}.err"));
        let file =
            |p: &Path| File::create(p).with_context(|| format!("cannot create {}", p.display()));
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file(&stdout_path)?)
            .stderr(file(&stderr_path)?)
            .spawn()
            .with_context(|| format!("cannot start the {name} ({})", program.display()))?;
        // The child is reaped with wait4 below, never through `std::process::Child`.
        let pid = child.id() as libc::pid_t;
        drop(child);
        Ok(Kid {
            name,
            pid,
            exit: None,
            stdout_path,
            stderr_path,
        })
    }

    pub fn pid(&self) -> libc::pid_t {
        self.pid
    }

    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout_path).unwrap_or_default()
    }

    /// The last `lines` lines of stderr, for error messages.
    pub fn stderr_tail(&self, lines: usize) -> String {
        let text = std::fs::read_to_string(&self.stderr_path).unwrap_or_default();
        let all: Vec<&str> = text.lines().collect();
        all[all.len().saturating_sub(lines)..].join("\n")
    }

    /// Reaps the child if it has exited; returns (exit code or 128+signal, CPU seconds).
    pub fn try_reap(&mut self) -> Option<(i32, f64)> {
        if self.exit.is_some() {
            return self.exit;
        }
        let mut status = 0;
        // SAFETY: rusage is plain data; wait4 writes it and `status` for our own child.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        let ret = unsafe { libc::wait4(self.pid, &mut status, libc::WNOHANG, &mut usage) };
        if ret == self.pid {
            let code = if libc::WIFEXITED(status) {
                libc::WEXITSTATUS(status)
            } else {
                128 + libc::WTERMSIG(status)
            };
            let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
            self.exit = Some((code, secs(usage.ru_utime) + secs(usage.ru_stime)));
        }
        self.exit
    }

    pub fn running(&mut self) -> bool {
        self.try_reap().is_none()
    }

    /// Waits up to `timeout` for the child to exit.
    pub fn wait(&mut self, timeout: Duration) -> Option<(i32, f64)> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(e) = self.try_reap() {
                return Some(e);
            }
            if Instant::now() >= until {
                return None;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    pub fn signal(&mut self, sig: i32) {
        if self.running() {
            // SAFETY: kill() on our own, not yet reaped child (so the pid is still ours).
            unsafe {
                libc::kill(self.pid, sig);
            }
        }
    }

    /// SIGTERM, then SIGKILL after `timeout`. Returns the exit, `None` if it had to be
    /// killed.
    pub fn stop(&mut self, timeout: Duration) -> Option<(i32, f64)> {
        self.signal(libc::SIGTERM);
        if let Some(e) = self.wait(timeout) {
            return Some(e);
        }
        self.signal(libc::SIGKILL);
        self.wait(Duration::from_secs(5));
        None
    }

    /// CPU seconds (user + system, all threads) used so far, from /proc/<pid>/stat.
    pub fn cpu_seconds(&self) -> Option<f64> {
        if self.exit.is_some() {
            return self.exit.map(|e| e.1);
        }
        proc_cpu_seconds(self.pid)
    }
}

impl Drop for Kid {
    fn drop(&mut self) {
        if self.running() {
            self.signal(libc::SIGKILL);
            self.wait(Duration::from_secs(5));
        }
    }
}

/// utime + stime of a process, seconds; `None` if it is gone.
pub fn proc_cpu_seconds(pid: libc::pid_t) -> Option<f64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    parse_stat_cpu_ticks(&text).map(|t| t as f64 / clock_ticks_per_second())
}

/// utime + stime (fields 14 and 15) of a /proc/<pid>/stat line, in clock ticks. The
/// command name (field 2) may contain spaces and parentheses, so fields are counted
/// after its last `)`.
fn parse_stat_cpu_ticks(stat: &str) -> Option<u64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace();
    // After the name: field 3 (state) is the first; utime is field 14.
    let utime: u64 = fields.nth(11)?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some(utime + stime)
}

fn clock_ticks_per_second() -> f64 {
    // SAFETY: sysconf has no memory effects.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as f64 } else { 100.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_line_with_spaces_in_the_name() {
        let line = "1234 (my (odd) name) S 1 1234 1234 0 -1 4194560 100 0 0 0 250 75 0 0 20 0 1 \
                    0 12345 1000000 100 18446744073709551615";
        assert_eq!(parse_stat_cpu_ticks(line), Some(325));
        assert_eq!(parse_stat_cpu_ticks("garbage"), None);
    }

    #[test]
    fn own_cpu_time_is_readable_and_grows() {
        let pid = std::process::id() as libc::pid_t;
        let a = proc_cpu_seconds(pid).expect("our own /proc/<pid>/stat");
        let t = Instant::now();
        let mut x = 0u64;
        // Spin until at least one clock tick of CPU time has been charged to us.
        while proc_cpu_seconds(pid).unwrap() <= a {
            for _ in 0..100_000 {
                x = x.wrapping_add(std::hint::black_box(1));
            }
            assert!(
                t.elapsed() < Duration::from_secs(20),
                "CPU time never advanced"
            );
        }
        std::hint::black_box(x);
    }
}
