//! Columnar encodings (Apache Arrow IPC stream and Parquet) of a run's series,
//! a job's run table and a job's recorded series, for pandas, polars and pyarrow.
//!
//! - [`series_batch`]: one row per sample, columns `t` then `NAME_J` as in the CSV.
//! - [`runs_batch`]: one row per run and joint: `run`, `name`, one column per
//!   parameter pointer, `state`, `message`, `joint` (from 1), then one column per
//!   metric (a settling time never reached is null, not infinity).
//! - [`LongSeries`]: one row per run, series, column and sample (`run`, `series`,
//!   `index`, `t`, `value`), written run by run so that a job of any size is
//!   streamed through one run's result at a time.

use std::io::Write;
use std::sync::Arc;

use arrow_array::builder::{Float64Builder, StringBuilder, UInt32Builder, UInt64Builder};
use arrow_array::{ArrayRef, Float64Array, RecordBatch};
use arrow_schema::{ArrowError, DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::errors::ParquetError;
use parquet::file::properties::WriterProperties;

use crate::jobs::RunRow;
use crate::sim::{Metrics, SimulationResult};

/// Media type of the Arrow IPC stream format.
pub const ARROW_STREAM: &str = "application/vnd.apache.arrow.stream";
/// Media type of Parquet.
pub const PARQUET: &str = "application/vnd.apache.parquet";

/// A columnar file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Columnar {
    /// Arrow IPC stream.
    Arrow,
    /// Parquet (zstd-compressed columns).
    Parquet,
}

impl Columnar {
    /// The format's media type.
    pub fn media_type(self) -> &'static str {
        match self {
            Columnar::Arrow => ARROW_STREAM,
            Columnar::Parquet => PARQUET,
        }
    }
}

