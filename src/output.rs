//! Encodings of a [`SimulationResult`] other than JSON.

use crate::sim::{Series, SimulationResult};
use crate::spec::SeriesName;

/// The recorded series as CSV: a header `t,q_1,q_2,...` then one row per sample.
/// Per-joint series become one column per joint (1-based); the metrics are not included.
pub fn series_csv(result: &SimulationResult) -> String {
    let columns = columns(&result.series);
    let mut w = csv::Writer::from_writer(Vec::with_capacity(result.series.t.len() * columns.len() * 12));
    let header: Vec<&str> =
        std::iter::once("t").chain(columns.iter().map(|(name, _)| name.as_str())).collect();
    w.write_record(&header).expect("writing to memory");
    let mut row: Vec<String> = Vec::with_capacity(header.len());
    for (k, t) in result.series.t.iter().enumerate() {
        row.clear();
        row.push(t.to_string());
        row.extend(columns.iter().map(|(_, col)| col[k].to_string()));
        w.write_record(&row).expect("writing to memory");
    }
    String::from_utf8(w.into_inner().expect("flushing to memory")).expect("CSV of numbers is UTF-8")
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
