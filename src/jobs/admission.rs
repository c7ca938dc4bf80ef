//! Admission: whether a job request may be queued, decided in one place for every
//! front end. A request is expanded and validated (every problem at once), its
//! predicted cost held to the per-job limit, its owner's quotas checked by the
//! store in the transaction that inserts it, and then it is queued whole or not at
//! all. Limits are in what a job costs (predicted CPU-seconds, runs), from
//! [`crate::spec::cost`].

use sha2::{Digest, Sha256};

use super::rules::Jobs;
use super::{JobInfo, Owner, Refused, Submission};
use crate::job::{self, JobKind, JobRequest};
use crate::spec::Problem;

/// The limits a job is admitted under, besides the runs' own ([`crate::spec::Limits`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JobLimits {
    /// Most runs of one job planned run by run (a study is planned in shards above it).
    pub max_runs: usize,
    /// Most runs of one study (a sweep or Monte Carlo study planned in shards).
    pub max_study_runs: usize,
    /// Most recorded values a study's kept series may hold (its runs' series times the runs
    /// that keep them, at most).
    pub max_kept_series_values: f64,
    /// Most predicted CPU-seconds of all the runs of one job (a tune or league: every run it plans).
    pub max_cost_s: f64,
}

impl Default for JobLimits {
    fn default() -> Self {
        JobLimits {
            max_runs: usize::MAX,
            max_study_runs: usize::MAX,
            max_kept_series_values: f64::INFINITY,
            max_cost_s: f64::INFINITY,
        }
    }
}

/// Why a job was not admitted.
#[derive(Debug, Clone, PartialEq)]
pub enum NotAdmitted {
    /// The request is invalid or too large: every problem, with pointers into it.
    Invalid(Vec<Problem>),
    /// The store or a quota refused it.
    Refused(Refused),
}

/// The label that names the owner (a token) of a job.
pub const OWNER_LABEL: &str = "token";

impl Jobs {
    /// Admits `request` from `owner` (a token, with its quotas) and queues it, or says why not.
    /// With an Idempotency-Key seen before: the job it created (and false) when the request is
    /// the same, refused otherwise. Expansion and validation run on a blocking thread.
    pub async fn admit(
        &self,
        request: JobRequest,
        owner: Option<Owner>,
        idempotency_key: Option<String>,
    ) -> Result<(JobInfo, bool), NotAdmitted> {
        let (limits, job_limits) = (self.limits(), self.job_limits());
        let is_study_kind = matches!(request.kind(), JobKind::Sweep | JobKind::MonteCarlo);
        let request = match self.studies() {
            Some((_, above_runs)) if is_study_kind => {
                match self.admit_study(request, above_runs, owner.clone(), idempotency_key.clone()).await? {
                    Ok(admitted) => return Ok(admitted),
                    Err(small) => small,
                }
            }
            _ => request,
        };
        // A tune or league of more runs than a study's threshold rides shards as a study does.
        let driven_above = self.studies().filter(|_| request.kind().is_driven()).map(|(_, above)| above);
        let max_runs = match driven_above {
            Some(_) => job_limits.max_runs.max(job_limits.max_study_runs),
            None => job_limits.max_runs,
        };
        let expanded = tokio::task::spawn_blocking(move || {
            let expanded = job::expand_job(&request, &limits, max_runs)?;
            let as_study = driven_above.is_some_and(|above| expanded.total > above);
            if !as_study && expanded.total > job_limits.max_runs {
                // Run by run, a job is held to --max-runs: its refusal names where.
                job::expand_job(&request, &limits, job_limits.max_runs)?;
            }
            Ok((expanded, as_study, request))
        })
        .await
        .map_err(|e| NotAdmitted::Refused(Refused::Store(format!("expanding the job: {e}"))))?;
        let (expanded, as_study, request) = expanded.map_err(NotAdmitted::Invalid)?;
        check_cost(&request, expanded.estimated_cpu_s, job_limits.max_cost_s, expanded.total)
            .map_err(|p| NotAdmitted::Invalid(vec![p]))?;
        let submission =
            submission(&request, expanded.total, expanded.estimated_cpu_s, owner, idempotency_key);
        if as_study {
            return self.submit_driven_study(request, submission).await;
        }
        self.submit(submission, expanded.runs).await.map_err(NotAdmitted::Refused)
    }

