//! The engine's worker pools: blocking jobs off the async executor, a bounded number at once,
//! each under a cancellation token with a deadline (see [`crate::cancel`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use super::ServiceError;
use crate::cancel::{Cancel, CancelOnDrop, Cancelled};

/// Bounds of the work one request may start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Longest one engine job (a suggestion, a refit, a demonstration fit) may run; past it the
    /// job is cancelled and the request answers 503.
    pub engine_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            engine_timeout: Duration::from_secs(30),
        }
    }
}

/// The engine's blocking jobs: how many may run at once, the token that cancels them all, and
/// how many are running (including those whose request has gone and that are stopping).
pub(super) struct Jobs {
    pub(super) permits: Arc<tokio::sync::Semaphore>,
    pub(super) root: Cancel,
    running: Arc<AtomicUsize>,
    timeout: Duration,
}

/// Counts a job while its closure runs.
struct Running(Arc<AtomicUsize>);

impl Running {
    fn start(counter: &Arc<AtomicUsize>) -> Self {
        counter.fetch_add(1, Ordering::SeqCst);
        Running(counter.clone())
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Jobs {
    pub(super) fn new(permits: usize, root: Cancel, timeout: Duration) -> Self {
        Jobs {
            permits: Arc::new(tokio::sync::Semaphore::new(permits)),
            root,
            running: Arc::default(),
            timeout,
        }
    }

    /// Runs engine work off the async executor, at most one job per permit: a burst of
    /// suggestions queues instead of sharing the cores until all of them are slow.
    ///
    /// The permit moves into the job and is released when the job has really ended, not when
    /// the request gives up. The job runs under a cancellation token (see [`crate::cancel`])
    /// cancelled by the deadline, by the daemon's shutdown, and by dropping the returned future
    /// (a client that went away), so the work stops within one check of the engine's loops.
    pub(super) async fn run<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> Result<T, ServiceError> + Send + 'static,
    ) -> Result<T, ServiceError> {
        let token = self.root.child(Some(Instant::now() + self.timeout));
        let guard = CancelOnDrop::new(token.clone());
        let permit = tokio::select! {
            permit = self.permits.clone().acquire_owned() => match permit {
                Ok(permit) => permit,
                // The semaphore is never closed; a closed one means the daemon is stopping.
                Err(_) => return Err(ServiceError::Cancelled(Cancelled::Requested)),
            },
            () = wait_cancelled(&token) => {
                return Err(ServiceError::Cancelled(token.check().err().unwrap_or(Cancelled::Requested)));
            }
        };
        let running = self.running.clone();
        let job = tokio::task::spawn_blocking(move || {
            let _permit = permit;
            let _running = Running::start(&running);
            token.check()?;
            token.scope(f)
        });
        let out = job.await.map_err(ServiceError::Job)?;
        guard.disarm();
        out
    }

    pub(super) fn running(&self) -> usize {
        self.running.load(Ordering::SeqCst)
    }
}

/// Resolves once `token` is cancelled or past its deadline (polled: tokens are plain flags).
async fn wait_cancelled(token: &Cancel) {
    while token.check().is_ok() {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
