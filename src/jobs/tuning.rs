//! Driving tunes and leagues over any store: a tune job's later generations are appended
//! and its hopeless candidates pruned by replaying its stored outcomes
//! ([`crate::tune::study::replay`]); a league is its cells' tunes one after
//! another, replayed the same way ([`crate::league::replay`]). A driver holds no state the store does
//! not: after a restart, or on another node, it reads the same runs and takes
//! the same next step. Two drivers of one tune are harmless: an append is
//! refused unless the job has exactly the runs it expects, and skipping a run
//! twice skips it once.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::task::{JoinHandle, JoinSet};
use uuid::Uuid;

use super::store::{Appended, ChangeKind};
use super::{JobState, Jobs, Lookup, RunRow, RunState, StoreError};
use crate::job::{JobKind, JobRequest};
use crate::league::{LeaguePlan, LeagueReport};
use crate::spec::{Limits, SimulationSpec};
use crate::sweep::{PlannedRun, StudyColumns};
use crate::tune::TunePlan;
use crate::tune::columns::TuneColumns;
use crate::tune::study::{MemberRun, NOT_RUN, Next, Outcome, PRUNED, RowRun, TuneReport, replay, replay_as};

/// The plan of a job whose runs a driver appends as its results come in.
pub enum DrivenPlan {
    /// A tune.
    Tune(Box<TunePlan>),
    /// A league of tunes.
    League(Box<LeaguePlan>),
}

impl DrivenPlan {
    /// The next step from the outcomes so far.
    fn next(&self, outcomes: &[Option<Outcome>], cancelled: bool) -> Next {
        match self {
            DrivenPlan::Tune(plan) => replay(plan, outcomes, cancelled).1,
            DrivenPlan::League(plan) => crate::league::replay(plan, outcomes, cancelled).1,
        }
    }

    /// Its runs as a study's columns ([`crate::tune::columns`]), and where each tune's runs go.
    pub fn study_columns(&self) -> (StudyColumns, Vec<TuneColumns>) {
        match self {
            DrivenPlan::Tune(plan) => {
                let (columns, tune) = plan.study_columns();
                (columns, vec![tune])
            }
            DrivenPlan::League(plan) => plan.study_columns(),
        }
    }

    /// The next step from the outcomes so far, its runs as a study's rows need them.
    fn next_rows(&self, outcomes: &[Option<Outcome>], cancelled: bool) -> Next<RowRun> {
        match self {
            DrivenPlan::Tune(plan) => replay_as::<RowRun>(plan, outcomes, cancelled).1,
            DrivenPlan::League(plan) => crate::league::replay_as::<RowRun>(plan, outcomes, cancelled).1,
        }
    }

    /// A run's row in [`DrivenPlan::study_columns`].
    fn row(&self, tunes: &[TuneColumns], run: &RowRun) -> Vec<f64> {
        match self {
            DrivenPlan::Tune(plan) => tunes[0].row(plan, run),
            DrivenPlan::League(plan) => plan.row(tunes, run),
        }
    }

    /// Its runs in all, and their predicted CPU-seconds.
    pub fn size(&self) -> (usize, f64) {
        match self {
            DrivenPlan::Tune(plan) => (plan.validation_layout().end, plan.estimated_cpu_s()),
            DrivenPlan::League(plan) => (plan.total(), plan.estimated_cpu_s()),
        }
    }

    /// The plan of a tune or league request (its limits were enforced when it was accepted).
    pub fn of(request: &JobRequest) -> Result<DrivenPlan, String> {
        let unlimited = Limits::unlimited();
        let words = |problems: Vec<crate::spec::Problem>| {
            problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
        };
        match request {
            JobRequest::Tune(spec) => TunePlan::new(spec, &unlimited, usize::MAX)
                .map(|p| DrivenPlan::Tune(Box::new(p)))
                .map_err(words),
            JobRequest::League(spec) => LeaguePlan::new(spec, &unlimited, usize::MAX)
                .map(|p| DrivenPlan::League(Box::new(p)))
                .map_err(words),
            _ => Err("neither a tune nor a league".into()),
        }
    }

