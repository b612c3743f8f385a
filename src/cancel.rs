//! Cooperative cancellation of engine work: a flag (and an optional deadline) that long loops
//! check, so a suggestion whose client went away, whose deadline passed or whose daemon is
//! shutting down stops within milliseconds instead of running to its end.
//!
//! The token is *ambient*: [`Cancel::scope`] installs it for the current thread while a closure
//! runs, and [`check`] reads it from anywhere below (GP fits, the solver, the strategies) without
//! threading a parameter through every signature. Engine jobs run on one blocking thread each,
//! and the work they hand to the rayon pool carries the token along ([`within`]), so the
//! thread-local covers exactly the job's extent. Outside a scope (the simulator, the CLI, unit
//! tests) [`check`] never cancels.
//!
//! A token may have a parent: cancelling the parent (the daemon's root, at shutdown) cancels
//! every child. Checking costs an atomic load per level plus, with a deadline, a clock read; it
//! is meant for loop heads (one GP restart, one optimiser iteration, one search step), not for
//! inner arithmetic.
//!
//! It must never decide anything but "stop now": the work done before a stop is thrown away by
//! the caller, so cancellation cannot change any result that is returned.

use std::cell::RefCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Why engine work stopped before its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Cancelled {
    /// The token (or a parent) was cancelled: the client went away or the daemon is stopping.
    #[error("the work was cancelled")]
    Requested,
    /// The deadline passed.
    #[error("the work ran past its deadline")]
    Deadline,
}

#[derive(Debug)]
struct Inner {
    flag: AtomicBool,
    deadline: Option<Instant>,
    parent: Option<Arc<Inner>>,
}

impl Inner {
    fn state(&self) -> Result<(), Cancelled> {
        let mut node = Some(self);
        while let Some(n) = node {
            if n.flag.load(Ordering::Relaxed) {
                return Err(Cancelled::Requested);
            }
            node = n.parent.as_deref();
        }
        let mut node = Some(self);
        while let Some(n) = node {
            if n.deadline.is_some_and(|d| Instant::now() >= d) {
                return Err(Cancelled::Deadline);
            }
            node = n.parent.as_deref();
        }
        Ok(())
    }
}

/// A cancellation token; clones share the flag.
#[derive(Debug, Clone)]
pub struct Cancel(Arc<Inner>);

impl Default for Cancel {
    fn default() -> Self {
        Cancel::new()
    }
}

thread_local! {
    static CURRENT: RefCell<Option<Cancel>> = const { RefCell::new(None) };
}

impl Cancel {
    /// A root token: no deadline, cancelled only by [`Cancel::cancel`].
    pub fn new() -> Self {
        Cancel(Arc::new(Inner {
            flag: AtomicBool::new(false),
            deadline: None,
            parent: None,
        }))
    }

    /// A token cancelled by its own [`Cancel::cancel`], by this one's, or once `deadline`
    /// (if any) has passed.
    pub fn child(&self, deadline: Option<Instant>) -> Self {
        Cancel(Arc::new(Inner {
            flag: AtomicBool::new(false),
            deadline,
            parent: Some(self.0.clone()),
        }))
    }

    /// Cancels this token and its children.
    pub fn cancel(&self) {
        self.0.flag.store(true, Ordering::Relaxed);
    }

    /// `Err` once cancelled or past the deadline.
    pub fn check(&self) -> Result<(), Cancelled> {
        self.0.state()
    }

    pub fn is_cancelled(&self) -> bool {
        self.check().is_err()
    }

    /// Runs `f` with this token as the current thread's (restoring the previous one after,
    /// also when `f` panics).
    pub fn scope<R>(&self, f: impl FnOnce() -> R) -> R {
        struct Restore(Option<Cancel>);
        impl Drop for Restore {
            fn drop(&mut self) {
                let previous = self.0.take();
                CURRENT.with(|c| *c.borrow_mut() = previous);
            }
        }
        let previous = CURRENT.with(|c| c.borrow_mut().replace(self.clone()));
        let _restore = Restore(previous);
        f()
    }
}

