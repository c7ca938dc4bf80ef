//! Studies: sweeps and Monte Carlo studies too large for a row per run. A study is stored as
//! its columns ([`StudyColumns`]: the base spec once, the pointers each parameter sets) and its
//! runs in shards: contiguous ranges of run indices, each with its runs' values (8 bytes a value),
//! claimed, run and committed as one unit. A committed shard's table is one Parquet object in
//! the results store ([`crate::results`]) and its statistics are mergeable
//! ([`ShardStats`]: counts, sums, extremes with their runs, a DDSketch per metric and joint),
//! so the job's summary and every gate read merged statistics, never the table.
//!
//! A shard's output depends only on its stored values and the study's columns: a shard run
//! again after a crash writes the same bytes under the same key.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};
use sketches_ddsketch::{Config, DDSketch};

use super::executor::StopFlag;
use super::summary::{KeptSeriesView, MetricSummary, Summary, WorstRun};
use super::{RunRow, RunState, SKIPPED};
use crate::columnar::{self, Columnar, ColumnarError};
use crate::sim::{self, Metrics};
use crate::spec::Limits;
use crate::sweep::keep::{SeriesPlan, WorstSoFar};
use crate::sweep::{StudyColumns, StudyValues};

/// The relative accuracy of the quantile sketches: a quantile read from a sketch is within this
/// fraction of the exact quantile's value ([DDSketch](https://arxiv.org/abs/1908.10693), with
/// 2048 bins: values from 1e-9 up to about 10^8 times the smallest positive value seen).
pub const SKETCH_RELATIVE_ERROR: f64 = 0.01;

fn sketch() -> DDSketch {
    DDSketch::new(Config::new(SKETCH_RELATIVE_ERROR, 2048, 1e-9))
}

/// CPU-seconds of work a shard is planned to hold: long enough that claiming and committing it
/// are nothing beside its runs, short enough that a crash loses little.
pub const SHARD_CPU_S: f64 = 10.0;
/// Fewest shards a study is cut into when it has the runs for them: every thread of a node, or
/// every worker of a cluster, has shards to claim, and the last shards, which some threads run
/// while others have none left, are a small part of the study (with 16, two one-thread workers
/// ran 10^5 runs of the elbow at efficiency 0.842, idle for half a shard at the end).
pub const MIN_SHARDS: usize = 32;
/// Most runs of one shard: its Parquet file is held in memory while it is written and while it
/// is read back (10,000 runs of the elbow are about 3 MB), so a node's memory does not grow with
/// the size of a study. Tiny runs make shards of less than `SHARD_CPU_S` then.
pub const MAX_SHARD_RUNS: usize = 10_000;

/// What is stored with a study job: its columns and how its runs were cut into shards.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyRecord {
    /// The base spec and the pointers of each column.
    pub columns: StudyColumns,
    /// Runs per shard (the last one may have fewer).
    pub shard_runs: usize,
    /// The runs that keep their series (none for a study stored before they were kept).
    #[serde(default)]
    pub series: SeriesPlan,
}

/// A shard to insert: its first run, its number of runs, and their values (f64, little-endian,
/// run after run).
#[derive(Debug, Clone, PartialEq)]
pub struct NewShard {
    /// Index of its first run.
    pub first: usize,
    /// Its runs.
    pub count: usize,
    /// Its runs' values.
    pub values: Vec<u8>,
}

/// Runs per shard for `count` runs of `mean_cpu_s` each.
pub fn shard_runs(count: usize, mean_cpu_s: f64) -> usize {
    let by_cost = if mean_cpu_s > 0.0 { (SHARD_CPU_S / mean_cpu_s).ceil() as usize } else { MAX_SHARD_RUNS };
    by_cost.min(count.div_ceil(MIN_SHARDS)).clamp(1, MAX_SHARD_RUNS)
}

/// A study's record and its shards.
pub fn plan_shards(values: StudyValues, series: SeriesPlan, mean_cpu_s: f64) -> (StudyRecord, Vec<NewShard>) {
    let per = shard_runs(values.count, mean_cpu_s);
    let shards = cut_shards(0, values.count, values.columns.width(), &values.values, per);
    (StudyRecord { columns: values.columns, shard_runs: per, series }, shards)
}

