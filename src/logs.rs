//! Robot logs read from files for identification: CSV (a header row of column names, one row
//! per sample; a run's `--format csv` output is one) or Parquet (numeric columns), into the
//! named columns [`crate::identify::Log::from_columns`] checks. A cell that is not a number
//! is named by column and row.

use arrow_array::{Array, Float32Array, Float64Array, Int32Array, Int64Array};

use crate::identify::Problem;

/// Named columns of numbers.
pub type Columns = Vec<(String, Vec<f64>)>;

/// At most this many cells that are not numbers are named (the first ones).
const CELLS_NAMED: usize = 10;

/// The columns of a log file's bytes: Parquet when they start with its magic, else CSV.
pub fn read(bytes: &[u8]) -> Result<Columns, Vec<Problem>> {
    if bytes.starts_with(b"PAR1") { parquet(bytes) } else { csv(bytes) }
}

/// The columns of CSV text.
pub fn csv(bytes: &[u8]) -> Result<Columns, Vec<Problem>> {
    let mut reader = ::csv::ReaderBuilder::new().trim(::csv::Trim::All).from_reader(bytes);
    let headers =
        reader.headers().map_err(|e| vec![Problem::log(format!("has no readable header row: {e}"))])?.clone();
    let mut columns: Columns = headers.iter().map(|h| (h.to_string(), Vec::new())).collect();
    let mut problems = Vec::new();
    for (row, record) in reader.records().enumerate() {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                problems.push(Problem::log(format!("row {row} (line {}) is not CSV: {e}", row + 2)));
                break;
            }
        };
        for (c, field) in record.iter().enumerate() {
            let value = field.parse::<f64>().unwrap_or_else(|_| {
                if problems.len() < CELLS_NAMED {
                    problems.push(Problem::cell(&columns[c].0, row, format!("is {field:?}, not a number")));
                }
                f64::NAN
            });
            columns[c].1.push(value);
        }
    }
    if problems.is_empty() { Ok(columns) } else { Err(problems) }
}

/// The numeric columns of a Parquet file (integers and floats; other columns are skipped).
pub fn parquet(bytes: &[u8]) -> Result<Columns, Vec<Problem>> {
    let unreadable = |e: crate::columnar::ColumnarError| {
        vec![Problem::log(format!("is not a readable Parquet file: {e}"))]
    };
    let batches =
        crate::columnar::parquet_batches(bytes::Bytes::copy_from_slice(bytes)).map_err(unreadable)?;
    let Some(first) = batches.first() else { return Ok(Vec::new()) };
    let schema = first.schema();
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    let mut columns: Columns = Vec::new();
    for (c, field) in schema.fields().iter().enumerate() {
        let mut values = Vec::new();
        for batch in &batches {
            let column = batch.column(c);
            let any = column.as_any();
            let read: Option<Vec<f64>> = if let Some(a) = any.downcast_ref::<Float64Array>() {
                Some((0..a.len()).map(|i| if a.is_null(i) { f64::NAN } else { a.value(i) }).collect())
            } else if let Some(a) = any.downcast_ref::<Float32Array>() {
                Some(
                    (0..a.len())
                        .map(|i| if a.is_null(i) { f64::NAN } else { f64::from(a.value(i)) })
                        .collect(),
                )
            } else if let Some(a) = any.downcast_ref::<Int64Array>() {
                Some((0..a.len()).map(|i| if a.is_null(i) { f64::NAN } else { a.value(i) as f64 }).collect())
            } else {
                any.downcast_ref::<Int32Array>().map(|a| {
                    (0..a.len())
                        .map(|i| if a.is_null(i) { f64::NAN } else { f64::from(a.value(i)) })
                        .collect()
                })
            };
            match read {
                Some(v) => values.extend(v),
                None => {
                    values.clear();
                    break;
                }
            }
        }
        if values.len() == rows {
            columns.push((field.name().clone(), values));
        }
    }
    Ok(columns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_that_is_not_a_number_is_named_by_column_and_row() {
        let e = csv(b"t,q_1,tau_1\n0,0,0\n0.1,abc,1\n").unwrap_err();
        assert_eq!(e[0].to_string(), "column q_1, row 1 (line 3 of a CSV file) is \"abc\", not a number");
    }

    #[test]
    fn csv_and_parquet_give_the_same_columns() {
        let c = csv(b"t,q_1,tau_1\n0,0.5,1\n0.1,0.25,-2\n").unwrap();
        assert_eq!(c[1], ("q_1".to_string(), vec![0.5, 0.25]));
        use std::sync::Arc;
        let schema = Arc::new(arrow_schema::Schema::new(
            c.iter()
                .map(|(n, _)| arrow_schema::Field::new(n, arrow_schema::DataType::Float64, false))
                .collect::<Vec<_>>(),
        ));
        let arrays: Vec<arrow_array::ArrayRef> =
            c.iter().map(|(_, v)| Arc::new(Float64Array::from(v.clone())) as arrow_array::ArrayRef).collect();
        let batch = arrow_array::RecordBatch::try_new(schema, arrays).unwrap();
        let bytes = crate::columnar::encode(&batch, crate::columnar::Columnar::Parquet).unwrap();
        assert_eq!(read(&bytes).unwrap(), c);
    }
}
