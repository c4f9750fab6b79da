//! Decoding the io payloads without allocating per message, and encoding them: the
//! one-sample JSON form without serde's per-field overhead, and the batched forms (for
//! load generators and plants that opt in).
//!
//! Three payloads are accepted on `<prefix>/<plant>/io`; the form is recognised from the
//! payload itself (the zenoh encoding is informational):
//!
//! | form | zenoh encoding | payload |
//! |---|---|---|
//! | one sample (the default) | `application/json` | `{"schema": 1, "k": u64, "t": f64, "u": [m], "y": [l]}` ([`crate::message::IoSample`]) |
//! | JSON batch | `application/json` | `{"schema": 1, "k0": u64, "u": [[m]; n], "y": [[l]; n]}`: samples k0 … k0+n−1 |
//! | binary batch, version 1 | `application/octet-stream;markov-fdi/io/1` | the little-endian layout below |
//!
//! Binary batch, version 1 (all integers and floats little-endian):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `MFIO` (bytes 0x4D 0x46 0x49 0x4F) |
//! | 4 | 1 | version = 1 |
//! | 5 | 1 | flags = 0 (reserved) |
//! | 6 | 2 | m (u16): inputs per sample |
//! | 8 | 2 | l (u16): outputs per sample |
//! | 10 | 2 | reserved = 0 |
//! | 12 | 4 | n (u32): samples, 1 ≤ n ≤ [`MAX_BATCH`] |
//! | 16 | 8 | k0 (u64): index of the first sample |
//! | 24 | 8·n·(m+l) | f64 values, sample by sample: u₁..u_m, y₁..y_l |
//!
//! The length must be exactly 24 + 8·n·(m+l). A batch carries no time stamps (the
//! diagnoser does not use them). `schema` may be left out of the JSON forms (the
//! current version); any other version than [`crate::message::SCHEMA_VERSION`] is
//! malformed, with the reason. Anything else — bad JSON, unknown or missing fields,
//! `k` and `k0` together, u and y of different lengths, a wrong magic, version or
//! length — is malformed; m or l different from the plant's is a dimension error of
//! every sample of the message.

use std::fmt;

use serde::Deserializer;
use serde::de::{self, DeserializeSeed, Error as _, MapAccess, SeqAccess, Visitor};

/// Largest number of samples in one batch message.
pub const MAX_BATCH: usize = 65_536;

/// Magic bytes of the binary batch.
pub const BINARY_MAGIC: [u8; 4] = *b"MFIO";
/// Version of the binary batch layout.
pub const BINARY_VERSION: u8 = 1;
/// Size of the binary batch header.
pub const BINARY_HEADER: usize = 24;
/// The zenoh encoding of a binary batch (`application/octet-stream` with this schema).
pub const BINARY_SCHEMA: &str = "markov-fdi/io/1";

/// The zenoh encoding of a binary batch.
pub fn binary_encoding() -> zenoh::bytes::Encoding {
    zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(BINARY_SCHEMA)
}

/// Which form a message had (the estimates answer in the same form: one Estimate
/// object for a one-sample message, a JSON array of Estimates for a batch).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Form {
    /// `{"k", "t", "u", "y"}`.
    Sample,
    /// `{"k0", "u": [[..]], "y": [[..]]}`.
    JsonBatch,
    /// The binary layout.
    Binary,
}

/// Why a payload could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Not a valid payload of any form (the message counts as one malformed sample).
    #[error("malformed io payload: {0}")]
    Malformed(String),
    /// A binary batch whose m or l is not the plant's (every sample is a dimension error).
    #[error(
        "binary batch of {n} samples has m = {m}, l = {l}; the plant has m = {want_m}, l = {want_l}"
    )]
    Dimension {
        /// Samples in the message.
        n: usize,
        /// m in the header.
        m: usize,
        /// l in the header.
        l: usize,
        /// The plant's m.
        want_m: usize,
        /// The plant's l.
        want_l: usize,
    },
}