/// `count` runs from `first` on, `width` values each (run after run), cut into shards of `per` runs.
pub fn cut_shards(first: usize, count: usize, width: usize, values: &[f64], per: usize) -> Vec<NewShard> {
    (0..count)
        .step_by(per.max(1))
        .map(|k| {
            let runs = per.max(1).min(count - k);
            let bytes = values[k * width..(k + runs) * width].iter().flat_map(|v| v.to_le_bytes()).collect();
            NewShard { first: first + k, count: runs, values: bytes }
        })
        .collect()
}

/// Stored values back as numbers.
pub fn values_of(bytes: &[u8]) -> Vec<f64> {
    bytes.chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes"))).collect()
}

/// One metric on one joint over a shard's (or a study's) completed runs.
#[derive(Clone, Serialize, Deserialize)]
pub struct MetricStats {
    count: u64,
    sum: f64,
    min: f64,
    min_run: usize,
    max: f64,
    max_run: usize,
    sketch: DDSketch,
}

impl MetricStats {
    fn new(run: usize, v: f64) -> Self {
        let mut sketch = sketch();
        sketch.add(v);
        Self { count: 1, sum: v, min: v, min_run: run, max: v, max_run: run, sketch }
    }

    fn add(&mut self, run: usize, v: f64) {
        self.count += 1;
        self.sum += v;
        // Ties go as in the exact summary (`min_by`, `max_by` over runs in order): the best
        // to the first run, the worst to the last.
        if v < self.min || (v == self.min && run < self.min_run) {
            (self.min, self.min_run) = (v, run);
        }
        if v > self.max || (v == self.max && run > self.max_run) {
            (self.max, self.max_run) = (v, run);
        }
        self.sketch.add(v);
    }

    fn merge(&mut self, other: &MetricStats) {
        self.count += other.count;
        self.sum += other.sum;
        if other.min < self.min || (other.min == self.min && other.min_run < self.min_run) {
            (self.min, self.min_run) = (other.min, other.min_run);
        }
        if other.max > self.max || (other.max == self.max && other.max_run > self.max_run) {
            (self.max, self.max_run) = (other.max, other.max_run);
        }
        self.sketch.merge(&other.sketch).expect("every sketch has one configuration");
    }

    /// The value at 0-based rank `rank` of the sorted values, from the sketch.
    fn at_rank(&self, rank: u64) -> f64 {
        if rank + 1 >= self.count {
            return self.max;
        }
        if rank == 0 {
            return self.min;
        }
        // DDSketch reads rank floor(q (n - 1)); half a rank above lands on `rank` exactly.
        let q = ((rank as f64 + 0.5) / (self.count - 1) as f64).min(1.0);
        self.sketch.quantile(q).ok().flatten().unwrap_or(f64::NAN).clamp(self.min, self.max)
    }

    fn summary(&self) -> MetricSummary {
        let n = self.count;
        let median = if n % 2 == 1 {
            self.at_rank(n / 2)
        } else {
            0.5 * (self.at_rank(n / 2 - 1) + self.at_rank(n / 2))
        };
        // Nearest rank, as the exact summary's p95.
        let p95 = self.at_rank(((0.95 * n as f64).ceil() as u64).clamp(1, n) - 1);
        MetricSummary {
            best_run: self.min_run,
            best: self.min,
            worst_run: self.max_run,
            mean: self.sum / n as f64,
            median,
            p95,
            max: self.max,
        }
    }
}

