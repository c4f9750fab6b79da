//! Recorded input/output data as text: whitespace- or comma-separated numbers, `#`
//! comments, an optional header line, input columns first and then outputs unless a
//! column selection says otherwise. Parsing works on a `&str`; reading the file is the
//! caller's business.

use crate::numeric::error::DataError;
use crate::numeric::window::{Rows, SampleRows, Samples};

/// How to read a data file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DataOptions {
    /// m.
    pub n_inputs: usize,
    /// l.
    pub n_outputs: usize,
    /// 0-based columns to use, inputs first then outputs (m + l of them); `None` = the
    /// first m + l columns.
    pub columns: Option<Vec<usize>>,
    /// Data rows to skip at the start (after any header).
    pub skip_rows: usize,
}

/// Most columns a selection may name: a range such as `0-4294967296` would otherwise
/// allocate its indices before any data row could refuse them.
pub const MAX_COLUMNS: usize = 1 << 16;

/// Parse a column selection such as `1,2`, `1-3` or `0,2-3,5` (0-based, ranges inclusive).
///
/// # Errors
/// [`DataError::Columns`] for malformed text or more than [`MAX_COLUMNS`] columns.
pub fn parse_columns(spec: &str) -> Result<Vec<usize>, DataError> {
    let mut out = Vec::new();
    let too_many =
        || DataError::Columns(format!("'{spec}' selects more than {MAX_COLUMNS} columns"));
    for part in spec.split(',').map(str::trim) {
        // out.len() <= MAX_COLUMNS: every addition below is checked against the room.
        let room = MAX_COLUMNS - out.len();
        let num = |s: &str| {
            s.trim().parse::<usize>().map_err(|_| {
                DataError::Columns(format!(
                    "'{s}' in '{spec}' is not a column index (0-based, e.g. 1,2 or 1-3)"
                ))
            })
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    return Err(DataError::Columns(format!("range {a}-{b} is reversed")));
                }
                if b - a >= room {
                    return Err(too_many());
                }
                out.extend(a..=b);
            }
            None => {
                let c = num(part)?;
                if room == 0 {
                    return Err(too_many());
                }
                out.push(c);
            }
        }
    }
    Ok(out)
}

/// The numbers of one data line into `row`; the first token that is not a number (its
/// column and text) when there is one, for the caller to take as a header or refuse.
///
/// # Errors
/// [`DataError::NonFinite`] for NaN or infinity.
fn parse_row<'a>(
    line: &'a str,
    line_no: usize,
    row: &mut Vec<f64>,
) -> Result<Option<(usize, &'a str)>, DataError> {
    row.clear();
    let tokens = line
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty());
    for (col, tok) in tokens.enumerate() {
        match tok.parse::<f64>() {
            Ok(v) if v.is_finite() => row.push(v),
            Ok(_) => {
                return Err(DataError::NonFinite {
                    line: line_no,
                    column: col,
                    token: tok.to_string(),
                });
            }
            Err(_) => return Ok(Some((col, tok))),
        }
    }
    Ok(None)
}

/// Whether rows of `want` numbers hold what `opts` selects (m + l = `width` columns).
///
/// # Errors
/// [`DataError::Columns`] for a selected column past the row,
/// [`DataError::TooFewColumns`] for rows narrower than m + l without a selection.
fn check_width(opts: &DataOptions, want: usize, width: usize) -> Result<(), DataError> {
    match &opts.columns {
        // Compared, not incremented: a selected column may be usize::MAX.
        Some(cols) => {
            if let Some(&last) = cols.iter().max()
                && last >= want
            {
                return Err(DataError::Columns(format!(
                    "column {last} is out of range: the data have {want} columns (0-based indices)"
                )));
            }
        }
        None if want < width => {
            return Err(DataError::TooFewColumns {
                have: want,
                need: width,
                inputs: opts.n_inputs,
                outputs: opts.n_outputs,
            });
        }
        None => {}
    }
    Ok(())
}

/// Input/output samples read from text: T rows of m inputs then l outputs (owned
/// [`Rows`]; [`Samples`] is implemented there, once for owned and borrowed rows).
pub type IoData = Rows<Vec<f64>>;