/// A decoded message: `len()` samples with consecutive k from `k0`; sample i's inputs
/// and outputs are `u(i)` and `y(i)` (their lengths are what the message gave; the
/// estimator checks them).
#[derive(Debug, Default)]
pub struct IoDecoder {
    form: Option<Form>,
    k0: u64,
    /// Flat values of u, and the end offset of each row.
    u: Vec<f64>,
    u_ends: Vec<usize>,
    y: Vec<f64>,
    y_ends: Vec<usize>,
}

impl IoDecoder {
    /// A decoder (its buffers grow to the largest message seen and are reused).
    pub fn new() -> Self {
        Self::default()
    }

    /// Decode `payload` for a plant with `m` inputs and `l` outputs.
    ///
    /// # Errors
    /// [`WireError`]; the decoder then holds no samples.
    pub fn decode(&mut self, payload: &[u8], m: usize, l: usize) -> Result<Form, WireError> {
        self.clear();
        let result = if payload.starts_with(&BINARY_MAGIC) {
            self.decode_binary(payload, m, l)
        } else {
            self.decode_json(payload)
        };
        if result.is_err() {
            self.clear();
        }
        result
    }

    /// Samples in the last decoded message.
    pub fn len(&self) -> usize {
        self.u_ends.len()
    }

    /// Whether the last message held no sample.
    pub fn is_empty(&self) -> bool {
        self.u_ends.is_empty()
    }

    /// k of sample i.
    pub fn k(&self, i: usize) -> u64 {
        self.k0.wrapping_add(i as u64)
    }

    /// Inputs of sample i.
    pub fn u(&self, i: usize) -> &[f64] {
        row(&self.u, &self.u_ends, i)
    }

    /// Outputs of sample i.
    pub fn y(&self, i: usize) -> &[f64] {
        row(&self.y, &self.y_ends, i)
    }

    fn clear(&mut self) {
        self.form = None;
        self.u.clear();
        self.u_ends.clear();
        self.y.clear();
        self.y_ends.clear();
    }

    fn decode_binary(&mut self, p: &[u8], m: usize, l: usize) -> Result<Form, WireError> {
        let bad = |what: &str| Err(WireError::Malformed(format!("binary batch: {what}")));
        if p.len() < BINARY_HEADER {
            return bad("shorter than its 24-byte header");
        }
        if p[4] != BINARY_VERSION {
            return bad(&format!("version {} (this diagnoser reads 1)", p[4]));
        }
        if p[5] != 0 || p[10] != 0 || p[11] != 0 {
            return bad("reserved bytes are not zero");
        }
        let hm = usize::from(u16::from_le_bytes([p[6], p[7]]));
        let hl = usize::from(u16::from_le_bytes([p[8], p[9]]));
        let n = u32::from_le_bytes([p[12], p[13], p[14], p[15]]) as usize;
        let mut k0 = [0u8; 8];
        k0.copy_from_slice(&p[16..24]);
        let k0 = u64::from_le_bytes(k0);
        if n == 0 || n > MAX_BATCH {
            return bad(&format!("n = {n} (1 to {MAX_BATCH})"));
        }
        let width = hm + hl;
        if width == 0 {
            return bad("m + l = 0");
        }
        let want = BINARY_HEADER + 8 * n * width;
        if p.len() != want {
            return bad(&format!(
                "{} bytes, expected {want} for n = {n}, m = {hm}, l = {hl}",
                p.len()
            ));
        }
        if hm != m || hl != l {
            return Err(WireError::Dimension {
                n,
                m: hm,
                l: hl,
                want_m: m,
                want_l: l,
            });
        }
        self.k0 = k0;
        self.u.reserve(n * m);
        self.y.reserve(n * l);
        let mut values = p[BINARY_HEADER..].chunks_exact(8).map(|c| {
            let mut b = [0u8; 8];
            b.copy_from_slice(c);
            f64::from_le_bytes(b)
        });
        for _ in 0..n {
            self.u.extend(values.by_ref().take(m));
            self.u_ends.push(self.u.len());
            self.y.extend(values.by_ref().take(l));
            self.y_ends.push(self.y.len());
        }
        self.form = Some(Form::Binary);
        Ok(Form::Binary)
    }