/// Mergeable statistics of a shard's runs, or of several shards merged.
#[derive(Clone, Default, Serialize, Deserialize)]
pub struct ShardStats {
    /// Runs that completed.
    pub completed: usize,
    /// Runs that diverged.
    pub diverged: usize,
    /// Runs that failed (a spec refused when it ran).
    pub failed: usize,
    /// Runs cancelled.
    pub cancelled: usize,
    /// Per metric, per joint: statistics of its finite values over completed runs.
    metrics: BTreeMap<String, Vec<Option<MetricStats>>>,
    /// Its worst runs by the study's `keep_series.worst` measure, worst first: (run, value;
    /// null for a run that diverged, worse than any value). Merged: every shard's.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub worst: Vec<(usize, Option<f64>)>,
    /// Its kept series: their object and runs (a shard's own, not merged).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub series: Option<KeptSeries>,
}

/// A shard's kept series: one Parquet object in the long format of `GET /v1/jobs/{id}/series`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct KeptSeries {
    /// Its key in the results store.
    pub object: String,
    /// Its SHA-256.
    pub checksum: String,
    /// The runs in it, ascending.
    pub runs: Vec<usize>,
}

impl ShardStats {
    /// Counts a finished run, and its metrics when it completed (as [`Summary::of`] does).
    pub fn add(&mut self, run: usize, state: RunState, metrics: Option<&Metrics>) {
        match state {
            RunState::Completed => self.completed += 1,
            RunState::Diverged => self.diverged += 1,
            RunState::Failed => self.failed += 1,
            _ => self.cancelled += 1,
        }
        let (RunState::Completed, Some(m)) = (state, metrics) else { return };
        if self.metrics.len() != Metrics::NAMES.len() {
            for name in Metrics::NAMES {
                self.metrics.entry(name.to_string()).or_insert_with(|| vec![None; m.rms_error.len()]);
            }
        }
        for (name, joints) in self.metrics.iter_mut() {
            for (j, slot) in joints.iter_mut().enumerate() {
                let Some(v) = m.at(name, j).filter(|v| v.is_finite()) else { continue };
                match slot {
                    Some(stats) => stats.add(run, v),
                    None => *slot = Some(MetricStats::new(run, v)),
                }
            }
        }
    }

    /// Adds another shard's statistics.
    pub fn merge(&mut self, other: &ShardStats) {
        self.completed += other.completed;
        self.diverged += other.diverged;
        self.failed += other.failed;
        self.cancelled += other.cancelled;
        self.worst.extend(other.worst.iter().copied());
        for (name, joints) in &other.metrics {
            let mine = self.metrics.entry(name.clone()).or_insert_with(|| vec![None; joints.len()]);
            for (slot, theirs) in mine.iter_mut().zip(joints) {
                match (slot.as_mut(), theirs) {
                    (Some(stats), Some(t)) => stats.merge(t),
                    (None, Some(t)) => *slot = Some(t.clone()),
                    (_, None) => {}
                }
            }
        }
    }

    /// The job summary these statistics give: exact counts, extremes and means; median and p95
    /// from the sketches, within [`SKETCH_RELATIVE_ERROR`] of the exact values.
    pub fn summary(&self) -> Summary {
        let metrics = self
            .metrics
            .iter()
            .map(|(name, joints)| {
                (name.clone(), joints.iter().map(|s| s.as_ref().map(MetricStats::summary)).collect())
            })
            .collect();
        Summary {
            completed: self.completed,
            diverged: self.diverged,
            metrics,
            quantile_relative_error: Some(SKETCH_RELATIVE_ERROR),
            kept_series: None,
        }
    }
}

fn joints_word(joints: &crate::tune::JointCombine) -> &'static str {
    match joints {
        crate::tune::JointCombine::Max => "max",
        crate::tune::JointCombine::Sum => "sum",
        crate::tune::JointCombine::Weights(_) => "weighted sum",
    }
}

/// A shard's kept runs' series as one Parquet file (long format), and the runs in it.
pub struct KeptFile {
    /// The file.
    pub parquet: Vec<u8>,
    /// Its runs, ascending.
    pub runs: Vec<usize>,
}

/// What running a shard gave.
pub struct ShardOutput {
    /// Its table as one Parquet file ([`super::table`]'s columns).
    pub parquet: Vec<u8>,
    /// Its kept runs' series, when it keeps any.
    pub series: Option<KeptFile>,
    /// Its statistics.
    pub stats: ShardStats,
    /// CPU-seconds its runs integrated.
    pub cpu_s: f64,
    /// Its runs.
    pub runs: usize,
}

