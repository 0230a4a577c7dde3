//! CPU work that must yield to relocalization: uploads' validation, BoW and novelty gate, and the
//! background jobs (training, re-indexing, merges) run on their own threads at a lower scheduling
//! priority (nice +10 on Linux), so a robot's relocalization — on tokio's blocking pool at the
//! normal priority — gets the cores first when both want them. Threads a job starts itself
//! (`std::thread::scope` in training and closure search) inherit the lower priority.
//!
//! One thread per task, not a pool: these tasks take milliseconds to minutes, so the thread start
//! is noise, and a niced thread never goes back to serving a relocalization. Threads are not
//! tokio's, so a job still computing never holds the runtime's shutdown.

use std::fmt;
use std::pin::Pin;
use std::task::{Context, Poll};

/// The nice value of background threads: CFS gives a nice-0 thread ~9× the CPU share of a
/// nice-10 one.
pub const BACKGROUND_NICE: i32 = 10;

#[derive(Debug)]
pub enum BackgroundError {
    /// The thread could not be started (out of threads or memory).
    Spawn(std::io::Error),
    /// The task panicked (its result is lost).
    Panicked,
}

impl fmt::Display for BackgroundError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BackgroundError::Spawn(e) => write!(f, "could not start a background thread: {e}"),
            BackgroundError::Panicked => f.write_str("the background task panicked"),
        }
    }
}

impl std::error::Error for BackgroundError {}

/// Run `work` on a new low-priority thread, started at once; the returned future resolves to
/// its result. Like `tokio::task::spawn_blocking`, dropping the future does not stop the work.
pub fn spawn<T, F>(work: F) -> BackgroundTask<T>
where
    F: FnOnce() -> T + Send + 'static,
    T: Send + 'static,
{
    let (tx, rx) = tokio::sync::oneshot::channel();
    let started = std::thread::Builder::new().name("lifemap-background".into()).spawn(move || {
        lower_priority();
        let _ = tx.send(work());
    });
    BackgroundTask { result: rx, spawn_error: started.err() }
}

/// The result of a [`spawn`]ed task, to await.
#[derive(Debug)]
pub struct BackgroundTask<T> {
    result: tokio::sync::oneshot::Receiver<T>,
    spawn_error: Option<std::io::Error>,
}

impl<T> Future for BackgroundTask<T> {
    type Output = Result<T, BackgroundError>;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        if let Some(e) = self.spawn_error.take() {
            return Poll::Ready(Err(BackgroundError::Spawn(e)));
        }
        Pin::new(&mut self.result).poll(cx).map(|r| r.map_err(|_| BackgroundError::Panicked))
    }
}

/// Lower the calling thread's priority to [`BACKGROUND_NICE`] unless it is lower already (Linux:
/// `setpriority` with who = 0 applies to the calling thread only). Failure leaves it as it was.
fn lower_priority() {
    #[cfg(target_os = "linux")]
    {
        let nice = current_nice().max(BACKGROUND_NICE);
        // SAFETY: setpriority takes plain integers and touches no memory of ours.
        let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
        if rc != 0 {
            tracing::debug!(error = %std::io::Error::last_os_error(), "background thread keeps its priority");
        }
    }
}

/// The calling thread's nice value (Linux), for tests.
#[cfg(target_os = "linux")]
pub fn current_nice() -> i32 {
    // SAFETY: as above; getpriority may return -1 legitimately, which is fine for a test value.
    unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    #[tokio::test]
    async fn work_runs_at_the_background_priority_and_returns_its_result() {
        let normal = current_nice();
        let (nice, answer) = spawn(|| (current_nice(), 6 * 7)).await.unwrap();
        assert_eq!(answer, 42);
        assert_eq!(nice, normal.max(BACKGROUND_NICE));
        assert_eq!(current_nice(), normal, "the caller's priority is untouched");
    }

    #[tokio::test]
    async fn a_panicking_task_is_an_error_not_a_crash() {
        let r = spawn(|| -> u32 { panic!("boom") }).await;
        assert!(matches!(r, Err(BackgroundError::Panicked)));
    }
}
