//! The bounded relocalization queue: relocalizations run on at most `slots` threads with at
//! most `queue` waiting; beyond that, or after waiting `queue_wait`, the caller is refused at
//! once (`ServiceError::Overloaded`, a 503 with `Retry-After` on the wire) instead of queueing
//! for seconds.

use std::time::Duration;

use tokio::sync::{Semaphore, SemaphorePermit};

use super::ServiceError;

/// Seconds a refused relocalization is told to wait.
pub const RETRY_AFTER_SECONDS: u64 = 1;

fn overloaded(message: String) -> ServiceError {
    ServiceError::Overloaded { message, retry_after: RETRY_AFTER_SECONDS }
}

/// The bounded relocalization queue (see the module doc).
#[derive(Debug)]
pub struct RelocAdmission {
    computing: Semaphore,
    admitted: Semaphore,
    queue_wait: Duration,
    slots: usize,
    queue: usize,
}

/// A relocalization's right to compute; frees its slot and queue place when dropped.
pub struct RelocSlot<'a> {
    _computing: SemaphorePermit<'a>,
    _admitted: SemaphorePermit<'a>,
}

impl RelocAdmission {
    pub fn new(slots: usize, queue: usize, queue_wait: Duration) -> RelocAdmission {
        let slots = slots.max(1);
        RelocAdmission {
            computing: Semaphore::new(slots),
            admitted: Semaphore::new(slots + queue),
            queue_wait,
            slots,
            queue,
        }
    }

    /// `slots` 0 means one per core.
    pub fn per_core(slots: usize, queue: usize, queue_wait: Duration) -> RelocAdmission {
        let slots = match slots {
            0 => std::thread::available_parallelism().map_or(2, |n| n.get()),
            n => n,
        };
        RelocAdmission::new(slots, queue, queue_wait)
    }

    /// Relocalizations computing and waiting now.
    pub fn load(&self) -> (usize, usize) {
        let computing = self.slots - self.computing.available_permits();
        let admitted = self.slots + self.queue - self.admitted.available_permits();
        (computing, admitted.saturating_sub(computing))
    }

    /// A place in the queue at once, then a slot within `queue_wait`; otherwise `503
    /// overloaded`.
    pub async fn admit(&self) -> Result<RelocSlot<'_>, ServiceError> {
        let admitted = self.admitted.try_acquire().map_err(|_| {
            overloaded(format!(
                "{} relocalizations are computing and {} waiting; retry shortly",
                self.slots, self.queue
            ))
        })?;
        match tokio::time::timeout(self.queue_wait, self.computing.acquire()).await {
            Ok(Ok(computing)) => Ok(RelocSlot { _computing: computing, _admitted: admitted }),
            Ok(Err(_)) => Err(ServiceError::Worker("the relocalization queue is closed".into())),
            Err(_) => Err(overloaded(format!(
                "no relocalization slot freed within {:.1} s; retry shortly",
                self.queue_wait.as_secs_f64()
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_full_queue_is_refused_at_once() {
        let admission = RelocAdmission::new(1, 1, Duration::from_secs(60));
        let first = admission.admit().await.map_err(|_| ()).expect("a free slot");
        // The second waits in the queue (its place taken, no slot yet); the third finds it full.
        let waiting = admission.admit();
        tokio::pin!(waiting);
        assert!(poll_once(waiting.as_mut()).await.is_none(), "the second waits");
        let started = std::time::Instant::now();
        let Err(e) = admission.admit().await else { panic!("the third must be refused") };
        assert!(started.elapsed() < Duration::from_secs(30), "refused without waiting");
        assert!(matches!(e, ServiceError::Overloaded { retry_after: RETRY_AFTER_SECONDS, .. }));
        drop(first);
        assert!(waiting.await.is_ok(), "the queued one gets the freed slot");
    }

    #[tokio::test(start_paused = true)]
    async fn waiting_longer_than_the_queue_wait_is_overloaded() {
        let admission = RelocAdmission::new(1, 4, Duration::from_millis(200));
        let _busy = admission.admit().await.map_err(|_| ()).expect("a free slot");
        let Err(e) = admission.admit().await else { panic!("no slot within the wait") };
        assert!(matches!(e, ServiceError::Overloaded { .. }), "{e:?}");
    }

    /// Poll a future once: `Some` if it finished.
    async fn poll_once<F: std::future::Future + Unpin>(f: F) -> Option<F::Output> {
        let mut f = f;
        std::future::poll_fn(|cx| {
            std::task::Poll::Ready(match std::pin::Pin::new(&mut f).poll(cx) {
                std::task::Poll::Ready(v) => Some(v),
                std::task::Poll::Pending => None,
            })
        })
        .await
    }
}