/// Runs a shard's runs one after another on this thread: run `first + k` has values
/// `values[k * width..]`. Once `stop` is raised the run under way ends as cancelled and the
/// rest are recorded as cancelled before they started. A run whose spec is refused is a failed
/// run that names the problem. Then the runs it keeps series for (its worst by the study's
/// measure, and those sampled or named in its range) run again, recording.
pub fn run_shard(
    record: &StudyRecord,
    first: usize,
    count: usize,
    values: &[f64],
    limits: &Limits,
    stop: &AtomicBool,
) -> Result<ShardOutput, ColumnarError> {
    let columns = &record.columns;
    let width = columns.width();
    let (pointers, column_of) = table_columns(columns);
    let mut table = columnar::RunTable::new(pointers);
    let mut file = columnar::BatchWriter::new(Vec::new(), table.schema(), Columnar::Parquet)?;
    let mut specs = columns.specs();
    let name = columns.base.get("name").and_then(|n| n.as_str()).map(str::to_string);
    let mut stats = ShardStats::default();
    let measure = record.series.worst.as_ref();
    let mut worst = WorstSoFar::new(measure.map_or(0, |w| w.count));
    let mut cpu_s = 0.0;
    let mut parameters = Vec::with_capacity(column_of.len());
    for k in 0..count {
        let index = first + k;
        let row = &values[k * width..(k + 1) * width];
        let (state, message, metrics) = if stop.load(Ordering::Relaxed) {
            (RunState::Cancelled, SKIPPED.to_string(), None)
        } else {
            match specs.as_mut().map_err(|e| e.clone()).and_then(|s| s.spec(row)) {
                Err(e) => (RunState::Failed, format!("its spec does not parse: {e}"), None),
                Ok(spec) => match sim::run_for_metrics(spec, limits, &mut StopFlag(stop)) {
                    Ok(outcome) => {
                        cpu_s += outcome.wall_time_s;
                        (RunState::from(outcome.status), outcome.message, Some(outcome.metrics))
                    }
                    Err(problems) => (RunState::Failed, refused(&problems), None),
                },
            }
        };
        match (state, measure, &metrics) {
            (RunState::Diverged, Some(_), _) => worst.offer(index, None),
            (RunState::Completed, Some(w), Some(m)) => {
                if let Some(v) = w.value(m) {
                    worst.offer(index, Some(v));
                }
            }
            _ => {}
        }
        stats.add(index, state, metrics.as_ref());
        parameters.clear();
        parameters.extend(table_values(columns, &column_of, row));
        table.push(index, name.as_deref(), &parameters, state.as_str(), Some(&message), metrics.as_ref());
        if table.runs() == RUNS_PER_ROW_GROUP {
            file.write(&table.finish())?;
        }
    }
    if table.runs() > 0 || count == 0 {
        file.write(&table.finish())?;
    }
    stats.worst = worst.worst_first();
    let series = if stop.load(Ordering::Relaxed) {
        None
    } else {
        let mut kept: Vec<usize> = record.series.named_in(first, count);
        kept.extend(stats.worst.iter().map(|&(run, _)| run));
        kept.sort_unstable();
        kept.dedup();
        kept_series(columns, first, width, values, &kept, limits, stop)?
    };
    Ok(ShardOutput { parquet: file.finish()?, series, stats, cpu_s, runs: count })
}

fn refused(problems: &[crate::spec::Problem]) -> String {
    let each: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
    format!("the spec was refused: {}", each.join("; "))
}