    fn decode_json(&mut self, payload: &[u8]) -> Result<Form, WireError> {
        let mut de = serde_json::Deserializer::from_slice(payload);
        let parts = de
            .deserialize_map(ObjectVisitor { dec: self })
            .and_then(|p| de.end().map(|()| p))
            .map_err(|e| WireError::Malformed(e.to_string()))?;
        let malformed = |s: &str| Err(WireError::Malformed(s.to_string()));
        let (Some(u_nested), Some(y_nested)) = (parts.u_nested, parts.y_nested) else {
            return malformed("missing field \"u\" or \"y\"");
        };
        match (parts.k, parts.k0) {
            (Some(k), None) => {
                if parts.t.is_none() {
                    return malformed("missing field \"t\"");
                }
                if u_nested || y_nested {
                    return malformed("a one-sample message has flat \"u\" and \"y\" arrays");
                }
                self.k0 = k;
                self.u_ends.push(self.u.len());
                self.y_ends.push(self.y.len());
                self.form = Some(Form::Sample);
                Ok(Form::Sample)
            }
            (None, Some(k0)) => {
                if parts.t.is_some() {
                    return malformed("a batch has no \"t\" (use \"k0\", \"u\", \"y\")");
                }
                let (nu, ny) = (self.u_ends.len(), self.y_ends.len());
                if (!u_nested && !self.u.is_empty()) || (!y_nested && !self.y.is_empty()) {
                    return malformed("a batch has arrays of rows in \"u\" and \"y\"");
                }
                if nu != ny {
                    return malformed(&format!("a batch with {nu} rows of u and {ny} of y"));
                }
                if nu == 0 || nu > MAX_BATCH {
                    return malformed(&format!("a batch of {nu} samples (1 to {MAX_BATCH})"));
                }
                self.k0 = k0;
                self.form = Some(Form::JsonBatch);
                Ok(Form::JsonBatch)
            }
            (Some(_), Some(_)) => malformed("both \"k\" and \"k0\""),
            (None, None) => malformed("missing field \"k\" (or \"k0\" for a batch)"),
        }
    }
}

fn row<'a>(values: &'a [f64], ends: &[usize], i: usize) -> &'a [f64] {
    let start = if i == 0 { 0 } else { ends[i - 1] };
    &values[start..ends[i]]
}

/// What the object held, besides the values written into the decoder.
#[derive(Default)]
struct Parts {
    schema: Option<crate::message::Schema>,
    k: Option<u64>,
    k0: Option<u64>,
    t: Option<f64>,
    /// Whether u (y) was an array of rows; None when absent.
    u_nested: Option<bool>,
    y_nested: Option<bool>,
}

enum Field {
    Schema,
    K,
    K0,
    T,
    U,
    Y,
}

impl<'de> serde::Deserialize<'de> for Field {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Field;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("one of schema, k, t, u, y, k0")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<Field, E> {
                Ok(match s {
                    "schema" => Field::Schema,
                    "k" => Field::K,
                    "k0" => Field::K0,
                    "t" => Field::T,
                    "u" => Field::U,
                    "y" => Field::Y,
                    _ => {
                        return Err(E::unknown_field(s, &["schema", "k", "t", "u", "y", "k0"]));
                    }
                })
            }
        }
        d.deserialize_identifier(V)
    }
}

struct ObjectVisitor<'a> {
    dec: &'a mut IoDecoder,
}

