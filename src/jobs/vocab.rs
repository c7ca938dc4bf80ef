//! The words every part of the job layer shares: states, progress, a run's
//! row, how a finished run is recorded, why a submission is refused, what a
//! lookup finds, and the error of any job store.

use std::time::SystemTime;

use serde::{Deserialize, Serialize};
use uuid::Uuid;

use crate::job::{JobKind, JobRequest};
use crate::sim::{Metrics, RunStatus, SimulationResult};
use crate::sweep::ParameterValue;

/// Where a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Accepted, no run started.
    Queued,
    /// Some runs started.
    Running,
    /// Every run finished (completed or diverged).
    Completed,
    /// A run failed unexpectedly.
    Failed,
    /// Cancelled by the client.
    Cancelled,
}

impl JobState {
    /// The state of a job of `total` runs, `done` of them finished, some
    /// failed or not, some started or not, cancelled or not.
    pub fn of(done: usize, total: usize, failed: bool, started: bool, cancelled: bool) -> Self {
        if cancelled {
            JobState::Cancelled
        } else if done == total {
            if failed { JobState::Failed } else { JobState::Completed }
        } else if started {
            JobState::Running
        } else {
            JobState::Queued
        }
    }

    /// The state's name as it appears in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Running => "running",
            JobState::Completed => "completed",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }

    /// True for completed, failed and cancelled.
    pub fn is_final(self) -> bool {
        matches!(self, JobState::Completed | JobState::Failed | JobState::Cancelled)
    }
}

/// Runs done out of the total, and the state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Progress {
    /// Runs finished (in any way).
    pub done: usize,
    /// Runs in the job.
    pub total: usize,
    /// The job's state.
    pub state: JobState,
}

/// Where one run of a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    /// Waiting for a worker.
    Queued,
    /// On a worker.
    Running,
    /// Reached t_end.
    Completed,
    /// Stopped by divergence (a result, with metrics up to that time).
    Diverged,
    /// Stopped or skipped by cancellation.
    Cancelled,
    /// Failed unexpectedly (an internal error; the message says what).
    Failed,
}

impl RunState {
    /// The state's name as it appears in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            RunState::Queued => "queued",
            RunState::Running => "running",
            RunState::Completed => "completed",
            RunState::Diverged => "diverged",
            RunState::Cancelled => "cancelled",
            RunState::Failed => "failed",
        }
    }

    /// The state named `name` ([`RunState::as_str`]), if any.
    pub fn parse(name: &str) -> Option<Self> {
        [
            RunState::Queued,
            RunState::Running,
            RunState::Completed,
            RunState::Diverged,
            RunState::Cancelled,
            RunState::Failed,
        ]
        .into_iter()
        .find(|state| state.as_str() == name)
    }

    /// The status of a result recorded in this state (diverged, cancelled,
    /// or else completed).
    pub fn result_status(self) -> RunStatus {
        match self {
            RunState::Diverged => RunStatus::Diverged,
            RunState::Cancelled => RunStatus::Cancelled,
            _ => RunStatus::Completed,
        }
    }
}

impl From<RunStatus> for RunState {
    fn from(status: RunStatus) -> Self {
        match status {
            RunStatus::Completed => RunState::Completed,
            RunStatus::Diverged => RunState::Diverged,
            RunStatus::Cancelled => RunState::Cancelled,
        }
    }
}

/// How a finished run is recorded, in the SQLite store or the shared queue.
#[derive(Debug, Clone)]
pub struct Finished {
    /// completed, diverged, cancelled or failed.
    pub state: RunState,
    /// The result's message, or why it failed.
    pub message: String,
    /// Metrics as JSON, when it has a result.
    pub metrics: Option<String>,
    /// The encoded result ([`crate::codec::encode_result`]).
    pub result: Option<Vec<u8>>,
    /// CPU-seconds it used (its integration time; 0 without a result).
    pub cpu_s: f64,
}

impl Finished {
    /// A run that ended with a result: its metrics as JSON and, when given, the result encoded.
    pub fn new(
        status: RunStatus,
        message: String,
        metrics: &Metrics,
        result: Option<&SimulationResult>,
    ) -> Self {
        Finished {
            state: status.into(),
            message,
            metrics: Some(serde_json::to_string(metrics).expect("metrics serialise")),
            result: result.map(crate::codec::encode_result),
            cpu_s: result.map_or(0.0, |r| r.wall_time_s),
        }
    }

    /// A run that ended without a result (skipped, or failed).
    pub fn without_result(state: RunState, message: String) -> Self {
        Finished { state, message, metrics: None, result: None, cpu_s: 0.0 }
    }
}

/// The message of a run skipped by cancellation.
pub const SKIPPED: &str = "cancelled before it started";

/// One row of a job's run table.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RunRow {
    /// Position in the job.
    pub index: usize,
    /// The parameter values used.
    pub parameters: Vec<ParameterValue>,
    /// The run's name (its spec's), if it has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Where the run is.
    pub state: RunState,
    /// The result's message, or why it failed.
    pub message: Option<String>,
    /// Metrics, once finished.
    pub metrics: Option<Metrics>,
}

/// What a job list shows of a job, from either backend.
#[derive(Debug, Clone, PartialEq)]
pub struct JobInfo {
    /// Identifier.
    pub id: Uuid,
    /// Its kind.
    pub kind: JobKind,
    /// Submission time, seconds since the Unix epoch.
    pub created_at: f64,
    /// State and runs done.
    pub progress: Progress,
    /// Its name, if it has one.
    pub name: Option<String>,
    /// Its labels.
    pub labels: std::collections::BTreeMap<String, String>,
    /// Predicted CPU-seconds of all its runs, as estimated at submission (none for jobs
    /// submitted before estimates were kept).
    pub estimated_cpu_s: Option<f64>,
    /// CPU-seconds its finished runs have used.
    pub used_cpu_s: f64,
}