/// The series of a shard's `kept` runs, run again recording (as `GET /v1/jobs/{id}/runs/{k}`
/// runs them): one Parquet file in long format, and the runs that recorded; None when none did.
fn kept_series(
    columns: &StudyColumns,
    first: usize,
    width: usize,
    values: &[f64],
    kept: &[usize],
    limits: &Limits,
    stop: &AtomicBool,
) -> Result<Option<KeptFile>, ColumnarError> {
    if kept.is_empty() {
        return Ok(None);
    }
    let Ok(mut specs) = columns.specs() else { return Ok(None) };
    let mut file = columnar::LongSeries::new(Vec::new(), Columnar::Parquet)?;
    let mut runs = Vec::with_capacity(kept.len());
    for &index in kept {
        let k = index - first;
        let Ok(spec) = specs.spec(&values[k * width..(k + 1) * width]) else { continue };
        let Ok(prepared) = sim::prepare(&spec, limits) else { continue };
        let result = sim::run(prepared, &mut StopFlag(stop));
        file.push(index, &result)?;
        runs.push(index);
    }
    // A shard stopped while these ran is cancelled: it keeps nothing half-run.
    if stop.load(Ordering::Relaxed) {
        return Ok(None);
    }
    Ok(Some(KeptFile { parquet: file.finish()?, runs }))
}

/// Runs of a shard written as one batch (a Parquet row group): what a shard holds in memory
/// besides its encoded file.
pub const RUNS_PER_ROW_GROUP: usize = 4096;

/// A study's table's parameter columns: every pointer once, in order of first appearance, each
/// with the study column whose value it takes (the first that sets it, as [`RunRow`]s name them).
fn table_columns(columns: &StudyColumns) -> (Vec<String>, Vec<usize>) {
    let mut pointers: Vec<String> = Vec::new();
    let mut column_of = Vec::new();
    for (c, set) in columns.columns.iter().enumerate() {
        for p in set {
            if !pointers.contains(p) {
                pointers.push(p.clone());
                column_of.push(c);
            }
        }
    }
    (pointers, column_of)
}

/// A run's values in its table's parameter columns ([`table_columns`]): null where its row
/// sets nothing (NaN: a column that is not this run's).
fn table_values<'r>(
    columns: &StudyColumns,
    column_of: &'r [usize],
    row: &'r [f64],
) -> impl Iterator<Item = Option<f64>> + 'r {
    let first = columns.first_column();
    column_of.iter().map(move |&c| Some(row[first + c]).filter(|v| !v.is_nan()))
}

/// A study as stored, for reading its table and summary.
pub struct StudyView {
    job: uuid::Uuid,
    record: StudyRecord,
    shards: Vec<super::store::ShardRow>,
    results: crate::results::ResultsStore,
    store: std::sync::Arc<dyn super::store::JobStore>,
    merged: MergedStats,
    /// The merged statistics cached when it was read: `shards` holds statistics from there on.
    prefix: std::sync::Arc<MergedPrefix>,
}

/// Most studies whose merged statistics a node keeps (tens of kB each).
const MERGED_STUDIES: usize = 64;

/// The merged statistics of the longest run of committed shards from a study's first, by
/// job, and their kept series: a poll of a study's view parses only the shards committed
/// since (a shard's statistics are tens of kB of JSON; a view of a 10^6-run study parsed a
/// hundred of them). Merging goes in shard order, from the first, whatever is cached, so a
/// summary is the same bit for bit on every node.
#[derive(Clone, Default)]
pub struct MergedStats(std::sync::Arc<std::sync::Mutex<HashMap<uuid::Uuid, std::sync::Arc<MergedPrefix>>>>);

/// Shards `0..shards` of a study merged.
#[derive(Clone, Default)]
struct MergedPrefix {
    shards: usize,
    stats: ShardStats,
    kept: Vec<KeptSeries>,
}

impl MergedPrefix {
    fn add(&mut self, stats: ShardStats) {
        self.stats.merge(&stats);
        self.kept.extend(stats.series);
    }
}

impl MergedStats {
    fn get(&self, job: uuid::Uuid) -> Option<std::sync::Arc<MergedPrefix>> {
        self.0.lock().expect("merged statistics lock").get(&job).cloned()
    }

    fn keep(&self, job: uuid::Uuid, prefix: MergedPrefix) {
        let mut kept = self.0.lock().expect("merged statistics lock");
        if kept.len() >= MERGED_STUDIES && !kept.contains_key(&job) {
            kept.clear();
        }
        kept.insert(job, std::sync::Arc::new(prefix));
    }
}

