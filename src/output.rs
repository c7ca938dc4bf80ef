//! Encodings of a [`SimulationResult`] other than JSON.

use crate::sim::{Series, SimulationResult};
use crate::spec::SeriesName;

/// The recorded series as CSV: a header `t,q_1,q_2,...` then one row per sample.
/// Per-joint series become one column per joint (1-based); the metrics are not included.
/// Numbers are written in their shortest round-trip form (ryu). Column names need
/// no quoting, so rows are written directly rather than through a CSV writer.
pub fn series_csv(result: &SimulationResult) -> String {
    let columns = columns(&result.series);
    let rows = result.series.t.len();
    let mut out = String::with_capacity((rows + 1) * (columns.len() + 1) * 20);
    out.push('t');
    for (name, _) in &columns {
        out.push(',');
        out.push_str(name);
    }
    out.push('\n');
    let mut number = ryu::Buffer::new();
    for (k, t) in result.series.t.iter().enumerate() {
        out.push_str(number.format(*t));
        for (_, col) in &columns {
            out.push(',');
            out.push_str(number.format(col[k]));
        }
        out.push('\n');
    }
    out
}

/// A job's run table as CSV: run, each parameter's value (one column per
/// pointer), state, message, then `METRIC_J` for every metric and joint (1-based).
pub fn runs_csv(rows: &[crate::jobs::RunRow]) -> Result<String, csv::Error> {
    let layout = RunsCsv::of_rows(rows);
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(layout.header())?;
    layout.write(&mut w, rows)?;
    let bytes = w.into_inner().map_err(|e| e.into_error())?;
    Ok(String::from_utf8(bytes).expect("CSV of UTF-8 fields is UTF-8"))
}

/// The columns of a run table as CSV: `run`, a column per parameter pointer, `state`,
/// `message`, then `METRIC_J` per metric and joint (from 1).
pub struct RunsCsv {
    pointers: Vec<String>,
    joints: usize,
}

impl RunsCsv {
    /// The columns of these rows: every parameter any run set, in order of first use (a tune's
    /// Monte Carlo members set parameters its scenarios do not), empty where a run did not set
    /// it; the joints of the first run with metrics.
    pub fn of_rows(rows: &[crate::jobs::RunRow]) -> Self {
        let mut pointers: Vec<String> = Vec::new();
        for p in rows.iter().flat_map(|r| &r.parameters) {
            if !pointers.contains(&p.pointer) {
                pointers.push(p.pointer.clone());
            }
        }
        let joints = rows.iter().find_map(|r| r.metrics.as_ref().map(|m| m.rms_error.len())).unwrap_or(0);
        RunsCsv { pointers, joints }
    }

    /// The columns of a table whose every run sets `pointers` on an arm of `joints` joints (a
    /// study's, written shard by shard).
    pub fn new(pointers: Vec<String>, joints: usize) -> Self {
        RunsCsv { pointers, joints }
    }

    /// The header record.
    pub fn header(&self) -> Vec<String> {
        let mut header: Vec<String> = vec!["run".into()];
        header.extend(self.pointers.iter().cloned());
        header.extend(["state".into(), "message".into()]);
        for name in crate::sim::Metrics::NAMES {
            header.extend((1..=self.joints).map(|j| format!("{name}_{j}")));
        }
        header
    }

    /// Writes `rows`' records (no header).
    pub fn write<W: std::io::Write>(
        &self,
        w: &mut csv::Writer<W>,
        rows: &[crate::jobs::RunRow],
    ) -> csv::Result<()> {
        for r in rows {
            let mut record = vec![r.index.to_string()];
            record.extend(self.pointers.iter().map(|pointer| {
                r.parameters
                    .iter()
                    .find(|p| &p.pointer == pointer)
                    .map_or(String::new(), |p| p.value.to_string())
            }));
            record.extend([r.state.as_str().to_string(), r.message.clone().unwrap_or_default()]);
            for name in crate::sim::Metrics::NAMES {
                let values = r.metrics.as_ref().and_then(|m| m.by_name(name)).unwrap_or_default();
                record
                    .extend((0..self.joints).map(|j| values.get(j).map_or(String::new(), |v| v.to_string())));
            }
            w.write_record(&record)?;
        }
        Ok(())
    }
}

fn columns(series: &Series) -> Vec<(String, &Vec<f64>)> {
    let mut out = Vec::new();
    for name in SeriesName::ALL {
        if let Some(joints) = series.joint(name) {
            for (j, col) in joints.iter().enumerate() {
                out.push((format!("{}_{}", name.key(), j + 1), col));
            }
        } else if let Some(col) = series.scalar(name) {
            out.push((name.key().to_string(), col));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn csv_numbers_read_back_exactly() {
        let mut spec = crate::presets::find("paper-case-2").unwrap().spec;
        spec.simulation.t_end = 1.0;
        let r = crate::sim::simulate(&spec, &crate::spec::Limits::default()).unwrap();
        let csv = super::series_csv(&r);
        let mut reader = csv::Reader::from_reader(csv.as_bytes());
        let headers = reader.headers().unwrap().clone();
        let q1 = headers.iter().position(|h| h == "q_1").unwrap();
        for (k, row) in reader.records().enumerate() {
            let row = row.unwrap();
            assert_eq!(row[0].parse::<f64>().unwrap(), r.series.t[k]);
            assert_eq!(row[q1].parse::<f64>().unwrap(), r.series.q.as_ref().unwrap()[0][k]);
        }
    }
}