/// Why writing a columnar file failed.
#[derive(Debug, thiserror::Error)]
pub enum ColumnarError {
    #[error(transparent)]
    Arrow(#[from] ArrowError),
    #[error(transparent)]
    Parquet(#[from] ParquetError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// What was to be written could not be read.
    #[error("{0}")]
    Source(String),
}

/// A run's recorded series: `t`, then `NAME_J` per joint (or `NAME` for a
/// scalar series), the columns of [`crate::output::series_csv`].
pub fn series_batch(result: &SimulationResult) -> RecordBatch {
    let mut fields = vec![Field::new("t", DataType::Float64, false)];
    let mut columns: Vec<ArrayRef> = vec![Arc::new(Float64Array::from(result.series.t.clone()))];
    for (name, cols) in result.series.present() {
        for (j, col) in cols.iter().enumerate() {
            let column =
                if name.scalar() { name.key().to_string() } else { format!("{}_{}", name.key(), j + 1) };
            fields.push(Field::new(column, DataType::Float64, false));
            columns.push(Arc::new(Float64Array::from((*col).clone())));
        }
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).expect("series columns have one length")
}

/// A job's run table, one row per run and joint (a run without metrics has one
/// row, its joint and metrics null).
pub fn runs_batch(rows: &[RunRow]) -> RecordBatch {
    let mut pointers: Vec<&str> = Vec::new();
    for p in rows.iter().flat_map(|r| &r.parameters) {
        if !pointers.contains(&p.pointer.as_str()) {
            pointers.push(&p.pointer);
        }
    }
    let mut run = UInt64Builder::new();
    let mut name = StringBuilder::new();
    let mut parameters: Vec<Float64Builder> = pointers.iter().map(|_| Float64Builder::new()).collect();
    let mut state = StringBuilder::new();
    let mut message = StringBuilder::new();
    let mut joint = UInt32Builder::new();
    let mut metrics: Vec<Float64Builder> = Metrics::NAMES.iter().map(|_| Float64Builder::new()).collect();
    for r in rows {
        let joints = r.metrics.as_ref().map_or(0, |m| m.rms_error.len());
        for j in 0..joints.max(1) {
            run.append_value(r.index as u64);
            name.append_option(r.name.as_deref());
            for (builder, pointer) in parameters.iter_mut().zip(&pointers) {
                builder.append_option(r.parameters.iter().find(|p| p.pointer == *pointer).map(|p| p.value));
            }
            state.append_value(r.state.as_str());
            message.append_option(r.message.as_deref());
            match &r.metrics {
                Some(m) if joints > 0 => {
                    joint.append_value(j as u32 + 1);
                    for (builder, metric) in metrics.iter_mut().zip(Metrics::NAMES) {
                        builder.append_option(metric_value(m, metric, j));
                    }
                }
                _ => {
                    joint.append_null();
                    metrics.iter_mut().for_each(|b| b.append_null());
                }
            }
        }
    }
    let mut fields =
        vec![Field::new("run", DataType::UInt64, false), Field::new("name", DataType::Utf8, true)];
    fields.extend(pointers.iter().map(|p| Field::new(*p, DataType::Float64, true)));
    fields.extend([
        Field::new("state", DataType::Utf8, false),
        Field::new("message", DataType::Utf8, true),
        Field::new("joint", DataType::UInt32, true),
    ]);
    fields.extend(Metrics::NAMES.iter().map(|m| Field::new(*m, DataType::Float64, true)));
    let mut columns: Vec<ArrayRef> = vec![Arc::new(run.finish()), Arc::new(name.finish())];
    columns.extend(parameters.iter_mut().map(|b| Arc::new(b.finish()) as ArrayRef));
    columns.extend([
        Arc::new(state.finish()) as ArrayRef,
        Arc::new(message.finish()),
        Arc::new(joint.finish()),
    ]);
    columns.extend(metrics.iter_mut().map(|b| Arc::new(b.finish()) as ArrayRef));
    RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).expect("run table columns have one length")
}

/// The rows of a run table written by [`runs_batch`]: one per run, its joints' rows gathered
/// (what a page of a study's table is read back as).
pub fn rows_of_batch(batch: &RecordBatch) -> Result<Vec<RunRow>, ColumnarError> {
    use arrow_array::{Array, StringArray, UInt32Array, UInt64Array};
    let bad = |what: &str| ColumnarError::Source(format!("a run table without a proper {what} column"));
    let schema = batch.schema();
    let column = |name: &str| schema.index_of(name).map(|i| batch.column(i)).map_err(|_| bad(name));
    let runs = column("run")?.as_any().downcast_ref::<UInt64Array>().ok_or_else(|| bad("run"))?;
    let names = column("name")?.as_any().downcast_ref::<StringArray>().ok_or_else(|| bad("name"))?;
    let states = column("state")?.as_any().downcast_ref::<StringArray>().ok_or_else(|| bad("state"))?;
    let messages = column("message")?.as_any().downcast_ref::<StringArray>().ok_or_else(|| bad("message"))?;
    let joints = column("joint")?.as_any().downcast_ref::<UInt32Array>().ok_or_else(|| bad("joint"))?;
    let (first_parameter, state_at) = (2, schema.index_of("state").map_err(|_| bad("state"))?);
    let parameters: Vec<(&str, &Float64Array)> = (first_parameter..state_at)
        .map(|i| {
            let values =
                batch.column(i).as_any().downcast_ref::<Float64Array>().ok_or_else(|| bad("parameter"))?;
            Ok((schema.field(i).name().as_str(), values))
        })
        .collect::<Result<_, ColumnarError>>()?;
    let metrics: Vec<(&str, &Float64Array)> = Metrics::NAMES
        .iter()
        .map(|m| Ok((*m, column(m)?.as_any().downcast_ref::<Float64Array>().ok_or_else(|| bad(m))?)))
        .collect::<Result<_, ColumnarError>>()?;
    let value = |a: &Float64Array, i: usize| (!a.is_null(i)).then(|| a.value(i));
    let mut rows: Vec<RunRow> = Vec::new();
    let mut i = 0;
    while i < batch.num_rows() {
        let run = runs.value(i);
        let end = (i..batch.num_rows()).find(|&k| runs.value(k) != run).unwrap_or(batch.num_rows());
        let state = crate::jobs::RunState::parse(states.value(i)).ok_or_else(|| bad("state"))?;
        let metrics = (!joints.is_null(i)).then(|| {
            let of = |name: &str| -> Vec<Option<f64>> {
                let values = metrics.iter().find(|(m, _)| *m == name).map(|(_, v)| *v).expect("every metric");
                (i..end).map(|k| value(values, k)).collect()
            };
            // A null is a settling time never reached; other metrics are never null.
            let full = |name: &str| of(name).into_iter().map(|v| v.unwrap_or(f64::NAN)).collect::<Vec<f64>>();
            Metrics {
                rms_error: full("rms_error"),
                rms_error_tail: full("rms_error_tail"),
                max_abs_error: full("max_abs_error"),
                max_abs_error_tail: full("max_abs_error_tail"),
                iae: full("iae"),
                ise: full("ise"),
                itae: full("itae"),
                final_abs_error: full("final_abs_error"),
                settling_time: of("settling_time"),
                rms_torque: full("rms_torque"),
                max_abs_torque: full("max_abs_torque"),
                torque_variation: full("torque_variation"),
                control_energy: full("control_energy"),
            }
        });
        rows.push(RunRow {
            index: run as usize,
            parameters: parameters
                .iter()
                .filter_map(|(pointer, values)| {
                    value(values, i)
                        .map(|v| crate::sweep::ParameterValue { pointer: pointer.to_string(), value: v })
                })
                .collect(),
            name: (!names.is_null(i)).then(|| names.value(i).to_string()),
            state,
            message: (!messages.is_null(i)).then(|| messages.value(i).to_string()),
            metrics,
        });
        i = end;
    }
    Ok(rows)
}

/// Reads every batch of a Parquet file held in memory.
pub fn parquet_batches(bytes: bytes::Bytes) -> Result<Vec<RecordBatch>, ColumnarError> {
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(bytes)?.build()?;
    Ok(reader.collect::<Result<Vec<_>, ArrowError>>()?)
}

/// One metric of one joint; a settling time never reached is None.
fn metric_value(m: &Metrics, metric: &str, joint: usize) -> Option<f64> {
    if metric == "settling_time" {
        return m.settling_time.get(joint).copied().flatten();
    }
    m.by_name(metric).and_then(|v| v.get(joint).copied())
}

/// Encodes one batch as a whole file of the format.
pub fn encode(batch: &RecordBatch, format: Columnar) -> Result<Vec<u8>, ColumnarError> {
    let mut writer = BatchWriter::new(Vec::new(), batch.schema(), format)?;
    writer.write(batch)?;
    writer.finish()
}

/// Writes batches of one schema to a sink in either format, each batch
/// flushed as it is written (a Parquet row group, an Arrow record batch).
pub enum BatchWriter<W: Write + Send> {
    Arrow(arrow_ipc::writer::StreamWriter<W>),
    Parquet(ArrowWriter<W>),
}

impl<W: Write + Send> BatchWriter<W> {
    /// Starts a file (the schema is written first).
    pub fn new(sink: W, schema: SchemaRef, format: Columnar) -> Result<Self, ColumnarError> {
        Ok(match format {
            Columnar::Arrow => BatchWriter::Arrow(arrow_ipc::writer::StreamWriter::try_new(sink, &schema)?),
            Columnar::Parquet => {
                let properties = WriterProperties::builder()
                    .set_compression(Compression::ZSTD(ZstdLevel::try_new(1)?))
                    .build();
                BatchWriter::Parquet(ArrowWriter::try_new(sink, schema, Some(properties))?)
            }
        })
    }

