//! Bearer tokens for a shared instance, each with a name and optional quotas:
//! requests per second (a GCRA limiter from `governor`), active jobs, and the
//! predicted CPU-seconds its unfinished jobs may still hold. A request beyond
//! a quota is answered 429 with Retry-After. The name appears in the logs of
//! the request (a `caller` span) and as the `token` label of every job it submits.

use std::num::NonZeroU32;
use std::time::Duration;

use governor::{DefaultDirectRateLimiter, Quota};
use serde::Deserialize;
use subtle::ConstantTimeEq;

/// One token as written in the tokens file (`--tokens-file`, a JSON array).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TokenSpec {
    /// Who it is, in logs and job listings.
    pub name: String,
    /// The secret, sent as `Authorization: Bearer <token>`.
    pub token: String,
    /// Sustained requests per second on /v1. Default: no limit.
    #[serde(default)]
    pub requests_per_second: Option<NonZeroU32>,
    /// Requests allowed at once above the rate. Default: one second's worth.
    #[serde(default)]
    pub burst: Option<NonZeroU32>,
    /// Jobs not yet ended at once. Default: no limit.
    #[serde(default)]
    pub max_active_jobs: Option<usize>,
    /// Predicted CPU-seconds still to run over its unfinished jobs, the new one included.
    /// Default: no limit.
    #[serde(default)]
    pub max_queued_cpu_s: Option<f64>,
}

/// Who made a request: the token's name and quotas (in the request's extensions).
#[derive(Debug, Clone)]
pub struct Caller {
    /// The token's name.
    pub name: String,
    /// Its job quotas.
    pub max_active_jobs: Option<usize>,
    /// Its queued-cost quota, CPU-seconds.
    pub max_queued_cpu_s: Option<f64>,
}

impl Caller {
    /// The caller as the owner of the jobs it submits, with its quotas.
    pub fn owner(self) -> crate::jobs::Owner {
        crate::jobs::Owner {
            name: self.name,
            max_active_jobs: self.max_active_jobs,
            max_queued_cpu_s: self.max_queued_cpu_s,
        }
    }
}

/// The configured tokens and their rate limiters.
pub struct Tokens {
    entries: Vec<(TokenSpec, Option<DefaultDirectRateLimiter>)>,
}

/// Why a request is refused at the door.
pub enum Refusal {
    /// No token or an unknown one.
    Unknown,
    /// Over the token's rate: try again after this long.
    TooFast(Duration),
}

impl Tokens {
    /// The tokens of `--api-token` (named "default", no quotas) and `--tokens-file`;
    /// None when neither is set (the API is open).
    pub fn new(api_token: Option<&str>, specs: &[TokenSpec]) -> Option<Self> {
        let single = api_token.map(|token| TokenSpec {
            name: "default".into(),
            token: token.into(),
            requests_per_second: None,
            burst: None,
            max_active_jobs: None,
            max_queued_cpu_s: None,
        });
        let entries: Vec<_> = single
            .into_iter()
            .chain(specs.iter().cloned())
            .map(|spec| {
                let limiter = spec.requests_per_second.map(|rate| {
                    DefaultDirectRateLimiter::direct(
                        Quota::per_second(rate).allow_burst(spec.burst.unwrap_or(rate)),
                    )
                });
                (spec, limiter)
            })
            .collect();
        (!entries.is_empty()).then_some(Self { entries })
    }

    /// Reads and checks a tokens file: names and tokens unique and non-empty.
    pub fn read_file(path: &std::path::Path) -> Result<Vec<TokenSpec>, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
        let specs: Vec<TokenSpec> = serde_json::from_str(&text)
            .map_err(|e| format!("{}: not a list of tokens: {e}", path.display()))?;
        for (k, spec) in specs.iter().enumerate() {
            if spec.name.is_empty() || spec.token.len() < 16 {
                return Err(format!(
                    "{}: token {k} needs a name and a secret of 16 characters or more",
                    path.display()
                ));
            }
            if specs[..k].iter().any(|s| s.name == spec.name || s.token == spec.token) {
                return Err(format!(
                    "{}: token {k} ({}) repeats a name or a secret",
                    path.display(),
                    spec.name
                ));
            }
            if spec.max_queued_cpu_s.is_some_and(|c| c.is_nan() || c <= 0.0) {
                return Err(format!(
                    "{}: token {k} ({}): max_queued_cpu_s must be positive",
                    path.display(),
                    spec.name
                ));
            }
        }
        Ok(specs)
    }

    /// The caller of a request with this `Authorization` header value, within its rate.
    pub fn admit(&self, authorization: Option<&str>) -> Result<Caller, Refusal> {
        let given = authorization.and_then(|v| v.strip_prefix("Bearer ")).ok_or(Refusal::Unknown)?;
        // Every token is compared, in constant time each, so that timing tells nothing.
        let mut found = None;
        for (k, (spec, _)) in self.entries.iter().enumerate() {
            if bool::from(given.as_bytes().ct_eq(spec.token.as_bytes())) {
                found = Some(k);
            }
        }
        let (spec, limiter) = &self.entries[found.ok_or(Refusal::Unknown)?];
        if let Some(limiter) = limiter
            && let Err(not_until) = limiter.check()
        {
            use governor::clock::Clock;
            let wait = not_until.wait_time_from(governor::clock::DefaultClock::default().now());
            return Err(Refusal::TooFast(wait));
        }
        Ok(Caller {
            name: spec.name.clone(),
            max_active_jobs: spec.max_active_jobs,
            max_queued_cpu_s: spec.max_queued_cpu_s,
        })
    }
}
