//! The daemon under test: a `cocoa serve` child process on `127.0.0.1`, port 0, with a database
//! chosen by the caller (a file, or a PostgreSQL URL). Its bound address is read from its JSON log line "cocoa
//! listening"; it is stopped with SIGTERM (its graceful shutdown) by [`Daemon::stop`], and
//! killed when dropped without it (an error, an interrupted run).

use std::collections::VecDeque;
use std::ffi::OsStr;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail, ensure};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};
use tokio::sync::oneshot;

use super::client::Client;

/// Longest wait for a started daemon to listen, and for a stopped one to exit.
const PATIENCE: Duration = Duration::from_secs(60);
/// Log lines of the daemon kept for error reports.
const KEPT_LINES: usize = 20;

/// The `cocoa` binary beside this one (`target/<profile>/cocoa`).
pub(crate) fn default_binary() -> anyhow::Result<PathBuf> {
    let me = std::env::current_exe().context("cannot find this program's path")?;
    let dir = me
        .parent()
        .context("this program's path has no directory")?;
    Ok(dir.join(format!("cocoa{}", std::env::consts::EXE_SUFFIX)))
}

/// A running daemon.
pub(super) struct Daemon {
    pub(super) addr: SocketAddr,
    /// How long it took from the spawn until it answered `GET /healthz`.
    pub(super) ready_seconds: f64,
    child: Child,
    pid: u32,
    log: Arc<Mutex<VecDeque<String>>>,
}

impl Daemon {
    /// Starts `binary serve` on `db` (a file created on first start, or a PostgreSQL URL) and
    /// waits until it answers.
    pub(super) async fn start(binary: &Path, db: impl AsRef<OsStr>) -> anyhow::Result<Daemon> {
        Self::start_logging(binary, db, "info").await
    }

    /// [`Daemon::start`] with the daemon's log filter (`COCOA_LOG`); it must keep the
    /// `cocoa::cli::serve` line that says where the daemon listens.
    pub(super) async fn start_logging(
        binary: &Path,
        db: impl AsRef<OsStr>,
        log_filter: &str,
    ) -> anyhow::Result<Daemon> {
        ensure!(
            binary.is_file(),
            "no daemon binary at {} (build it with `cargo build --release --bin cocoa`, or give --daemon)",
            binary.display()
        );
        let started = Instant::now();
        let mut command = Command::new(binary);
        command
            .arg("serve")
            .arg("--addr")
            .arg("127.0.0.1:0")
            .arg("--db")
            .arg(db.as_ref())
            .arg("--log-format")
            .arg("json")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .kill_on_drop(true);
        // The daemon's settings are its defaults, whatever this shell has set.
        for (name, _) in std::env::vars_os() {
            if name.to_string_lossy().starts_with("COCOA_") {
                command.env_remove(name);
            }
        }
        command.env("COCOA_LOG", log_filter);
        let mut child = command
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        let pid = child.id().context("the daemon exited at once")?;
        let stderr = child.stderr.take().context("the daemon's stderr")?;
        let log = Arc::new(Mutex::new(VecDeque::with_capacity(KEPT_LINES)));
        let (found, listening) = oneshot::channel();
        tokio::spawn(read_log(stderr, log.clone(), found));
        let addr = tokio::select! {
            addr = tokio::time::timeout(PATIENCE, listening) => match addr {
                Ok(Ok(addr)) => addr,
                Ok(Err(_)) => bail!("the daemon closed its log before listening{}", tail(&log)),
                Err(_) => bail!("the daemon did not listen within {} s{}", PATIENCE.as_secs(), tail(&log)),
            },
            status = child.wait() => {
                bail!("the daemon exited before listening ({}){}", describe(status), tail(&log))
            }
        };
        ensure!(
            addr.ip().is_loopback(),
            "the daemon listens on {addr}, not on the loopback"
        );
        let mut daemon = Daemon {
            addr,
            ready_seconds: 0.0,
            child,
            pid,
            log,
        };
        let health = Client::new(addr).get("/healthz").await?;
        ensure!(health.ok(), "GET /healthz: status {}", health.status);
        daemon.ready_seconds = started.elapsed().as_secs_f64();
        Ok(daemon)
    }

