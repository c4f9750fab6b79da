//! A recorded run (`RUN.jsonl`): its line kinds, the reader that tells them apart, and
//! the writer the demo uses. The format is described in the [module doc](super).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde_json::Value;

use crate::message::{Alarm, Estimate, Truth};

/// Why a run file cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    /// A line that is not a JSON object, or a known kind that does not parse.
    #[error("line {line}: {message}")]
    Line {
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// Records of several plants (a `watch --plant '*'` record) and no plant chosen.
    #[error("the run holds estimates of several plants ({0}): choose one (--plant)")]
    SeveralPlants(String),
    /// No Estimate line (for the chosen plant).
    #[error("the run holds no estimate{0}")]
    NoEstimates(String),
}

/// The lines of one plant's run, sorted by sample.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Run {
    /// The plant, when the lines name it (`key` of a `watch --record` line).
    pub plant: Option<String>,
    /// One Estimate per sample, sorted by k (on a repeated k the later line wins).
    pub estimates: Vec<Estimate>,
    /// Alarm events, in file order.
    pub alarms: Vec<Alarm>,
    /// The truth: δ per direction in force from sample k on, sorted by k.
    pub truth: Vec<Truth>,
    /// Lines of kinds this build does not draw, skipped, counted by kind.
    pub skipped: BTreeMap<String, usize>,
    /// Estimate lines whose k was already seen (replaced by the later one).
    pub replaced: usize,
    /// Lines of other plants (when one plant is chosen).
    pub other_plants: usize,
}

/// The kinds of line a run holds (the object's key other than `key`).
const KINDS: [&str; 3] = ["estimate", "alarm", "truth"];

/// The plant of a topic key `<prefix>/<plant>/<topic>` (the second-to-last chunk).
fn plant_of(key: &str) -> Option<&str> {
    let mut parts = key.rsplit('/');
    parts.next()?;
    parts.next()
}

