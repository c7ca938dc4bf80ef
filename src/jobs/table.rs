//! A job's run table as Arrow record batches, and back: one row per run and joint (`run`,
//! `name`, one column per parameter pointer, `state`, `message`, `joint` from 1, one column per
//! metric), built with [`columnar::RunTable`]. What `GET /v1/jobs/{id}` answers as Arrow or
//! Parquet, what `torquelab sweep --parquet` writes, and what a study's shard objects hold.

use arrow_array::{Float64Array, RecordBatch};

use super::{RunRow, RunState};
use crate::columnar::{ColumnarError, RunTable};
use crate::sim::Metrics;

/// A job's run table, one row per run and joint (a run without metrics has one
/// row, its joint and metrics null).
pub fn runs_batch(rows: &[RunRow]) -> RecordBatch {
    let mut pointers: Vec<String> = Vec::new();
    for p in rows.iter().flat_map(|r| &r.parameters) {
        if !pointers.contains(&p.pointer) {
            pointers.push(p.pointer.clone());
        }
    }
    let mut table = RunTable::new(pointers);
    let mut values = Vec::new();
    for r in rows {
        values.clear();
        values.extend(
            table
                .pointers()
                .iter()
                .map(|pointer| r.parameters.iter().find(|p| p.pointer == *pointer).map(|p| p.value)),
        );
        table.push(
            r.index,
            r.name.as_deref(),
            &values,
            r.state.as_str(),
            r.message.as_deref(),
            r.metrics.as_ref(),
        );
    }
    table.finish()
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
        let state = RunState::parse(states.value(i)).ok_or_else(|| bad("state"))?;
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