    /// The tune, if this is one.
    pub fn as_tune(&self) -> Option<&TunePlan> {
        match self {
            DrivenPlan::Tune(plan) => Some(plan),
            DrivenPlan::League(_) => None,
        }
    }

    /// The league, if this is one.
    pub fn as_league(&self) -> Option<&LeaguePlan> {
        match self {
            DrivenPlan::League(plan) => Some(plan),
            DrivenPlan::Tune(_) => None,
        }
    }
}

/// How long a driver waits for a change of its job before it looks anyway.
const LOOK_AGAIN: Duration = Duration::from_secs(1);
/// How long a driver waits while the queue is full before it tries again.
const QUEUE_FULL_WAIT: Duration = Duration::from_millis(500);

/// Most tune and league plans a node keeps ready (a plan is a few kB per member).
const CACHED_PLANS: usize = 64;

/// Plans of tunes and leagues by job, shared by a node's handlers and drivers: a job's
/// request never changes, so neither does its plan.
#[derive(Clone, Default)]
pub struct PlanCache(Arc<Mutex<HashMap<Uuid, Arc<DrivenPlan>>>>);

impl PlanCache {
    fn get(&self, id: Uuid) -> Option<Arc<DrivenPlan>> {
        self.0.lock().expect("plan cache lock").get(&id).cloned()
    }

    pub(super) fn keep(&self, id: Uuid, plan: Arc<DrivenPlan>) {
        let mut plans = self.0.lock().expect("plan cache lock");
        if plans.len() >= CACHED_PLANS {
            plans.clear();
        }
        plans.insert(id, plan);
    }
}

/// Most tunes and leagues on shards whose outcomes a node keeps read (each run's metrics: 13
/// per-joint vectors).
const CACHED_OUTCOMES: usize = 8;

/// Per tune or league on shards, the outcomes of its runs as far as they were read, so that a
/// view reads only the shards committed since the last one did (a shard's outcomes never change
/// once it is committed).
#[derive(Clone, Default)]
pub struct OutcomeCache(Arc<Mutex<HashMap<Uuid, Outcomes>>>);

/// Per run of a tune or league, its outcome (None while unfinished), shared.
pub type Outcomes = Arc<Vec<Option<Outcome>>>;

impl OutcomeCache {
    fn get(&self, id: Uuid) -> Option<Outcomes> {
        self.0.lock().expect("outcome cache lock").get(&id).cloned()
    }

    fn keep(&self, id: Uuid, outcomes: Outcomes) {
        let mut kept = self.0.lock().expect("outcome cache lock");
        if kept.len() >= CACHED_OUTCOMES && !kept.contains_key(&id) {
            kept.clear();
        }
        kept.insert(id, outcomes);
    }
}

/// A tune or league as stored: its plan, and the outcomes of its runs so far.
pub struct StoredTune {
    /// The plan, from the stored request.
    pub plan: Arc<DrivenPlan>,
    /// Per stored run, its outcome (None while unfinished).
    pub outcomes: Outcomes,
    /// True when the job was cancelled.
    pub cancelled: bool,
}

/// A run's outcome, as a tune reads it (None while it is unfinished).
pub fn outcome(row: &RunRow) -> Option<Outcome> {
    let message = || row.message.clone().unwrap_or_default();
    match row.state {
        RunState::Queued | RunState::Running => None,
        RunState::Completed => Some(match &row.metrics {
            Some(m) => Outcome::Completed(Box::new(m.clone())),
            None => Outcome::Failed("completed without metrics".into()),
        }),
        RunState::Diverged => Some(Outcome::Failed(format!("diverged: {}", message()))),
        RunState::Failed => Some(Outcome::Failed(message())),
        RunState::Cancelled if row.message.as_deref() == Some(PRUNED) => Some(Outcome::Pruned),
        RunState::Cancelled if message().starts_with(NOT_RUN) => Some(Outcome::Failed(message())),
        RunState::Cancelled => Some(Outcome::Cancelled),
    }
}

