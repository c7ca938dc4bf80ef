//! Columnar encodings (Apache Arrow IPC stream and Parquet) of a run's series,
//! a job's run table and a job's recorded series, for pandas, polars and pyarrow.
//!
//! - [`series_batch`]: one row per sample, columns `t` then `NAME_J` as in the CSV.
//! - [`RunTable`]: a run table built in batches, one row per run and joint: `run`, `name`, one
//!   column per parameter pointer, `state`, `message`, `joint` (from 1), then one column per
//!   metric (a settling time never reached is null, not infinity); `jobs::table` fills it
//!   from a job's rows and reads rows back from it.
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
use parquet::schema::types::ColumnPath;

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

/// A run table built run by run, in batches (a job's run table, `jobs::table`'s columns: `run`, `name`, one column
/// per parameter pointer, `state`, `message`, `joint`, one column per metric). A study's shard
/// writes one batch every few thousand runs, so that its table is never all in memory as rows.
pub struct RunTable {
    pointers: Vec<String>,
    schema: SchemaRef,
    run: UInt64Builder,
    name: StringBuilder,
    parameters: Vec<Float64Builder>,
    state: StringBuilder,
    message: StringBuilder,
    joint: UInt32Builder,
    metrics: Vec<Float64Builder>,
    runs: usize,
}

impl RunTable {
    /// An empty table with these parameter columns.
    pub fn new(pointers: Vec<String>) -> Self {
        let mut fields =
            vec![Field::new("run", DataType::UInt64, false), Field::new("name", DataType::Utf8, true)];
        fields.extend(pointers.iter().map(|p| Field::new(p, DataType::Float64, true)));
        fields.extend([
            Field::new("state", DataType::Utf8, false),
            Field::new("message", DataType::Utf8, true),
            Field::new("joint", DataType::UInt32, true),
        ]);
        fields.extend(Metrics::NAMES.iter().map(|m| Field::new(*m, DataType::Float64, true)));
        Self {
            parameters: pointers.iter().map(|_| Float64Builder::new()).collect(),
            pointers,
            schema: Arc::new(Schema::new(fields)),
            run: UInt64Builder::new(),
            name: StringBuilder::new(),
            state: StringBuilder::new(),
            message: StringBuilder::new(),
            joint: UInt32Builder::new(),
            metrics: Metrics::NAMES.iter().map(|_| Float64Builder::new()).collect(),
            runs: 0,
        }
    }

    /// Its parameter columns' pointers.
    pub fn pointers(&self) -> &[String] {
        &self.pointers
    }

    /// Its schema.
    pub fn schema(&self) -> SchemaRef {
        Arc::clone(&self.schema)
    }

    /// Runs pushed since the last batch.
    pub fn runs(&self) -> usize {
        self.runs
    }

    /// Appends a run: one row per joint of its metrics (one row without metrics); `values` has
    /// one entry per parameter column.
    pub fn push(
        &mut self,
        index: usize,
        name: Option<&str>,
        values: &[Option<f64>],
        state: &str,
        message: Option<&str>,
        metrics: Option<&Metrics>,
    ) {
        let joints = metrics.map_or(0, |m| m.rms_error.len());
        for j in 0..joints.max(1) {
            self.run.append_value(index as u64);
            self.name.append_option(name);
            for (builder, value) in self.parameters.iter_mut().zip(values) {
                builder.append_option(*value);
            }
            self.state.append_value(state);
            self.message.append_option(message);
            match metrics {
                Some(m) if joints > 0 => {
                    self.joint.append_value(j as u32 + 1);
                    for (builder, metric) in self.metrics.iter_mut().zip(Metrics::NAMES) {
                        builder.append_option(metric_value(m, metric, j));
                    }
                }
                _ => {
                    self.joint.append_null();
                    self.metrics.iter_mut().for_each(|b| b.append_null());
                }
            }
        }
        self.runs += 1;
    }

    /// The runs pushed since the last batch, as one batch; the table is empty again.
    pub fn finish(&mut self) -> RecordBatch {
        let mut columns: Vec<ArrayRef> = vec![Arc::new(self.run.finish()), Arc::new(self.name.finish())];
        columns.extend(self.parameters.iter_mut().map(|b| Arc::new(b.finish()) as ArrayRef));
        columns.extend([
            Arc::new(self.state.finish()) as ArrayRef,
            Arc::new(self.message.finish()),
            Arc::new(self.joint.finish()),
        ]);
        columns.extend(self.metrics.iter_mut().map(|b| Arc::new(b.finish()) as ArrayRef));
        self.runs = 0;
        RecordBatch::try_new(self.schema(), columns).expect("run table columns have one length")
    }
}

/// One metric of one joint; a settling time never reached is None.
fn metric_value(m: &Metrics, metric: &str, joint: usize) -> Option<f64> {
    if metric == "settling_time" {
        return m.settling_time.get(joint).copied().flatten();
    }
    m.at(metric, joint)
}

/// Reads every batch of a Parquet file held in memory, a row group a batch (up to 64 Ki rows:
/// written again, a file keeps its row groups rather than becoming one per 1024 rows).
pub fn parquet_batches(bytes: bytes::Bytes) -> Result<Vec<RecordBatch>, ColumnarError> {
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(bytes)?
        .with_batch_size(1 << 16)
        .build()?;
    Ok(reader.collect::<Result<Vec<_>, ArrowError>>()?)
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
                // Dictionaries for the columns that repeat (names, states, messages, joint and
                // sample numbers), not for floats, whose dictionary a shard's values overflow
                // at once: building it first cost 0.5% of a study's worker time.
                let repeated = |t: &DataType| matches!(t, DataType::Utf8 | DataType::UInt32);
                let properties = schema
                    .fields()
                    .iter()
                    .filter(|f| repeated(f.data_type()))
                    .fold(WriterProperties::builder().set_dictionary_enabled(false), |b, f| {
                        b.set_column_dictionary_enabled(ColumnPath::from(f.name().as_str()), true)
                    })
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

    /// Appends a batch already in the long format (a study's kept series, read back).
    pub fn write_batch(&mut self, batch: &RecordBatch) -> Result<(), ColumnarError> {
        self.writer.write(batch)
    }

    /// Ends the file and returns the sink.
    pub fn finish(self) -> Result<W, ColumnarError> {
        self.writer.finish()
    }
}