    /// Queues a tune or league as a study: its record now (its bases and columns,
    /// [`crate::tune::columns`]), its shards as its driver appends them.
    async fn submit_driven_study(
        &self,
        request: JobRequest,
        submission: Submission,
    ) -> Result<(JobInfo, bool), NotAdmitted> {
        let planned = tokio::task::spawn_blocking(move || {
            let plan = super::tuning::DrivenPlan::of(&request)?;
            let (columns, _) = plan.study_columns();
            let (total, cpu_s) = plan.size();
            let shard_runs = super::study::shard_runs(total, cpu_s / total.max(1) as f64);
            let record = super::study::StudyRecord { columns, shard_runs, series: Default::default() };
            let record = serde_json::to_string(&record).expect("a study's record serialises");
            Ok::<_, String>((record, plan))
        })
        .await
        .map_err(|e| NotAdmitted::Refused(Refused::Store(format!("planning the study: {e}"))))?;
        let (record, plan) =
            planned.map_err(|e| NotAdmitted::Refused(Refused::Store(format!("planning the study: {e}"))))?;
        let (info, created) = self
            .submit_with(submission, Vec::new(), Some((record, Vec::new())))
            .await
            .map_err(NotAdmitted::Refused)?;
        // This node's driver starts from the plan made here rather than making it again.
        self.tune_plans.keep(info.id, std::sync::Arc::new(plan));
        Ok((info, created))
    }

    /// Admits a sweep or Monte Carlo request of more than `above_runs` runs as a study (its runs
    /// in shards, [`super::study`]); gives the request back when it has fewer runs.
    async fn admit_study(
        &self,
        request: JobRequest,
        above_runs: usize,
        owner: Option<Owner>,
        idempotency_key: Option<String>,
    ) -> Result<Result<(JobInfo, bool), JobRequest>, NotAdmitted> {
        let (limits, job_limits) = (self.limits(), self.job_limits());
        let planned = tokio::task::spawn_blocking(move || {
            job::plan_study(&request, &limits, job_limits.max_study_runs).map(|p| (p, request))
        })
        .await
        .map_err(|e| NotAdmitted::Refused(Refused::Store(format!("planning the study: {e}"))))?;
        let (planned, request) = planned.map_err(NotAdmitted::Invalid)?;
        let Some(planned) = planned.filter(|p| p.values.count > above_runs) else { return Ok(Err(request)) };
        let total = planned.values.count;
        check_cost(&request, planned.estimated_cpu_s, job_limits.max_cost_s, total)
            .map_err(|p| NotAdmitted::Invalid(vec![p]))?;
        let submission = submission(&request, total, planned.estimated_cpu_s, owner, idempotency_key);
        let (record, shards) =
            super::study::plan_shards(planned.values, planned.series, planned.estimated_cpu_s / total as f64);
        check_kept_series(&record.series, shards.len(), total, planned.series_values_per_run, job_limits)
            .map_err(|p| NotAdmitted::Invalid(vec![p]))?;
        let record = serde_json::to_string(&record).expect("a study's record serialises");
        self.submit_with(submission, Vec::new(), Some((record, shards)))
            .await
            .map(Ok)
            .map_err(NotAdmitted::Refused)
    }
}

