//! Per-token rate limits: one token bucket per caller (`governor`, keyed by token id), refilled at
//! `per_second` up to `burst`.

use std::num::NonZeroU32;

use governor::clock::Clock;
use governor::{DefaultKeyedRateLimiter, Quota, RateLimiter};

/// Whose bucket a request draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BucketKey {
    /// A stored token.
    Token(i64),
    /// The server's `LIFEMAP_ADMIN_TOKEN`.
    EnvAdmin,
}

/// Requests per second and burst (0 requests per second: no limit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RateLimit {
    pub per_second: u32,
    pub burst: u32,
}

impl Default for RateLimit {
    /// Far above what one robot, dashboard or the test suites send, low enough that a runaway
    /// client cannot take the server's cores from the others.
    fn default() -> Self {
        RateLimit { per_second: 1000, burst: 2000 }
    }
}

pub struct RateLimiterSet {
    limiter: Option<DefaultKeyedRateLimiter<BucketKey>>,
}

impl RateLimiterSet {
    pub fn new(limit: RateLimit) -> RateLimiterSet {
        let limiter = NonZeroU32::new(limit.per_second).map(|rate| {
            let burst = NonZeroU32::new(limit.burst.max(1)).unwrap_or(NonZeroU32::MIN);
            RateLimiter::keyed(Quota::per_second(rate).allow_burst(burst))
        });
        RateLimiterSet { limiter }
    }

    /// Take one request from `key`'s bucket, or the whole seconds (≥ 1) until one is available.
    pub fn check(&self, key: BucketKey) -> Result<(), u64> {
        let Some(limiter) = &self.limiter else { return Ok(()) };
        limiter.check_key(&key).map_err(|not_until| {
            let wait = not_until.wait_time_from(limiter.clock().now());
            wait.as_secs_f64().ceil().max(1.0) as u64
        })
    }
}

impl std::fmt::Debug for RateLimiterSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RateLimiterSet").field("enabled", &self.limiter.is_some()).finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_over_the_limit_is_refused_per_key_with_whole_seconds() {
        let set = RateLimiterSet::new(RateLimit { per_second: 1, burst: 3 });
        let a = BucketKey::Token(1);
        for _ in 0..3 {
            assert_eq!(set.check(a), Ok(()));
        }
        let refused = set.check(a);
        assert!(matches!(refused, Err(s) if s >= 1), "{refused:?}");
        // Another token has its own bucket.
        assert_eq!(set.check(BucketKey::Token(2)), Ok(()));
        assert_eq!(set.check(BucketKey::EnvAdmin), Ok(()));
    }

    #[test]
    fn zero_per_second_is_no_limit() {
        let set = RateLimiterSet::new(RateLimit { per_second: 0, burst: 0 });
        for _ in 0..10_000 {
            assert_eq!(set.check(BucketKey::Token(1)), Ok(()));
        }
    }
}
