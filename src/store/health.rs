//! Storage health: whether the store refuses writes for a storage fault (disk full, read-only),
//! since when and why. Reads never depend on it. Set by whoever sees a write refused (the API's
//! error path, the job queue), cleared by the recovery loop once a probe write commits again
//! (`tasks::recovery`).

use std::time::Instant;

use tokio::sync::watch;

use super::StoreError;

/// A storage fault: why writes are refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// The database cannot grow (disk full, or its size cap).
    Full,
    /// The database, its file system or its connection is read-only.
    ReadOnly,
}

impl Fault {
    /// The API error code for writes refused by this fault.
    pub fn code(self) -> &'static str {
        match self {
            Fault::Full => "storage_full",
            Fault::ReadOnly => "storage_read_only",
        }
    }
}

/// Writes are refused: the fault, since when, and the store's last message.
#[derive(Debug, Clone)]
pub struct Degraded {
    pub fault: Fault,
    pub since: Instant,
    pub message: String,
}

/// The store's write health, shared by the API, the job queue and the recovery loop.
#[derive(Debug)]
pub struct StorageHealth {
    state: watch::Sender<Option<Degraded>>,
}

impl Default for StorageHealth {
    fn default() -> Self {
        StorageHealth { state: watch::Sender::new(None) }
    }
}

impl StorageHealth {
    /// Record a refused write (keeps the first `since` while the fault stays the same).
    pub fn report(&self, fault: Fault, message: &str) {
        self.state.send_if_modified(|s| match s {
            Some(d) if d.fault == fault => {
                d.message = message.to_owned();
                false
            }
            _ => {
                tracing::warn!(code = fault.code(), message, "storage fault: writes are refused");
                *s = Some(Degraded { fault, since: Instant::now(), message: message.to_owned() });
                true
            }
        });
    }

    /// Record `e` if it is a storage fault.
    pub fn observe(&self, e: &StoreError) {
        if let Some(fault) = e.fault() {
            self.report(fault, &e.to_string());
        }
    }

    /// Writes commit again; returns whether the store was degraded.
    pub fn clear(&self) -> bool {
        let was = self.state.send_replace(None);
        if let Some(d) = &was {
            tracing::info!(
                code = d.fault.code(),
                seconds = d.since.elapsed().as_secs_f64(),
                "storage recovered: writes commit again"
            );
        }
        was.is_some()
    }

    pub fn degraded(&self) -> Option<Degraded> {
        self.state.borrow().clone()
    }

    /// Resolves once the store is degraded (at once if it is).
    pub async fn wait_degraded(&self) {
        let mut rx = self.state.subscribe();
        // The sender lives in `self`, so the channel cannot close while we wait.
        let _ = rx.wait_for(Option::is_some).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fault_is_kept_with_its_first_time_until_cleared() {
        let h = StorageHealth::default();
        assert!(h.degraded().is_none());
        h.observe(&StoreError::Backend("bug".into()));
        assert!(h.degraded().is_none(), "only storage faults degrade");
        h.observe(&StoreError::Full("database or disk is full".into()));
        let first = h.degraded().expect("degraded");
        assert_eq!(first.fault, Fault::Full);
        h.report(Fault::Full, "again");
        let second = h.degraded().expect("degraded");
        assert_eq!((second.since, second.message.as_str()), (first.since, "again"));
        h.report(Fault::ReadOnly, "read-only");
        assert_eq!(h.degraded().expect("degraded").fault, Fault::ReadOnly);
        assert!(h.clear());
        assert!(h.degraded().is_none());
        assert!(!h.clear());
    }
}