impl super::Jobs {
    /// The study job `id` is, if it is one.
    pub async fn study_of(&self, id: uuid::Uuid) -> Result<Option<StudyView>, super::StoreError> {
        let Some((results, _)) = self.studies() else { return Ok(None) };
        let shards = self.store().shards().expect("a store of studies");
        let Some(record) = shards.study(id).await? else { return Ok(None) };
        let record: StudyRecord = serde_json::from_str(&record).map_err(|e| {
            super::StoreError::new(format!("job {id}: its study's record does not parse: {e}"))
        })?;
        let prefix = self.study_stats.get(id).unwrap_or_default();
        Ok(Some(StudyView {
            job: id,
            record,
            shards: shards.shard_rows(id, prefix.shards).await?,
            results: results.clone(),
            store: std::sync::Arc::clone(self.store()),
            merged: self.study_stats.clone(),
            prefix,
        }))
    }
}

impl StudyView {
    /// Its columns, as stored at submission.
    pub fn columns(&self) -> &StudyColumns {
        &self.record.columns
    }

    /// Its shards, in order.
    pub fn shards(&self) -> &[super::store::ShardRow] {
        &self.shards
    }

    /// The merged statistics of its committed shards, and their kept series in shard order.
    fn merged(&self) -> Result<(ShardStats, Vec<KeptSeries>), super::StoreError> {
        let parse = |stats: &str| -> Result<ShardStats, super::StoreError> {
            serde_json::from_str(stats)
                .map_err(|e| super::StoreError::new(format!("a shard's statistics do not parse: {e}")))
        };
        let mut prefix = MergedPrefix::clone(&self.prefix);
        let from = prefix.shards;
        for shard in self.shards.iter().skip(from) {
            let Some(stats) = &shard.stats else { break };
            prefix.add(parse(stats)?);
            prefix.shards += 1;
        }
        if prefix.shards > from {
            self.merged.keep(self.job, prefix.clone());
        }
        for stats in self.shards.iter().skip(prefix.shards).filter_map(|s| s.stats.as_deref()) {
            prefix.add(parse(stats)?);
        }
        Ok((prefix.stats, prefix.kept))
    }

    /// Its summary from the merged statistics, with the runs whose series it keeps.
    pub fn summary(&self) -> Result<Summary, super::StoreError> {
        let (stats, kept) = self.merged()?;
        let plan = &self.record.series;
        let worst = plan.worst.as_ref().map_or(Vec::new(), |w| {
            let mut worst = WorstSoFar::new(w.count);
            worst.merge(&stats.worst);
            worst.worst_first()
        });
        let stored = kept.iter().map(|k| k.runs.len()).sum();
        Ok(Summary {
            kept_series: Some(KeptSeriesView {
                measure: plan
                    .worst
                    .as_ref()
                    .map(|w| format!("{} (joints: {})", w.metric, joints_word(&w.joints))),
                worst: worst.into_iter().map(|(run, value)| WorstRun { run, value }).collect(),
                sampled: plan.sampled.clone(),
                named: plan.named.clone(),
                stored,
            }),
            ..stats.summary()
        })
    }

    /// The columns of its table as CSV lays them out: its parameter pointers and the most
    /// joints of its bases' arms (a league's arms may differ).
    pub fn csv_columns(&self) -> Result<(Vec<String>, usize), super::StoreError> {
        let columns = &self.record.columns;
        let mut joints = 0;
        for base in std::iter::once(&columns.base).chain(&columns.bases) {
            let spec = crate::spec::SimulationSpec::deserialize(base)
                .map_err(|e| super::StoreError::new(format!("a study's base does not parse: {e}")))?;
            joints = joints.max(spec.dof());
        }
        Ok((table_columns(columns).0, joints))
    }

    /// Its committed shards' kept series objects, in shard order.
    pub fn kept_objects(&self) -> Result<Vec<KeptSeries>, super::StoreError> {
        Ok(self.merged()?.1)
    }