/// The plan of a stored tune or league request ([`DrivenPlan::of`]).
pub fn plan_of(request: &str) -> Result<DrivenPlan, String> {
    DrivenPlan::of(&serde_json::from_str::<JobRequest>(request).map_err(|e| e.to_string())?)
}

/// A driven job's runs as a study: its columns, where each tune's runs go, and the shards
/// its next runs are cut into.
struct DrivenStudy {
    tunes: Vec<TuneColumns>,
    width: usize,
    /// Runs per shard of an append of `n` runs: [`super::study::shard_runs`] at the mean run's cost.
    mean_cpu_s: f64,
}

impl DrivenStudy {
    /// The study of `plan`, when its columns are those `stored` at submission (a node whose
    /// code lays a tune's columns out otherwise must not write rows against the stored ones).
    fn of(plan: &DrivenPlan, stored: &StudyColumns) -> Result<Self, String> {
        let (columns, tunes) = plan.study_columns();
        if columns != *stored {
            return Err("its columns, planned again, differ from those stored at submission".into());
        }
        let (total, cpu_s) = plan.size();
        Ok(DrivenStudy { tunes, width: columns.width(), mean_cpu_s: cpu_s / total.max(1) as f64 })
    }

    /// `runs` (contiguous) as shards.
    fn shards(&self, plan: &DrivenPlan, runs: &[RowRun]) -> Vec<super::study::NewShard> {
        let values: Vec<f64> = runs.iter().flat_map(|run| plan.row(&self.tunes, run)).collect();
        let per = super::study::shard_runs(runs.len(), self.mean_cpu_s);
        let first = runs.first().map_or(0, |r| r.index);
        super::study::cut_shards(first, runs.len(), self.width, &values, per)
    }
}

/// Brings `outcomes` of a study's runs up to date: the shards committed (or skipped) since they
/// were last read, each read once; true when any was.
async fn read_shards(
    study: &super::study::StudyView,
    outcomes: &mut Vec<Option<Outcome>>,
) -> Result<bool, StoreError> {
    let mut read = false;
    for shard in study.shards() {
        let end = shard.first + shard.count;
        if outcomes.len() < end {
            outcomes.resize(end, None);
            read = true;
        }
        let finished = shard.object.is_some() || shard.state == "skipped";
        if finished && outcomes[shard.first..end].iter().any(Option::is_none) {
            for row in study.rows(shard).await? {
                outcomes[row.index] = outcome(&row);
            }
            read = true;
        }
    }
    Ok(read)
}

/// What a driver does after a replay: runs to skip, what to append, and whether it is over.
struct Step {
    prune: Vec<usize>,
    append: Append,
    close: bool,
}

/// What a driver appends to its job.
enum Append {
    Nothing,
    /// Run rows, and those of them recorded as not run.
    Runs(Vec<PlannedRun>, Vec<(usize, String)>),
    /// A study's shards.
    Shards(Vec<super::study::NewShard>),
}

impl Step {
    fn of_runs(next: Next) -> Self {
        let append =
            if next.append.is_empty() { Append::Nothing } else { Append::Runs(next.append, next.not_run) };
        Step { prune: next.prune, append, close: next.close }
    }

    fn of_rows(next: Next<RowRun>, study: &DrivenStudy, plan: &DrivenPlan) -> Self {
        let append = if next.append.is_empty() {
            Append::Nothing
        } else {
            Append::Shards(study.shards(plan, &next.append))
        };
        Step { prune: next.prune, append, close: next.close }
    }
}

impl Jobs {
    /// A tune's or league's runs from `from` on: its run rows, or, when its runs ride shards,
    /// its study's ([`super::study::StudyView::rows_from`]).
    async fn driven_rows(&self, id: Uuid, from: usize) -> Result<Vec<RunRow>, StoreError> {
        match self.study_of(id).await? {
            Some(study) => study.rows_from(from).await,
            None => self.store().rows(id, from, usize::MAX).await,
        }
    }