/// The current thread's token, if any (to install it with [`Cancel::scope`] on the threads
/// a job hands work to).
pub fn current() -> Option<Cancel> {
    CURRENT.with(|c| c.borrow().clone())
}

/// Runs `f` under `token` when there is one (the token a job captured with [`current`], on a
/// thread the job handed work to), else as it is.
pub fn within<R>(token: Option<&Cancel>, f: impl FnOnce() -> R) -> R {
    match token {
        Some(token) => token.scope(f),
        None => f(),
    }
}

/// `Err` when the current thread's token (see [`Cancel::scope`]) is cancelled or past its
/// deadline; always `Ok` outside a scope.
pub fn check() -> Result<(), Cancelled> {
    CURRENT.with(|c| c.borrow().as_ref().map_or(Ok(()), Cancel::check))
}

/// Cancels its token when dropped, unless disarmed: ties engine work to the future that awaits
/// it, so a request future dropped by a client that went away stops its job.
#[derive(Debug)]
pub struct CancelOnDrop(Option<Cancel>);

impl CancelOnDrop {
    pub fn new(cancel: Cancel) -> Self {
        CancelOnDrop(Some(cancel))
    }

    /// The work finished: dropping no longer cancels.
    pub fn disarm(mut self) {
        self.0 = None;
    }
}

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        if let Some(c) = self.0.take() {
            c.cancel();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn outside_a_scope_nothing_is_cancelled() {
        assert_eq!(check(), Ok(()));
    }

    #[test]
    fn a_scope_sees_its_token_and_restores_the_previous_one() {
        let outer = Cancel::new();
        let inner = Cancel::new();
        inner.cancel();
        outer.scope(|| {
            assert_eq!(check(), Ok(()));
            inner.scope(|| assert_eq!(check(), Err(Cancelled::Requested)));
            assert_eq!(check(), Ok(()));
        });
        assert_eq!(check(), Ok(()));
    }

    #[test]
    fn work_handed_to_the_pool_sees_the_token_it_is_given() {
        use rayon::prelude::*;
        let token = Cancel::new();
        token.cancel();
        let seen: Vec<_> = token.scope(|| {
            let current = current();
            (0..64)
                .into_par_iter()
                .map(|_| within(current.as_ref(), check))
                .collect()
        });
        assert!(seen.iter().all(|r| *r == Err(Cancelled::Requested)));
        assert_eq!(within(None, check), Ok(()));
    }

    #[test]
    fn cancelling_a_parent_cancels_its_children_not_the_reverse() {
        let root = Cancel::new();
        let a = root.child(None);
        let b = root.child(None);
        a.cancel();
        assert!(a.is_cancelled());
        assert!(!b.is_cancelled());
        assert!(!root.is_cancelled());
        root.cancel();
        assert_eq!(b.check(), Err(Cancelled::Requested));
    }

    #[test]
    fn a_deadline_cancels_once_passed() {
        let root = Cancel::new();
        let soon = root.child(Some(Instant::now() + Duration::from_millis(20)));
        assert_eq!(soon.check(), Ok(()));
        std::thread::sleep(Duration::from_millis(30));
        assert_eq!(soon.check(), Err(Cancelled::Deadline));
        let past = root.child(Some(Instant::now()));
        assert_eq!(past.check(), Err(Cancelled::Deadline));
    }

    #[test]
    fn dropping_an_armed_guard_cancels_a_disarmed_one_does_not() {
        let a = Cancel::new();
        drop(CancelOnDrop::new(a.clone()));
        assert!(a.is_cancelled());
        let b = Cancel::new();
        CancelOnDrop::new(b.clone()).disarm();
        assert!(!b.is_cancelled());
    }

    #[test]
    fn a_panicking_scope_restores_the_previous_token() {
        let t = Cancel::new();
        t.cancel();
        let caught = std::panic::catch_unwind(|| t.scope(|| panic!("boom")));
        assert!(caught.is_err());
        assert_eq!(check(), Ok(()));
    }
}