impl<'de> Visitor<'de> for ObjectVisitor<'_> {
    type Value = Parts;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an io object {\"k\", \"t\", \"u\", \"y\"} or {\"k0\", \"u\", \"y\"}")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Parts, A::Error> {
        let mut p = Parts::default();
        let dup = |f: &'static str| A::Error::duplicate_field(f);
        while let Some(field) = map.next_key::<Field>()? {
            match field {
                Field::Schema if p.schema.is_some() => return Err(dup("schema")),
                Field::Schema => p.schema = Some(map.next_value()?),
                Field::K if p.k.is_some() => return Err(dup("k")),
                Field::K => p.k = Some(map.next_value()?),
                Field::K0 if p.k0.is_some() => return Err(dup("k0")),
                Field::K0 => p.k0 = Some(map.next_value()?),
                Field::T if p.t.is_some() => return Err(dup("t")),
                Field::T => p.t = Some(map.next_value()?),
                Field::U if p.u_nested.is_some() => return Err(dup("u")),
                Field::U => {
                    let dec = &mut *self.dec;
                    p.u_nested = Some(map.next_value_seed(Rows {
                        values: &mut dec.u,
                        ends: &mut dec.u_ends,
                    })?);
                }
                Field::Y if p.y_nested.is_some() => return Err(dup("y")),
                Field::Y => {
                    let dec = &mut *self.dec;
                    p.y_nested = Some(map.next_value_seed(Rows {
                        values: &mut dec.y,
                        ends: &mut dec.y_ends,
                    })?);
                }
            }
        }
        Ok(p)
    }
}

/// An array of numbers (flat: appended to `values`, returns false) or an array of
/// arrays of numbers (rows: appended, each row's end pushed to `ends`, returns true).
/// An empty array counts as flat.
struct Rows<'a> {
    values: &'a mut Vec<f64>,
    ends: &'a mut Vec<usize>,
}

impl<'de> DeserializeSeed<'de> for Rows<'_> {
    type Value = bool;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<bool, D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Rows<'_> {
    type Value = bool;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an array of numbers, or an array of arrays of numbers")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<bool, A::Error> {
        let mut nested: Option<bool> = None;
        loop {
            let item = seq.next_element_seed(Item {
                values: &mut *self.values,
            })?;
            match item {
                None => break,
                Some(is_row) => {
                    if *nested.get_or_insert(is_row) != is_row {
                        return Err(A::Error::custom("an array mixing numbers and arrays"));
                    }
                    if is_row {
                        if self.ends.len() >= MAX_BATCH {
                            return Err(A::Error::custom(format!("more than {MAX_BATCH} rows")));
                        }
                        self.ends.push(self.values.len());
                    }
                }
            }
        }
        Ok(nested.unwrap_or(false))
    }
}

/// One element of `u`/`y`: a number (false) or a row of numbers (true).
struct Item<'a> {
    values: &'a mut Vec<f64>,
}