    /// Brings a driver's `outcomes` of job `id` up to date. Finished runs never change: run
    /// rows are read from the first unfinished one; a study's shards are read once each, when
    /// committed (a generation's shards commit in any order).
    async fn read_outcomes(
        &self,
        id: Uuid,
        on_shards: bool,
        outcomes: &mut Vec<Option<Outcome>>,
    ) -> Result<(), StoreError> {
        let study = if on_shards { self.study_of(id).await? } else { None };
        let Some(study) = study else {
            let from = outcomes.iter().position(Option::is_none).unwrap_or(outcomes.len());
            let rows = self.store().rows(id, from, usize::MAX).await?;
            outcomes.truncate(from);
            outcomes.extend(rows.iter().map(outcome));
            return Ok(());
        };
        read_shards(&study, outcomes).await.map(|_| ())
    }

    /// Every outcome of a tune or league so far: its run rows, or its shards' (each read once
    /// on this node, [`OutcomeCache`]).
    async fn driven_outcomes(&self, id: Uuid) -> Result<Outcomes, StoreError> {
        let Some(study) = self.study_of(id).await? else {
            let rows = self.store().rows(id, 0, usize::MAX).await?;
            return Ok(Arc::new(rows.iter().map(outcome).collect()));
        };
        let mut outcomes = self.tune_outcomes.get(id).unwrap_or_default();
        if read_shards(&study, Arc::make_mut(&mut outcomes)).await? {
            self.tune_outcomes.keep(id, Arc::clone(&outcomes));
        }
        Ok(outcomes)
    }

    /// A tune or league job as stored; None when `id` is neither.
    pub async fn stored_tune(&self, id: Uuid) -> Result<Option<StoredTune>, StoreError> {
        let plan = match self.tune_plans.get(id) {
            Some(plan) => plan,
            None => {
                let Some((kind, request)) = self.store().request(id).await? else { return Ok(None) };
                if !kind.is_driven() {
                    return Ok(None);
                }
                let plan = tokio::task::spawn_blocking(move || plan_of(&request))
                    .await
                    .map_err(|e| StoreError::new(format!("planning a tune: {e}")))?
                    .map_err(|e| StoreError::new(format!("a stored tune does not plan: {e}")))?;
                let plan = Arc::new(plan);
                self.tune_plans.keep(id, Arc::clone(&plan));
                plan
            }
        };
        let outcomes = self.driven_outcomes(id).await?;
        let cancelled = matches!(self.lookup(id).await?, Lookup::Found(info) if info.progress.state == JobState::Cancelled);
        Ok(Some(StoredTune { plan, outcomes, cancelled }))
    }

    /// A tune's report; None when `id` is no tune.
    pub async fn tune_report(&self, id: Uuid) -> Result<Option<(Arc<DrivenPlan>, TuneReport)>, StoreError> {
        let Some(tune) = self.stored_tune(id).await? else { return Ok(None) };
        if tune.plan.as_tune().is_none() {
            return Ok(None);
        }
        let report = tokio::task::spawn_blocking(move || {
            // The report alone: its next runs as rows, not specs (the report is the same either way).
            let (report, _) =
                replay_as::<RowRun>(tune.plan.as_tune().expect("a tune"), &tune.outcomes, tune.cancelled);
            (tune.plan, report)
        })
        .await
        .map_err(|e| StoreError::new(format!("replaying a tune: {e}")))?;
        Ok(Some(report))
    }

    /// A league's report; None when `id` is no league.
    pub async fn league_report(&self, id: Uuid) -> Result<Option<LeagueReport>, StoreError> {
        let Some(league) = self.stored_tune(id).await? else { return Ok(None) };
        if league.plan.as_league().is_none() {
            return Ok(None);
        }
        let report = tokio::task::spawn_blocking(move || {
            let plan = league.plan.as_league().expect("a league");
            crate::league::replay_as::<RowRun>(plan, &league.outcomes, league.cancelled).0
        })
        .await
        .map_err(|e| StoreError::new(format!("replaying a league: {e}")))?;
        Ok(Some(report))
    }

