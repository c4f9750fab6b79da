//! The plant's `.../history` queryable: a ring of the last samples it published, and
//! the reply to a query for them (one binary io batch, [`crate::service::wire`]).

use std::collections::VecDeque;

use zenoh::query::Query;

use crate::service::reply_error;
use crate::service::wire::{MAX_BATCH, binary_encoding, write_binary_batch};

/// The last samples a plant published, for its `.../history` queryable: a ring of at
/// most `cap` consecutive samples.
#[derive(Debug, Clone)]
pub struct History {
    cap: usize,
    m: usize,
    l: usize,
    /// k of the oldest sample kept.
    k0: u64,
    /// Sample by sample: u then y.
    values: VecDeque<f64>,
    /// The reply being encoded (reused).
    out: Vec<u8>,
}

impl History {
    /// An empty history of at most `cap` samples of m inputs and l outputs.
    pub fn new(cap: usize, m: usize, l: usize) -> Self {
        Self {
            cap: cap.min(MAX_BATCH),
            m,
            l,
            k0: 0,
            values: VecDeque::with_capacity(cap.min(MAX_BATCH) * (m + l)),
            out: Vec::new(),
        }
    }

    /// Samples kept.
    pub fn len(&self) -> usize {
        self.values.len() / (self.m + self.l).max(1)
    }

    /// Whether none is kept.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Keep sample k (the oldest goes when full). A k that does not follow the last one
    /// starts the history afresh: it holds consecutive samples only.
    pub fn push(&mut self, k: u64, u: &[f64], y: &[f64]) {
        if self.cap == 0 {
            return;
        }
        if !self.is_empty() && self.k0 + self.len() as u64 != k {
            self.values.clear();
        }
        if self.is_empty() {
            self.k0 = k;
        }
        if self.len() == self.cap {
            self.values.drain(..self.m + self.l);
            self.k0 += 1;
        }
        self.values.extend(u.iter().chain(y));
    }

    /// The samples with k ≥ `from` as one binary io batch
    /// ([`crate::service::wire`]), or `None` when there are none.
    pub fn encode_from(&mut self, from: u64) -> Option<&[u8]> {
        let w = self.m + self.l;
        let skip = from.saturating_sub(self.k0).min(self.len() as u64) as usize;
        if skip == self.len() {
            return None;
        }
        self.out.clear();
        let values = &self.values.make_contiguous()[skip * w..];
        write_binary_batch(&mut self.out, self.k0 + skip as u64, self.m, self.l, values);
        Some(&self.out)
    }
}

/// The `from` parameter of a history query (`from=<k>`; 0 when absent).
///
/// # Errors
/// The reason, when `from` is not an unsigned integer.
pub fn history_from(parameters: &str) -> Result<u64, String> {
    for pair in parameters.split(['&', ';']).filter(|p| !p.is_empty()) {
        let (name, value) = pair.split_once('=').unwrap_or((pair, ""));
        if name == "from" {
            return value.parse().map_err(|_| {
                format!("from={value:?}: expected a sample index (an unsigned integer)")
            });
        }
    }
    Ok(0)
}

/// Answer a history query: the samples from `from` as one binary batch on the plant's
/// history `key` (not the query's: a wildcard query reaches several plants), or an error
/// reply when there are none (or `from` is unreadable).
pub(super) async fn answer_history(history: &mut History, query: &Query, key: &str) {
    let from = match history_from(query.parameters().as_str()) {
        Ok(from) => from,
        Err(message) => return reply_error(query, message).await,
    };
    let Some(body) = history.encode_from(from) else {
        return reply_error(query, format!("no samples kept from k = {from}")).await;
    };
    if let Err(e) = query
        .reply(key.to_string(), body.to_vec())
        .encoding(binary_encoding())
        .await
    {
        tracing::warn!(error = %e, "history reply failed");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::wire::IoDecoder;

    #[test]
    fn the_history_keeps_the_last_consecutive_samples() {
        let mut h = History::new(3, 1, 2);
        assert!(h.encode_from(0).is_none(), "nothing kept yet");
        for k in 0..5 {
            h.push(k, &[k as f64], &[10.0 + k as f64, -(k as f64)]);
        }
        assert_eq!(h.len(), 3);
        let mut d = IoDecoder::new();
        d.decode(h.encode_from(0).unwrap(), 1, 2).unwrap();
        assert_eq!((d.len(), d.k(0)), (3, 2), "the oldest two went");
        assert_eq!((d.u(2), d.y(2)), (&[4.0][..], &[14.0, -4.0][..]));
        d.decode(h.encode_from(4).unwrap(), 1, 2).unwrap();
        assert_eq!((d.len(), d.k(0)), (1, 4));
        assert!(h.encode_from(5).is_none(), "nothing from k = 5 on");
        // A k that does not follow starts the history afresh (consecutive samples only).
        h.push(9, &[9.0], &[0.5, 0.25]);
        assert_eq!(h.len(), 1);
        d.decode(h.encode_from(0).unwrap(), 1, 2).unwrap();
        assert_eq!((d.len(), d.k(0), d.y(0)), (1, 9, &[0.5, 0.25][..]));
        let mut none = History::new(0, 1, 2);
        none.push(0, &[1.0], &[1.0, 1.0]);
        assert!(none.is_empty() && none.encode_from(0).is_none());
    }

    #[test]
    fn the_history_query_parameter_is_read_or_refused() {
        assert_eq!(history_from(""), Ok(0));
        assert_eq!(history_from("from=12"), Ok(12));
        assert_eq!(history_from("x=1;from=3"), Ok(3));
        assert!(
            history_from("from=-1")
                .unwrap_err()
                .contains("unsigned integer")
        );
        assert!(history_from("from").is_err());
    }
}