impl<'de> DeserializeSeed<'de> for Item<'_> {
    type Value = bool;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<bool, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Item<'_> {
    type Value = bool;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a number or an array of numbers")
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<bool, E> {
        self.values.push(v);
        Ok(false)
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<bool, E> {
        self.visit_f64(v as f64)
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<bool, E> {
        self.visit_f64(v as f64)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<bool, A::Error> {
        while let Some(v) = seq.next_element::<f64>()? {
            self.values.push(v);
        }
        Ok(true)
    }
}

/// The number of samples a payload holds (1 if it cannot be decoded), for a message
/// that is dropped unprocessed and must still be counted.
pub fn count_samples(payload: &[u8], m: usize, l: usize) -> usize {
    let mut d = IoDecoder::new();
    match d.decode(payload, m, l) {
        Ok(_) => d.len(),
        Err(WireError::Dimension { n, .. }) => n,
        Err(WireError::Malformed(_)) => 1,
    }
}

/// `{"k":k,"t":t,"u":[..],"y":[..]}` (the default one-sample form).
pub fn write_json_sample(out: &mut Vec<u8>, k: u64, t: f64, u: &[f64], y: &[f64]) {
    use std::io::Write;
    let _ = write!(out, "{{\"k\":{k},\"t\":");
    let _ = serde_json::to_writer(&mut *out, &t);
    out.extend_from_slice(b",\"u\":");
    let _ = serde_json::to_writer(&mut *out, u);
    out.extend_from_slice(b",\"y\":");
    let _ = serde_json::to_writer(&mut *out, y);
    out.push(b'}');
}

/// Append a JSON batch `{"k0": k0, "u": [[..]..], "y": [[..]..]}` of `n` samples to
/// `out`; `values` holds n rows of m + l values (u then y).
pub fn write_json_batch(out: &mut Vec<u8>, k0: u64, m: usize, l: usize, values: &[f64]) {
    use std::io::Write;
    let w = m + l;
    let _ = write!(out, "{{\"k0\":{k0},\"u\":[");
    let rows = |out: &mut Vec<u8>, from: usize, len: usize| {
        for (r, sample) in values.chunks_exact(w).enumerate() {
            if r > 0 {
                out.push(b',');
            }
            out.push(b'[');
            for (c, v) in sample[from..from + len].iter().enumerate() {
                if c > 0 {
                    out.push(b',');
                }
                // serde_json writes the shortest round-trip form (null if not finite).
                let _ = serde_json::to_writer(&mut *out, v);
            }
            out.push(b']');
        }
    };
    rows(out, 0, m);
    out.extend_from_slice(b"],\"y\":[");
    rows(out, m, l);
    out.extend_from_slice(b"]}");
}

/// Append a binary batch (version 1) of `values.len() / (m + l)` samples from `k0`.
/// Panics if m or l does not fit in u16 or the row count exceeds [`MAX_BATCH`]
/// (the caller's sizes).
pub fn write_binary_batch(out: &mut Vec<u8>, k0: u64, m: usize, l: usize, values: &[f64]) {
    let w = m + l;
    let n = values.len() / w;
    assert!(n <= MAX_BATCH && m <= 0xFFFF && l <= 0xFFFF);
    out.reserve(BINARY_HEADER + 8 * values.len());
    out.extend_from_slice(&BINARY_MAGIC);
    out.push(BINARY_VERSION);
    out.push(0);
    out.extend_from_slice(&(m as u16).to_le_bytes());
    out.extend_from_slice(&(l as u16).to_le_bytes());
    out.extend_from_slice(&[0, 0]);
    out.extend_from_slice(&(n as u32).to_le_bytes());
    out.extend_from_slice(&k0.to_le_bytes());
    for v in &values[..n * w] {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(n: usize, m: usize, l: usize) -> Vec<f64> {
        (0..n * (m + l)).map(|i| i as f64 * 0.25 - 3.0).collect()
    }

    fn check(d: &IoDecoder, k0: u64, m: usize, l: usize, values: &[f64]) {
        assert_eq!(d.len(), values.len() / (m + l));
        for (i, row) in values.chunks(m + l).enumerate() {
            assert_eq!(d.k(i), k0 + i as u64);
            assert_eq!(d.u(i), &row[..m]);
            assert_eq!(d.y(i), &row[m..]);
        }
    }

    #[test]
    fn batches_round_trip() {
        let mut d = IoDecoder::new();
        for (m, l, n) in [(1, 1, 1), (2, 3, 7), (1, 2, 100)] {
            let v = rows(n, m, l);
            let mut out = Vec::new();
            write_json_batch(&mut out, 40, m, l, &v);
            assert_eq!(d.decode(&out, m, l), Ok(Form::JsonBatch));
            check(&d, 40, m, l, &v);
            out.clear();
            write_binary_batch(&mut out, 9, m, l, &v);
            assert_eq!(out.len(), BINARY_HEADER + 8 * v.len());
            assert_eq!(d.decode(&out, m, l), Ok(Form::Binary));
            check(&d, 9, m, l, &v);
        }
        let one = br#"{"k": 5, "t": 0.5, "u": [1, 2.5], "y": [-1e3]}"#;
        assert_eq!(d.decode(one, 2, 1), Ok(Form::Sample));
        check(&d, 5, 2, 1, &[1.0, 2.5, -1e3]);
        // Lengths are the estimator's to check: a short row decodes as given.
        let short = br#"{"k0": 0, "u": [[1], [2, 3]], "y": [[1], [2]]}"#;
        assert_eq!(d.decode(short, 1, 1), Ok(Form::JsonBatch));
        assert_eq!((d.u(0), d.u(1)), (&[1.0][..], &[2.0, 3.0][..]));
    }

    #[test]
    fn malformed_payloads_are_refused_with_a_reason() {
        let mut d = IoDecoder::new();
        let mut good = Vec::new();
        write_binary_batch(&mut good, 0, 1, 1, &rows(3, 1, 1));
        let mut bad_version = good.clone();
        bad_version[4] = 2;
        let mut reserved = good.clone();
        reserved[10] = 1;
        let mut zero_n = good.clone();
        zero_n[12..16].copy_from_slice(&0u32.to_le_bytes());
        let cases: Vec<(&[u8], &str)> = vec![
            (b"", "EOF"),
            (b"not json", "expected"),
            (b"[1, 2]", "io object"),
            (
                br#"{"k": 1, "t": 0, "u": [1], "y": [1], "z": 1}"#,
                "unknown field",
            ),
            (br#"{"k": 1, "u": [1], "y": [1]}"#, "missing field \"t\""),
            (br#"{"t": 1, "u": [1], "y": [1]}"#, "missing field \"k\""),
            (br#"{"k": 1, "k0": 1, "t": 0, "u": [1], "y": [1]}"#, "both"),
            (
                br#"{"k": 1, "k": 2, "t": 0, "u": [1], "y": [1]}"#,
                "duplicate",
            ),
            (br#"{"k": -1, "t": 0, "u": [1], "y": [1]}"#, "invalid value"),
            (br#"{"k": 1, "t": 0, "u": [[1]], "y": [[1]]}"#, "flat"),
            (
                br#"{"k0": 1, "u": [[1]], "y": [[1], [2]]}"#,
                "1 rows of u and 2",
            ),
            (br#"{"k0": 1, "u": [1], "y": [1]}"#, "arrays of rows"),
            (br#"{"k0": 1, "u": [], "y": []}"#, "0 samples"),
            (br#"{"k0": 1, "t": 0, "u": [[1]], "y": [[1]]}"#, "no \"t\""),
            (br#"{"k0": 1, "u": [[1], 2], "y": [[1], [2]]}"#, "mixing"),
            (br#"{"k0": 1, "u": [["a"]], "y": [[1]]}"#, "invalid type"),
            (
                br#"{"k": 1, "t": 0, "u": [1e999], "y": [1]}"#,
                "out of range",
            ),
            (&good[..good.len() - 1], "bytes, expected"),
            (&good[..10], "header"),
            (&bad_version, "version 2"),
            (&reserved, "reserved"),
            (&zero_n, "n = 0"),
        ];
        for (p, want) in cases {
            match d.decode(p, 1, 1) {
                Err(WireError::Malformed(why)) => {
                    assert!(
                        why.contains(want),
                        "{:?}: '{why}' lacks '{want}'",
                        String::from_utf8_lossy(p)
                    )
                }
                other => panic!("{:?}: {other:?}", String::from_utf8_lossy(p)),
            }
            assert!(d.is_empty());
        }
        assert!(matches!(
            d.decode(&good, 2, 1),
            Err(WireError::Dimension {
                n: 3,
                m: 1,
                l: 1,
                ..
            })
        ));
        assert_eq!(count_samples(&good, 2, 1), 3);
        assert_eq!(count_samples(b"junk", 1, 1), 1);
    }
}