    /// A tune's report, with every candidate's runs on each member when `members`.
    pub async fn tune_report_with(&self, id: Uuid, members: bool) -> Result<Option<TuneReport>, StoreError> {
        let Some((plan, mut report)) = self.tune_report(id).await? else { return Ok(None) };
        let Some(plan) = plan.as_tune() else { return Ok(None) };
        if members {
            let rows = self.driven_rows(id, 0).await?;
            for candidate in &mut report.candidates {
                let runs = rows.iter().skip(candidate.first_run).take(plan.members.len());
                candidate.members = Some(
                    runs.zip(&plan.members)
                        .map(|(row, member)| MemberRun {
                            member: member.label.clone(),
                            run: row.index,
                            state: row.state.as_str().to_string(),
                            message: row.message.clone(),
                            metrics: row.metrics.clone(),
                        })
                        .collect(),
                );
            }
        }
        Ok(Some(report))
    }

    /// The best spec a tune has found so far, ready to run on its own.
    pub async fn tune_best(&self, id: Uuid) -> Result<Option<Option<SimulationSpec>>, StoreError> {
        let Some((plan, report)) = self.tune_report(id).await? else { return Ok(None) };
        let Some(plan) = plan.as_tune() else { return Ok(None) };
        Ok(Some(report.incumbent.filter(|best| best.feasible).and_then(|best| {
            let mut spec = plan.spec_with(&best.values).ok()?;
            spec.name = Some(format!("tuned: candidate {}", best.candidate));
            Some(spec)
        })))
    }

    /// One step of a tune: prune, append, until nothing changes; true once it is over.
    async fn step_tune(
        &self,
        id: Uuid,
        plan: &Arc<DrivenPlan>,
        study: Option<&Arc<DrivenStudy>>,
        outcomes: &mut Vec<Option<Outcome>>,
    ) -> Result<bool, StoreError> {
        loop {
            self.read_outcomes(id, study.is_some(), outcomes).await?;
            let cancelled = match self.lookup(id).await? {
                Lookup::Found(info) => info.progress.state == JobState::Cancelled,
                Lookup::Expired | Lookup::Missing => return Ok(true),
            };
            // Replaying (CMA-ES over every generation, the Riccati check of new
            // candidates, a study's rows) is CPU work: off the async runtime's threads.
            let (plan_now, taken, study_now) = (Arc::clone(plan), std::mem::take(outcomes), study.cloned());
            let (next, back) = tokio::task::spawn_blocking(move || {
                let next = match &study_now {
                    Some(study) => Step::of_rows(plan_now.next_rows(&taken, cancelled), study, &plan_now),
                    None => Step::of_runs(plan_now.next(&taken, cancelled)),
                };
                (next, taken)
            })
            .await
            .map_err(|e| StoreError::new(format!("replaying a tune: {e}")))?;
            *outcomes = back;
            // A shard commits its runs together: pruning skips runs, and applies to run rows only
            // (skipping it never changes a tune's result, only what it costs).
            if study.is_none()
                && !next.prune.is_empty()
                && self.store().skip(id, &next.prune, PRUNED).await? > 0
            {
                continue;
            }
            let appended = match &next.append {
                Append::Nothing => None,
                // A run that cannot run fails in its shard, naming why, as `not_run` records it.
                Append::Shards(shards) => {
                    Some(self.store().shards().expect("a store of studies").append_shards(id, shards).await?)
                }
                Append::Runs(runs, not_run) => {
                    Some(self.store().append(id, runs, not_run, self.max_queued()).await?)
                }
            };
            if let Some(appended) = appended {
                match appended {
                    Appended::Added => continue,
                    // Another driver appended them: read again. Unless the job
                    // still has exactly as many runs as before: then they do not
                    // fit (it was cancelled meanwhile, or a node of another version
                    // planned it otherwise), and the driver waits instead of spinning.
                    Appended::Stale => {
                        let stored = self.driven_rows(id, outcomes.len()).await?;
                        if !stored.is_empty() {
                            continue;
                        }
                        tracing::warn!("tune {id}: its next runs were refused at index {}", outcomes.len());
                        return Ok(false);
                    }
                    Appended::QueueFull => {
                        tokio::time::sleep(QUEUE_FULL_WAIT).await;
                        continue;
                    }
                }
            }
            return Ok(next.close);
        }
    }