impl IoData {
    /// Samples from row-major values (rows of m + l). Returns `None` if the length does not
    /// fit.
    pub fn from_values(n_inputs: usize, n_outputs: usize, values: Vec<f64>) -> Option<Self> {
        (n_inputs + n_outputs > 0 && values.len().is_multiple_of(n_inputs + n_outputs)).then_some(
            Self {
                n_inputs,
                n_outputs,
                values,
            },
        )
    }

    /// Parse text.
    ///
    /// # Errors
    /// [`DataError`] naming the line and column of the problem.
    pub fn parse(text: &str, opts: &DataOptions) -> Result<Self, DataError> {
        let width = opts.n_inputs.checked_add(opts.n_outputs).ok_or_else(|| {
            DataError::Columns(format!(
                "{} inputs + {} outputs are more columns than a row can hold",
                opts.n_inputs, opts.n_outputs
            ))
        })?;
        if let Some(cols) = &opts.columns
            && cols.len() != width
        {
            return Err(DataError::Columns(format!(
                "selects {} columns, but {} inputs + {} outputs need {width}",
                cols.len(),
                opts.n_inputs,
                opts.n_outputs
            )));
        }
        let mut values = Vec::new();
        let mut first_width: Option<usize> = None;
        let mut seen_data = false;
        let mut skipped = 0;
        let mut row = Vec::new();
        for (idx, raw) in text.lines().enumerate() {
            let line_no = idx + 1;
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            if let Some((col, tok)) = parse_row(line, line_no, &mut row)? {
                // The first non-comment line may be a header of column names.
                if !seen_data {
                    seen_data = true;
                    continue;
                }
                return Err(DataError::NotANumber {
                    line: line_no,
                    column: col,
                    token: tok.to_string(),
                });
            }
            seen_data = true;
            let want = *first_width.get_or_insert(row.len());
            if row.len() != want {
                return Err(DataError::Ragged {
                    line: line_no,
                    got: row.len(),
                    want,
                });
            }
            check_width(opts, want, width)?;
            if skipped < opts.skip_rows {
                skipped += 1;
                continue;
            }
            match &opts.columns {
                Some(cols) => values.extend(cols.iter().map(|&c| row[c])),
                None => values.extend_from_slice(&row[..width]),
            }
        }
        if values.is_empty() {
            return Err(DataError::Empty);
        }
        Ok(Self {
            n_inputs: opts.n_inputs,
            n_outputs: opts.n_outputs,
            values,
        })
    }