    /// A shard's kept series as record batches (the long format of `GET /v1/jobs/{id}/series`).
    pub async fn series_batches(
        &self,
        kept: &KeptSeries,
    ) -> Result<Vec<arrow_array::RecordBatch>, super::StoreError> {
        let bytes = self.results.get(&kept.object, &kept.checksum).await?;
        tokio::task::spawn_blocking(move || columnar::parquet_batches(bytes))
            .await
            .map_err(|e| super::StoreError::new(format!("reading a shard's series: {e}")))?
            .map_err(|e| super::StoreError::new(format!("a shard's series: {e}")))
    }

    /// Rows `offset..` of its table as a tune reads them: committed shards' from their objects,
    /// the runs of unfinished shards as they stand, without their values (no parameters).
    pub async fn rows_from(&self, offset: usize) -> Result<Vec<RunRow>, super::StoreError> {
        let mut rows = Vec::new();
        for shard in self.shards.iter().filter(|s| s.first + s.count > offset) {
            if shard.object.is_some() || shard.state == "skipped" {
                let mut read = self.rows(shard).await?;
                read.retain(|r| r.index >= offset);
                rows.extend(read);
                continue;
            }
            let state = if shard.state == "running" { RunState::Running } else { RunState::Queued };
            rows.extend((shard.first.max(offset)..shard.first + shard.count).map(|index| RunRow {
                index,
                parameters: Vec::new(),
                name: None,
                state,
                message: None,
                metrics: None,
            }));
        }
        Ok(rows)
    }

    /// Rows `offset..offset + limit` of its table, and its summary from the merged statistics.
    pub async fn table(
        self,
        offset: usize,
        limit: usize,
    ) -> Result<(Vec<RunRow>, Summary), super::StoreError> {
        let summary = self.summary()?;
        let end = offset.saturating_add(limit);
        let mut rows = Vec::new();
        for shard in self.shards.iter().filter(|s| s.first < end && s.first + s.count > offset) {
            let mut page = self.rows(shard).await?;
            page.retain(|r| r.index >= offset && r.index < end);
            rows.extend(page);
        }
        Ok((rows, summary))
    }

    /// A shard's rows: read from its object once committed, else its runs as they stand.
    pub async fn rows(&self, shard: &super::store::ShardRow) -> Result<Vec<RunRow>, super::StoreError> {
        let mut rows = Vec::with_capacity(shard.count);
        for batch in self.batches(shard).await? {
            rows.extend(
                super::table::rows_of_batch(&batch)
                    .map_err(|e| super::StoreError::new(format!("a shard's table: {e}")))?,
            );
        }
        Ok(rows)
    }

    /// A shard's table as record batches ([`super::table`]'s columns).
    pub async fn batches(
        &self,
        shard: &super::store::ShardRow,
    ) -> Result<Vec<arrow_array::RecordBatch>, super::StoreError> {
        let failed = |e: ColumnarError| super::StoreError::new(format!("a shard's table: {e}"));
        if let Some((key, checksum)) = &shard.object {
            let bytes = self.results.get(key, checksum).await?;
            return tokio::task::spawn_blocking(move || columnar::parquet_batches(bytes))
                .await
                .map_err(|e| super::StoreError::new(format!("reading a shard: {e}")))?
                .map_err(failed);
        }
        let state = match shard.state.as_str() {
            "running" => RunState::Running,
            "skipped" => RunState::Cancelled,
            _ => RunState::Queued,
        };
        let values = self.values(shard).await?;
        let columns = &self.record.columns;
        let width = columns.width();
        let name = columns.base.get("name").and_then(|n| n.as_str());
        let message = (state == RunState::Cancelled).then_some(SKIPPED);
        let (pointers, column_of) = table_columns(columns);
        let mut table = columnar::RunTable::new(pointers);
        for k in 0..shard.count {
            let row = &values[k * width..(k + 1) * width];
            let parameters: Vec<Option<f64>> = table_values(columns, &column_of, row).collect();
            table.push(shard.first + k, name, &parameters, state.as_str(), message, None);
        }
        Ok(vec![table.finish()])
    }
}