    /// Drives one tune until it is over.
    async fn drive_tune(&self, id: Uuid) {
        let plan = match self.stored_tune(id).await {
            Ok(Some(tune)) => tune.plan,
            Ok(None) => return,
            Err(e) => {
                tracing::error!("tune {id}: {e}");
                return;
            }
        };
        let study = match self.study_of(id).await {
            Ok(Some(view)) => {
                let (plan, stored) = (Arc::clone(&plan), view.columns().clone());
                match tokio::task::spawn_blocking(move || DrivenStudy::of(&plan, &stored)).await {
                    Ok(Ok(study)) => Some(Arc::new(study)),
                    Ok(Err(e)) => {
                        tracing::error!("tune {id}: not driven: {e}");
                        return;
                    }
                    Err(e) => {
                        tracing::error!("tune {id}: its study's columns: {e}");
                        return;
                    }
                }
            }
            Ok(None) => None,
            Err(e) => {
                tracing::error!("tune {id}: {e}");
                return;
            }
        };
        let mut changes = self.store().changes();
        let mut outcomes = Vec::new();
        loop {
            match self.step_tune(id, &plan, study.as_ref(), &mut outcomes).await {
                Ok(true) => return,
                Ok(false) => {}
                Err(e) => tracing::warn!("tune {id}: {e}"),
            }
            let _ = tokio::time::timeout(LOOK_AGAIN, super::store::changed(&mut changes, id)).await;
        }
    }

    /// Every unfinished tune and league of the store.
    async fn unfinished_driven(&self) -> Result<Vec<Uuid>, StoreError> {
        let mut ids = Vec::new();
        for kind in JobKind::ALL.into_iter().filter(|k| k.is_driven()) {
            ids.extend(self.store().unfinished(kind).await?);
        }
        Ok(ids)
    }

    /// Drives every unfinished tune and league of the store, now and as they are submitted,
    /// until `stop` resolves: then the drivers are stopped between two of their store calls (as
    /// a crash would, which the next driver recovers from: see the module's text), and the
    /// returned task ends, letting go of the store.
    pub fn drive_tunes(&self, stop: impl Future<Output = ()> + Send + 'static) -> JoinHandle<()> {
        let jobs = self.clone();
        tokio::spawn(async move {
            let mut stop = std::pin::pin!(stop);
            let mut changes = jobs.store().changes();
            // The task driving each job, by the task's id (a driver that panicked is known by it).
            let mut drivers: JoinSet<Uuid> = JoinSet::new();
            let mut driving: HashMap<tokio::task::Id, Uuid> = HashMap::new();
            loop {
                while let Some(ended) = drivers.try_join_next_with_id() {
                    let task = ended.map_or_else(|e| e.id(), |(task, _)| task);
                    driving.remove(&task);
                }
                match jobs.unfinished_driven().await {
                    Ok(ids) => {
                        for id in ids {
                            if !driving.values().any(|&driven| driven == id) {
                                let jobs = jobs.clone();
                                let task = drivers.spawn(async move {
                                    jobs.drive_tune(id).await;
                                    id
                                });
                                driving.insert(task.id(), id);
                            }
                        }
                    }
                    Err(e) => tracing::warn!("listing unfinished tunes and leagues: {e}"),
                }
                // Look again when a job is submitted (not at every run's progress), or after a while.
                let submitted = super::store::announced(&mut changes, |c| c.kind == ChangeKind::Submitted);
                tokio::select! {
                    biased;
                    () = &mut stop => break,
                    _ = tokio::time::timeout(LOOK_AGAIN * 2, submitted) => {}
                }
            }
            drivers.shutdown().await;
        })
    }
}