    /// Row-major values.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// Samples `start..start + len` as a borrowed view. Panics when out of range.
    pub fn rows(&self, start: usize, len: usize) -> SampleRows<'_> {
        let w = self.n_inputs + self.n_outputs;
        SampleRows::new(
            self.n_inputs,
            self.n_outputs,
            &self.values[start * w..(start + len) * w],
        )
    }

    /// All samples as a view.
    pub fn all(&self) -> SampleRows<'_> {
        self.rows(0, self.len())
    }

    /// Per-channel means (inputs then outputs) over the first `len` samples; an empty
    /// stretch (`len` = 0) has no mean and gives NaN. Panics when `len` > [`Samples::len`].
    pub fn channel_means(&self, len: usize) -> Vec<f64> {
        let mut mean = vec![0.0; self.n_inputs + self.n_outputs];
        for t in 0..len {
            for (acc, v) in mean.iter_mut().zip(self.sample(t)) {
                *acc += v / len as f64;
            }
        }
        mean
    }

    /// The data centred: each channel less its `mean` (the operating point; one per
    /// channel, inputs then outputs, e.g. from [`IoData::channel_means`]). Panics when
    /// `mean` does not hold m + l values (a programming error).
    pub fn centred(&self, mean: &[f64]) -> IoData {
        let w = self.n_inputs + self.n_outputs;
        assert_eq!(mean.len(), w, "one mean per channel");
        let values = self
            .values
            .chunks(w)
            .flat_map(|row| row.iter().zip(mean).map(|(v, m)| v - m))
            .collect();
        // Same width and row count as `self`: the invariant of `Rows` holds.
        Rows {
            n_inputs: self.n_inputs,
            n_outputs: self.n_outputs,
            values,
        }
    }

    /// The first `rows` samples (all of them when the data hold fewer).
    pub fn first_rows(mut self, rows: usize) -> IoData {
        let w = self.n_inputs + self.n_outputs;
        self.values.truncate(rows.saturating_mul(w));
        self
    }

    /// Render as text: a `#` header naming the columns, then one row per sample.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut s = String::from("#");
        for c in 0..self.n_inputs {
            let _ = write!(s, " u{}", c + 1);
        }
        for c in 0..self.n_outputs {
            let _ = write!(s, " y{}", c + 1);
        }
        s.push('\n');
        for t in 0..self.len() {
            let row: Vec<String> = self.sample(t).iter().map(|v| format!("{v:e}")).collect();
            s.push_str(&row.join(" "));
            s.push('\n');
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(m: usize, l: usize) -> DataOptions {
        DataOptions {
            n_inputs: m,
            n_outputs: l,
            columns: None,
            skip_rows: 0,
        }
    }

    #[test]
    fn parses_header_comments_commas_and_columns() {
        let text = "time, u, y\n# comment\n0, 1.5, 2\n1 2.5 3 # trailing\n\n2,3.5,4\n";
        let data = IoData::parse(
            text,
            &DataOptions {
                columns: Some(parse_columns("1-2").unwrap()),
                ..opts(1, 1)
            },
        )
        .unwrap();
        assert_eq!(data.values(), &[1.5, 2.0, 2.5, 3.0, 3.5, 4.0]);
        let skipped = IoData::parse(
            text,
            &DataOptions {
                columns: Some(vec![1, 2]),
                skip_rows: 2,
                ..opts(1, 1)
            },
        )
        .unwrap();
        assert_eq!(skipped.values(), &[3.5, 4.0]);
    }

    #[test]
    fn round_trips_through_text() {
        let data = IoData::from_values(1, 2, vec![0.1, -2.0, 3e-20, 4.0, 5.0, 6.0]).unwrap();
        assert_eq!(IoData::parse(&data.to_text(), &opts(1, 2)).unwrap(), data);
    }

    #[test]
    fn reports_line_and_column() {
        assert_eq!(
            IoData::parse("1 2\n3 x\n", &opts(1, 1)),
            Err(DataError::NotANumber {
                line: 2,
                column: 1,
                token: "x".into()
            })
        );
        assert!(matches!(
            IoData::parse("1 2\n3 NaN\n", &opts(1, 1)),
            Err(DataError::NonFinite { line: 2, .. })
        ));
        assert!(matches!(
            IoData::parse("1 2\n3 4 5\n", &opts(1, 1)),
            Err(DataError::Ragged {
                line: 2,
                got: 3,
                want: 2
            })
        ));
        assert!(matches!(
            IoData::parse("1 2\n", &opts(2, 1)),
            Err(DataError::TooFewColumns {
                have: 2,
                need: 3,
                ..
            })
        ));
        assert!(matches!(
            IoData::parse("# nothing\n", &opts(1, 1)),
            Err(DataError::Empty)
        ));
        assert!(matches!(parse_columns("1,a"), Err(DataError::Columns(_))));
        assert!(matches!(
            IoData::parse(
                "1 2\n",
                &DataOptions {
                    columns: Some(vec![0, 5]),
                    ..opts(1, 1)
                }
            ),
            Err(DataError::Columns(_))
        ));
    }

    #[test]
    fn centred_data_have_zero_means() {
        let data = IoData::from_values(1, 1, vec![1.0, 10.0, 3.0, 14.0]).unwrap();
        let mean = data.channel_means(data.len());
        assert_eq!(mean, [2.0, 12.0]);
        let centred = data.centred(&mean);
        assert_eq!(centred.values(), &[-1.0, -2.0, 1.0, 2.0]);
        assert_eq!(centred.channel_means(2), [0.0, 0.0]);
        assert_eq!(data.first_rows(1).values(), &[1.0, 10.0]);
    }
}