    /// Writes a batch and pushes it to the sink.
    pub fn write(&mut self, batch: &RecordBatch) -> Result<(), ColumnarError> {
        match self {
            BatchWriter::Arrow(w) => {
                w.write(batch)?;
                w.flush()?;
            }
            BatchWriter::Parquet(w) => {
                w.write(batch)?;
                w.flush()?;
            }
        }
        Ok(())
    }

    /// Ends the file (Arrow's end-of-stream marker, Parquet's footer) and returns the sink.
    pub fn finish(self) -> Result<W, ColumnarError> {
        match self {
            BatchWriter::Arrow(mut w) => {
                w.finish()?;
                Ok(w.into_inner()?)
            }
            BatchWriter::Parquet(w) => Ok(w.into_inner()?),
        }
    }
}

/// A job's recorded series in long format, written one run at a time.
pub struct LongSeries<W: Write + Send> {
    writer: BatchWriter<W>,
}

impl<W: Write + Send> LongSeries<W> {
    /// The long format's schema: `run`, `series` (its JSON name), `index` (the
    /// joint from 1, or the model parameter for `theta_hat`; null for a scalar
    /// series), `t` (s) and `value`.
    pub fn schema() -> SchemaRef {
        Arc::new(Schema::new(vec![
            Field::new("run", DataType::UInt64, false),
            Field::new("series", DataType::Utf8, false),
            Field::new("index", DataType::UInt32, true),
            Field::new("t", DataType::Float64, false),
            Field::new("value", DataType::Float64, false),
        ]))
    }

    /// Starts the file.
    pub fn new(sink: W, format: Columnar) -> Result<Self, ColumnarError> {
        Ok(LongSeries { writer: BatchWriter::new(sink, Self::schema(), format)? })
    }

    /// Appends one run's series (one batch; nothing when it recorded none).
    pub fn push(&mut self, run: usize, result: &SimulationResult) -> Result<(), ColumnarError> {
        let t = &result.series.t;
        let present = result.series.present();
        let rows: usize = present.iter().map(|(_, cols)| cols.len() * t.len()).sum();
        if rows == 0 {
            return Ok(());
        }
        let mut series = StringBuilder::with_capacity(rows, rows * 4);
        let mut index = UInt32Builder::with_capacity(rows);
        let mut times = Float64Builder::with_capacity(rows);
        let mut values = Float64Builder::with_capacity(rows);
        for (name, cols) in &present {
            for (j, col) in cols.iter().enumerate() {
                for (time, value) in t.iter().zip(col.iter()) {
                    series.append_value(name.key());
                    if name.scalar() {
                        index.append_null();
                    } else {
                        index.append_value(j as u32 + 1);
                    }
                    times.append_value(*time);
                    values.append_value(*value);
                }
            }
        }
        let columns: Vec<ArrayRef> = vec![
            Arc::new(arrow_array::UInt64Array::from(vec![run as u64; rows])),
            Arc::new(series.finish()),
            Arc::new(index.finish()),
            Arc::new(times.finish()),
            Arc::new(values.finish()),
        ];
        self.writer.write(&RecordBatch::try_new(Self::schema(), columns)?)
    }

    /// Ends the file and returns the sink.
    pub fn finish(self) -> Result<W, ColumnarError> {
        self.writer.finish()
    }
}