/// What a submission of `request` carries: its owner's label, its key and its predicted cost.
fn submission(
    request: &JobRequest,
    total: usize,
    estimated_cpu_s: f64,
    owner: Option<Owner>,
    idempotency_key: Option<String>,
) -> Submission {
    let mut submission = Submission::of_request(request, total);
    if let Some(owner) = &owner {
        submission.labels.insert(OWNER_LABEL.into(), owner.name.clone());
    }
    submission.idempotency = idempotency_key.map(|key| (key, request_hash(request)));
    submission.estimated_cpu_s = Some(estimated_cpu_s);
    submission.owner = owner;
    submission
}

/// The hash an Idempotency-Key is kept with: SHA-256 of the request as serialised.
pub fn request_hash(request: &JobRequest) -> String {
    let canonical = serde_json::to_vec(request).expect("requests serialise");
    Sha256::digest(&canonical).iter().map(|b| format!("{b:02x}")).collect()
}

/// Refuses a study whose kept series could hold more values than the limit: at most each
/// shard's worst runs, and the runs sampled and named, each with a run's recorded values.
fn check_kept_series(
    series: &crate::sweep::keep::SeriesPlan,
    shards: usize,
    runs: usize,
    values_per_run: f64,
    limits: JobLimits,
) -> Result<(), Problem> {
    let kept = series.most_kept(shards, runs);
    let values = kept as f64 * values_per_run;
    if values <= limits.max_kept_series_values {
        return Ok(());
    }
    Err(Problem::new(
        "/keep_series",
        format!(
            "up to {kept} runs keep their series ({} recorded values each, {values:.3e} in all), more than \
             the limit of {:.3e} values a study's kept series may hold (--max-kept-series-values): keep \
             fewer runs (a study of {shards} shards keeps each shard's worst), or record less (/base/record)",
            values_per_run, limits.max_kept_series_values
        ),
    ))
}

/// Refuses a job whose runs together are predicted to cost more than `limit` CPU-seconds.
/// The problem is at what sets the number of runs.
fn check_cost(request: &JobRequest, cpu_s: f64, limit: f64, runs: usize) -> Result<(), Problem> {
    if cpu_s <= limit {
        return Ok(());
    }
    Err(Problem::new(
        request.size_pointer(),
        format!(
            "the job's {runs} runs have an estimated cost of {cpu_s:.1} CPU-s, more than the limit of {limit} CPU-s \
             per job: plan fewer runs or cheaper ones (each run's cost: docs/deploy.md)"
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn owner(max_active_jobs: Option<usize>, max_queued_cpu_s: Option<f64>) -> Owner {
        Owner { name: "ci".into(), max_active_jobs, max_queued_cpu_s }
    }

    #[test]
    fn an_owner_is_refused_at_its_limits_and_not_below_them() {
        assert_eq!(owner(Some(2), None).refusal(1, 0.0, 5.0), None);
        let why = owner(Some(2), None).refusal(2, 0.0, 5.0).unwrap();
        assert!(why.contains("2 jobs not yet ended, its limit is 2"), "{why}");
        assert_eq!(owner(None, Some(10.0)).refusal(3, 4.0, 6.0), None, "exactly at the limit is admitted");
        let why = owner(None, Some(10.0)).refusal(3, 4.0, 6.5).unwrap();
        assert!(why.contains("4.0 predicted CPU-s") && why.contains("6.5"), "{why}");
        assert!(!owner(None, None).has_quota());
    }

    #[test]
    fn a_job_over_the_cost_limit_is_refused_at_what_sets_its_size() {
        let request: JobRequest = serde_json::from_value(serde_json::json!({
            "kind": "monte_carlo", "base": {}, "samples": 3, "seed": 1, "parameters": []
        }))
        .unwrap();
        assert!(check_cost(&request, 10.0, 10.0, 3).is_ok());
        let refused = check_cost(&request, 10.5, 10.0, 3).unwrap_err();
        assert_eq!(refused.pointer, "/samples");
        assert!(
            refused.message.contains("3 runs have an estimated cost of 10.5 CPU-s"),
            "{}",
            refused.message
        );
    }
}
