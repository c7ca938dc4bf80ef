//! The `TLR1` encoding of a result that both job stores keep (see [`MAGIC`]).
//! Depends on the result type only.

/// How a result is stored: `TLR1`, the length of a JSON header (the result
/// without its series, and the series' names and column counts), the header,
/// then every column of f64 samples (t first) in little-endian bytes,
/// each XORed with the sample before it, byte-shuffled (all first bytes, then
/// all second bytes, ...) and compressed
/// with zstd. Shuffling groups the slowly varying sign, exponent and high
/// mantissa bytes of smooth signals; zstd runs at level -1 (fast), because the
/// low mantissa bytes are noise that no level compresses. Encoding JSON and
/// compressing it instead costs over 20 times as much (docs/performance.md).
const MAGIC: &[u8; 4] = b"TLR1";

#[derive(serde::Serialize, serde::Deserialize)]
struct Header {
    result: crate::sim::SimulationResult,
    samples: usize,
    series: Vec<(crate::spec::SeriesName, usize)>,
}

/// Encodes a result for storage (see [`MAGIC`]).
pub fn encode_result(result: &crate::sim::SimulationResult) -> Vec<u8> {
    let present = result.series.present();
    let samples = result.series.t.len();
    let header = Header {
        result: crate::sim::SimulationResult { series: Default::default(), ..result.clone() },
        samples,
        series: present.iter().map(|(name, cols)| (*name, cols.len())).collect(),
    };
    let columns: Vec<&Vec<f64>> =
        std::iter::once(&result.series.t).chain(present.into_iter().flat_map(|(_, c)| c)).collect();
    let values = columns.len() * samples;
    let mut shuffled = vec![0u8; values * 8];
    for (c, column) in columns.iter().enumerate() {
        let mut previous = 0u64;
        for (k, x) in column.iter().enumerate() {
            // XOR with the previous sample: smooth signals share sign, exponent
            // and leading mantissa bits, which become zero bytes.
            let bits = x.to_bits();
            for (b, byte) in (bits ^ previous).to_le_bytes().into_iter().enumerate() {
                shuffled[b * values + c * samples + k] = byte;
            }
            previous = bits;
        }
    }
    let header = serde_json::to_vec(&header).expect("results serialise");
    let mut out = Vec::with_capacity(8 + header.len() + values * 4);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(&header);
    out.extend_from_slice(&zstd::bulk::compress(&shuffled, -1).expect("compressing in memory cannot fail"));
    out
}

/// The inverse of [`encode_result`].
pub fn decode_result(blob: &[u8]) -> Result<crate::sim::SimulationResult, String> {
    let bad = |what: &str| format!("a stored result: {what}");
    if blob.len() < 8 || &blob[..4] != MAGIC {
        return Err(bad("not in the TLR1 format"));
    }
    let len = u32::from_le_bytes(blob[4..8].try_into().expect("four bytes")) as usize;
    let header: Header = serde_json::from_slice(blob.get(8..8 + len).ok_or_else(|| bad("truncated header"))?)
        .map_err(|e| bad(&format!("its header: {e}")))?;
    let n_columns = 1 + header.series.iter().map(|(_, c)| c).sum::<usize>();
    let values = n_columns * header.samples;
    let shuffled = zstd::bulk::decompress(&blob[8 + len..], values * 8).map_err(|e| bad(&format!("{e}")))?;
    if shuffled.len() != values * 8 {
        return Err(bad("wrong number of samples"));
    }
    let column = |c: usize| -> Vec<f64> {
        let mut previous = 0u64;
        (0..header.samples)
            .map(|k| {
                previous ^= u64::from_le_bytes(std::array::from_fn(|b| {
                    shuffled[b * values + c * header.samples + k]
                }));
                f64::from_bits(previous)
            })
            .collect()
    };
    let mut result = header.result;
    result.series.t = column(0);
    let mut next = 1;
    for (name, count) in header.series {
        result.series.set(name, (next..next + count).map(column).collect());
        next += count;
    }
    Ok(result)
}