impl StudyView {
    /// A shard's runs' values, as stored.
    async fn values(&self, shard: &super::store::ShardRow) -> Result<Vec<f64>, super::StoreError> {
        let shards = self.store.shards().expect("a store of studies");
        Ok(values_of(&shards.shard_values(self.job, shard.shard).await?))
    }

    /// Run `index`'s spec, as its shard ran it (from its stored values); None beyond the last run.
    pub async fn spec_of(
        &self,
        index: usize,
    ) -> Result<Option<crate::spec::SimulationSpec>, super::StoreError> {
        let Some(shard) = self.shards.iter().find(|s| s.first <= index && index < s.first + s.count) else {
            return Ok(None);
        };
        let columns = &self.record.columns;
        let width = columns.width();
        let k = index - shard.first;
        let row = self.values(shard).await?[k * width..(k + 1) * width].to_vec();
        columns.specs().and_then(|mut s| s.spec(&row)).map(Some).map_err(super::StoreError::new)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sketches merged over shards against the exact order statistics of 10^5 values spread
    /// over five decades: median and p95 within the stated relative error, the rest exact.
    #[test]
    fn merged_sketches_give_quantiles_within_their_stated_bound_on_a_hundred_thousand_runs() {
        let n = 100_000usize;
        // A skewed spread (log-uniform over 1e-3..1e2), in a scrambled order.
        let value = |k: usize| 10f64.powf(-3.0 + 5.0 * ((k * 7919) % n) as f64 / n as f64);
        let mut merged: Option<MetricStats> = None;
        for shard in 0..20 {
            let mut stats: Option<MetricStats> = None;
            for k in (shard * n / 20)..((shard + 1) * n / 20) {
                match &mut stats {
                    Some(s) => s.add(k, value(k)),
                    None => stats = Some(MetricStats::new(k, value(k))),
                }
            }
            match (&mut merged, stats) {
                (Some(m), Some(s)) => m.merge(&s),
                (None, s) => merged = s,
                _ => {}
            }
        }
        let sketched = merged.unwrap().summary();
        let exact = Summary::of_values(&(0..n).map(|k| (k, value(k))).collect::<Vec<_>>()).unwrap();
        assert_eq!((sketched.best_run, sketched.worst_run), (exact.best_run, exact.worst_run));
        assert_eq!((sketched.best, sketched.max), (exact.best, exact.max));
        assert!((sketched.mean - exact.mean).abs() <= 1e-9 * exact.mean);
        for (got, want) in [(sketched.median, exact.median), (sketched.p95, exact.p95)] {
            assert!((got - want).abs() <= SKETCH_RELATIVE_ERROR * want, "{got} against {want}");
        }
    }

    #[test]
    fn shards_hold_tens_of_seconds_of_work_and_a_study_has_enough_of_them() {
        assert_eq!(shard_runs(1_000_000, 1e-4), MAX_SHARD_RUNS);
        assert_eq!(shard_runs(100_000, 1e-4), MAX_SHARD_RUNS.min(100_000usize.div_ceil(MIN_SHARDS)));
        assert_eq!(shard_runs(1_000_000, 1.0), 10, "ten seconds of one-second runs");
        assert_eq!(shard_runs(5, 1e-4), 1);
        let values = crate::sweep::StudyValues {
            columns: StudyColumns {
                base: serde_json::json!({}),
                columns: vec![vec!["/a".into()]],
                bases: Vec::new(),
            },
            values: (0..100).map(f64::from).collect(),
            count: 100,
        };
        let (record, shards) = plan_shards(values, SeriesPlan::default(), 1e-4);
        let per = 100usize.div_ceil(MIN_SHARDS);
        assert_eq!(record.shard_runs, per);
        assert_eq!(shards.iter().map(|s| s.count).sum::<usize>(), 100);
        assert_eq!(values_of(&shards[1].values), (per..2 * per).map(|k| k as f64).collect::<Vec<_>>());
    }
}