    pub(super) fn pid(&self) -> u32 {
        self.pid
    }

    /// Stops the daemon with SIGTERM and waits until it has exited; an exit other than a
    /// success is an error (with its last log lines).
    pub(super) async fn stop(mut self) -> anyhow::Result<()> {
        let pid = rustix::process::Pid::from_raw(i32::try_from(self.pid)?)
            .context("the daemon has no process id")?;
        rustix::process::kill_process(pid, rustix::process::Signal::TERM)
            .context("cannot signal the daemon")?;
        let status = tokio::time::timeout(PATIENCE, self.child.wait())
            .await
            .with_context(|| format!("the daemon did not stop within {} s", PATIENCE.as_secs()))?
            .context("waiting for the daemon")?;
        ensure!(
            status.success(),
            "the daemon stopped with {status}{}",
            tail(&self.log)
        );
        Ok(())
    }
}

/// Reads the daemon's log: sends its address once it listens, keeps the last lines.
async fn read_log(
    stderr: tokio::process::ChildStderr,
    log: Arc<Mutex<VecDeque<String>>>,
    found: oneshot::Sender<SocketAddr>,
) {
    let mut found = Some(found);
    let mut lines = BufReader::new(stderr).lines();
    while let Ok(Some(line)) = lines.next_line().await {
        if let Some(addr) = listening(&line)
            && let Some(found) = found.take()
        {
            let _ = found.send(addr);
        }
        let mut log = log.lock().expect("log lock");
        if log.len() == KEPT_LINES {
            log.pop_front();
        }
        log.push_back(line);
    }
}

/// The address of a JSON log line "cocoa listening".
fn listening(line: &str) -> Option<SocketAddr> {
    let entry: serde_json::Value = serde_json::from_str(line).ok()?;
    let fields = &entry["fields"];
    if fields["message"] != "cocoa listening" {
        return None;
    }
    fields["addr"].as_str()?.parse().ok()
}

fn tail(log: &Mutex<VecDeque<String>>) -> String {
    let log = log.lock().expect("log lock");
    if log.is_empty() {
        return String::new();
    }
    let lines: Vec<&str> = log.iter().map(String::as_str).collect();
    format!("; its last log lines:\n{}", lines.join("\n"))
}

fn describe(status: std::io::Result<std::process::ExitStatus>) -> String {
    match status {
        Ok(status) => status.to_string(),
        Err(e) => format!("cannot tell how: {e}"),
    }
}

/// What `/proc/<pid>/io` counts for a process: bytes it caused to be written to storage
/// (`write_bytes`, in blocks of the files written).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Io {
    pub(super) write_bytes: u64,
}

impl Io {
    pub(super) fn of(pid: u32) -> anyhow::Result<Io> {
        let path = format!("/proc/{pid}/io");
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {path}"))?;
        let field = |name: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(name)?.strip_prefix(':'))
                .and_then(|v| v.trim().parse::<u64>().ok())
                .with_context(|| format!("{path} has no {name}"))
        };
        Ok(Io {
            write_bytes: field("write_bytes")?,
        })
    }

    /// What was written since `before`.
    pub(super) fn since(self, before: Io) -> Io {
        Io {
            write_bytes: self.write_bytes.saturating_sub(before.write_bytes),
        }
    }
}

/// CPU seconds (user + system, all threads) of process `pid`, from `/proc/<pid>/stat` (in
/// clock ticks of 1/100 s, the USER_HZ Linux reports them in).
pub(super) fn cpu_seconds(pid: u32) -> anyhow::Result<f64> {
    let path = format!("/proc/{pid}/stat");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {path}"))?;
    // The command name (field 2) is in parentheses and may hold spaces: count after it.
    let rest = text
        .rsplit_once(')')
        .with_context(|| format!("{path}: no command name"))?
        .1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
    let tick = |i: usize| -> anyhow::Result<f64> {
        Ok(fields
            .get(i)
            .with_context(|| format!("{path}: too few fields"))?
            .parse::<u64>()
            .with_context(|| format!("{path}: field {} is not a number", i + 3))? as f64)
    };
    Ok((tick(11)? + tick(12)?) / 100.0)
}