/// Seconds since the Unix epoch.
pub fn unix_now() -> f64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// Why a submission was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refused {
    /// The queue cannot take the runs now.
    QueueFull,
    /// The Idempotency-Key was used before with a different request (the job it names).
    KeyReused(Uuid),
    /// The store could not record the job.
    Store(String),
    /// The store could not be reached (retry later).
    Unreachable(String),
    /// The job would take its owner past a quota (why, in words).
    OverQuota(String),
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refused::QueueFull => f.write_str("the queue cannot take this many runs now"),
            Refused::KeyReused(id) => {
                write!(f, "the Idempotency-Key was used for job {id} with another request")
            }
            Refused::Store(e) => write!(f, "the job could not be stored: {e}"),
            Refused::Unreachable(e) => write!(f, "the job database does not answer: {e}"),
            Refused::OverQuota(why) => f.write_str(why),
        }
    }
}

/// What a submission carries besides its runs.
#[derive(Debug, Clone)]
pub struct Submission {
    /// Its kind.
    pub kind: JobKind,
    /// The request the runs were expanded from (stored, to plan them again after a restart).
    pub request: Option<JobRequest>,
    /// The client's Idempotency-Key and a hash of its request.
    pub idempotency: Option<(String, String)>,
    /// The job's name, if any.
    pub name: Option<String>,
    /// The job's labels.
    pub labels: std::collections::BTreeMap<String, String>,
    /// Runs it will have in all, when more than those submitted (a tune's later generations).
    pub planned_total: Option<usize>,
    /// Predicted CPU-seconds of all its runs.
    pub estimated_cpu_s: Option<f64>,
    /// Who submits it, with their quotas (None: nobody in particular, no quota).
    pub owner: Option<Owner>,
}

/// Who submits a job (a token's name) and the quotas its unfinished jobs are held to.
#[derive(Debug, Clone, PartialEq)]
pub struct Owner {
    /// The name, kept with each of its jobs (and shown as the `token` label).
    pub name: String,
    /// Most of its jobs not yet ended at once.
    pub max_active_jobs: Option<usize>,
    /// Most predicted CPU-seconds still to run over its unfinished jobs, the new one included.
    pub max_queued_cpu_s: Option<f64>,
}

impl Owner {
    /// True when a quota is set (only then do the stores count the owner's jobs).
    pub fn has_quota(&self) -> bool {
        self.max_active_jobs.is_some() || self.max_queued_cpu_s.is_some()
    }

    /// Why a new job of `cpu_s` predicted CPU-seconds is refused when the owner already has
    /// `active` unfinished jobs holding `queued_cpu_s` still to run; None: it is admitted.
    /// Both stores apply this rule inside the transaction that inserts the job.
    pub fn refusal(&self, active: usize, queued_cpu_s: f64, cpu_s: f64) -> Option<String> {
        if let Some(most) = self.max_active_jobs
            && active >= most
        {
            return Some(format!("token {} has {active} jobs not yet ended, its limit is {most}", self.name));
        }
        if let Some(most) = self.max_queued_cpu_s
            && queued_cpu_s + cpu_s > most
        {
            return Some(format!(
                "token {}'s unfinished jobs hold {queued_cpu_s:.1} predicted CPU-s still to run; with this job's \
                 {cpu_s:.1} that passes its limit of {most} CPU-s",
                self.name
            ));
        }
        None
    }
}

impl Submission {
    /// The submission of `request` as it stands: its kind, name, labels and the request itself,
    /// with `total` runs in all (no key, owner or estimate).
    pub fn of_request(request: &JobRequest, total: usize) -> Self {
        let tags = request.tags();
        Submission {
            name: tags.name,
            labels: tags.labels,
            request: Some(request.clone()),
            planned_total: Some(total),
            ..Submission::of(request.kind())
        }
    }

    /// A submission of `kind` with nothing else said (no request, key, name, labels or estimate).
    pub fn of(kind: JobKind) -> Self {
        Submission {
            kind,
            request: None,
            idempotency: None,
            name: None,
            labels: Default::default(),
            planned_total: None,
            estimated_cpu_s: None,
            owner: None,
        }
    }
}

/// What looking a job up found.
pub enum Lookup<T> {
    /// The job.
    Found(T),
    /// It existed and was removed when its time to live ended.
    Expired,
    /// No such job.
    Missing,
}

impl Finished {
    /// How a job run ended on a worker (its result, or why it failed), as any store records it.
    pub fn of(outcome: Result<SimulationResult, String>) -> Self {
        match outcome {
            Ok(r) => Finished::new(r.status, r.message.clone(), &r.metrics, Some(&r)),
            Err(m) => Finished::without_result(RunState::Failed, m),
        }
    }
}

/// A store error, with what was being done.
#[derive(Debug, thiserror::Error)]
#[error("job store: {message}")]
pub struct StoreError {
    message: String,
    /// The database could not be reached (worth retrying later), rather than refusing the operation.
    pub unreachable: bool,
}

impl From<crate::results::ResultsError> for StoreError {
    fn from(e: crate::results::ResultsError) -> Self {
        StoreError::new(e.to_string())
    }
}

impl StoreError {
    /// An error with this message.
    pub fn new(message: impl Into<String>) -> Self {
        Self { message: message.into(), unreachable: false }
    }

    /// The database did not answer.
    pub fn unreachable(message: impl Into<String>) -> Self {
        Self { message: message.into(), unreachable: true }
    }
}