impl Run {
    /// Read a run file's text. `plant` picks one plant of a record that holds several
    /// (lines without a `key` belong to every plant).
    ///
    /// # Errors
    /// [`RunError::Line`] with the line number for a line that is not a JSON object or
    /// a known kind that does not parse; [`RunError::SeveralPlants`] when estimates of
    /// several plants are there and `plant` is `None`; [`RunError::NoEstimates`].
    pub fn parse(text: &str, plant: Option<&str>) -> Result<Self, RunError> {
        let mut run = Run::default();
        let mut estimates = BTreeMap::new();
        let mut plants = BTreeMap::<String, usize>::new();
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let raw = raw.trim();
            if raw.is_empty() {
                continue;
            }
            let bad = |message: String| RunError::Line { line, message };
            let value: Value =
                serde_json::from_str(raw).map_err(|e| bad(format!("not JSON: {e}")))?;
            let Value::Object(mut object) = value else {
                return Err(bad("not a JSON object".into()));
            };
            // A bare message (`replay` prints Estimates) has its k at the top; of those,
            // only an Alarm has an event.
            let (kind, body) = if object.contains_key("k") {
                let kind = if object.contains_key("event") {
                    "alarm"
                } else {
                    "estimate"
                };
                (kind.to_string(), Value::Object(object))
            } else {
                let key = match object.remove("key") {
                    None => None,
                    Some(Value::String(s)) => Some(s),
                    Some(_) => return Err(bad("\"key\" is not a string".into())),
                };
                if let Some(p) = key.as_deref().and_then(plant_of) {
                    if plant.is_some_and(|want| want != p) {
                        run.other_plants += 1;
                        continue;
                    }
                    if object.contains_key("estimate") {
                        *plants.entry(p.to_string()).or_default() += 1;
                    }
                }
                let mut entries = object.into_iter();
                let Some((kind, body)) = entries.next() else {
                    return Err(bad("an empty object".into()));
                };
                if entries.next().is_some() && KINDS.contains(&kind.as_str()) {
                    return Err(bad(format!(
                        "a {kind} line has other fields beside \"key\" and \"{kind}\""
                    )));
                }
                (kind, body)
            };
            run.add(&mut estimates, kind, body).map_err(bad)?;
        }
        if plant.is_none() && plants.len() > 1 {
            let names: Vec<_> = plants.keys().map(String::as_str).collect();
            return Err(RunError::SeveralPlants(names.join(", ")));
        }
        run.plant = plant
            .map(str::to_string)
            .or_else(|| plants.into_keys().next());
        run.estimates = estimates.into_values().collect();
        if run.estimates.is_empty() {
            return Err(RunError::NoEstimates(
                run.plant
                    .as_deref()
                    .map_or(String::new(), |p| format!(" of plant '{p}'")),
            ));
        }
        run.truth.sort_by_key(|t| t.k);
        Ok(run)
    }

    /// Add one line's message of `kind` (estimates by k: a later one replaces an earlier,
    /// counted; unknown kinds are counted and skipped).
    ///
    /// # Errors
    /// The reason, for a known kind whose body does not parse or a non-finite truth.
    fn add(
        &mut self,
        estimates: &mut BTreeMap<u64, Estimate>,
        kind: String,
        body: Value,
    ) -> Result<(), String> {
        let parse_err = |kind: &str, e: serde_json::Error| format!("{kind}: {e}");
        match kind.as_str() {
            "estimate" => {
                let e: Estimate =
                    serde_json::from_value(body).map_err(|e| parse_err("estimate", e))?;
                if estimates.insert(e.k, e).is_some() {
                    self.replaced += 1;
                }
            }
            "alarm" => self
                .alarms
                .push(serde_json::from_value(body).map_err(|e| parse_err("alarm", e))?),
            "truth" => {
                let t: Truth = serde_json::from_value(body).map_err(|e| parse_err("truth", e))?;
                if let Some((name, d)) = t.deltas.iter().find(|(_, d)| !d.is_finite()) {
                    return Err(format!("truth: delta {d} of {name} is not finite"));
                }
                self.truth.push(t);
            }
            _ => *self.skipped.entry(kind).or_default() += 1,
        }
        Ok(())
    }

    /// The run as JSON lines: the truth, then the estimates, then the alarms, each
    /// wrapped in its kind (`{"truth": ..}`, `{"estimate": ..}`, `{"alarm": ..}`).
    pub fn to_jsonl(&self) -> String {
        let mut out = String::new();
        let mut put = |kind: &str, value: Result<String, serde_json::Error>| {
            // Invariant: these types serialise to JSON (finite or null numbers only; a
            // non-finite f64 is written as null by serde_json).
            let text = value.expect("messages serialise to JSON");
            let _ = writeln!(out, "{{\"{kind}\":{text}}}");
        };
        for t in &self.truth {
            put("truth", serde_json::to_string(t));
        }
        for e in &self.estimates {
            put("estimate", serde_json::to_string(e));
        }
        for a in &self.alarms {
            put("alarm", serde_json::to_string(a));
        }
        out
    }

    /// One line of the summary of what was read, e.g. `800 estimates, 6 alarms, 4
    /// truth lines; skipped: 3 status`.
    pub fn describe(&self) -> String {
        let mut s = format!(
            "{} estimates (k {}..={}), {} alarms, {} truth lines",
            self.estimates.len(),
            self.estimates.first().map_or(0, |e| e.k),
            self.estimates.last().map_or(0, |e| e.k),
            self.alarms.len(),
            self.truth.len()
        );
        if self.replaced > 0 {
            let _ = write!(
                s,
                "; {} repeated samples (the later line kept)",
                self.replaced
            );
        }
        if self.other_plants > 0 {
            let _ = write!(s, "; {} lines of other plants left out", self.other_plants);
        }
        if !self.skipped.is_empty() {
            let kinds: Vec<String> = self
                .skipped
                .iter()
                .map(|(k, n)| format!("{n} '{k}'"))
                .collect();
            let _ = write!(s, "; skipped lines of unknown kinds: {}", kinds.join(", "));
        }
        s
    }
}
