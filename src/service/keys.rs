//! The key space. With prefix `fdi` and plant `p`:
//!
//! | key | what |
//! |---|---|
//! | `fdi/p/io` | samples from the plant |
//! | `fdi/p/truth` | δ in force (simulated plants) |
//! | `fdi/p/control/fault` | queryable on the plant: fault commands |
//! | `fdi/p/control/alarm/<operator>` | queryable on the diagnoser: acknowledge, shelve |
//! | `fdi/p/alarms` | queryable on the diagnoser: the alarm history of its journal |
//! | `fdi/p/status/plant` | queryable on the plant: its status |
//! | `fdi/p/history` | queryable on the plant: its last samples (one binary io batch) |
//! | `fdi/p/alive/plant` | liveliness token of the plant |
//! | `fdi/p/estimate` | the Estimate of every sample, from the diagnoser |
//! | `fdi/p/alarm` | detection state changes |
//! | `fdi/p/status/diagnoser` | queryable on the diagnoser: that plant's counters |
//! | `fdi/_diagnoser/<id>/status` | queryable: the whole diagnoser's status |
//! | `fdi/_diagnoser/<id>/alive` | liveliness token of the diagnoser |
//!
//! The options of the service carry a [`Prefix`] and [`Name`]s, checked once when they
//! are made (from text with `parse`/`new`, the error saying what is wrong), so that a
//! bad key fails where it is given, not when a worker first builds a key from it.
//!
//! A name may start with `_`: the diagnoser's own keys sit under the chunk `_diagnoser`
//! where a plant name would be, but they end in `<id>/status` and `<id>/alive`, which no
//! plant key ends in, so even a plant named `_diagnoser` cannot take them nor match the
//! diagnoser's subscriptions (`the_diagnoser_keys_are_apart_from_every_plant_key`).

use std::fmt;
use std::str::FromStr;

use zenoh::key_expr::KeyExpr;

use super::ServiceError;
use crate::message::names;

/// Check a plant name, diagnoser id or prefix chunk by the one rule of
/// [`crate::message::names`] (a leading `_` is allowed: see the module doc); the
/// message starts with `what`.
///
/// # Errors
/// [`ServiceError::Name`].
pub fn check_name(what: &str, name: &str) -> Result<(), ServiceError> {
    names::check_name(name).map_err(|e| ServiceError::Name(format!("{what} {e}")))
}

/// Check a prefix: one or more chunks separated by `/`, each a valid name
/// ([`crate::message::names::check_prefix`]).
///
/// # Errors
/// [`ServiceError::Name`].
pub fn check_prefix(prefix: &str) -> Result<(), ServiceError> {
    names::check_prefix(prefix).map_err(|e| ServiceError::Name(e.to_string()))
}

/// A key prefix, checked when made ([`check_prefix`]): one or more chunks, each a valid
/// name, held as the zenoh key expression it is (no wildcard, no empty chunk).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Prefix(KeyExpr<'static>);

/// A plant name, diagnoser id or name stem, checked when made ([`check_name`]).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Name(String);

impl Prefix {
    /// `prefix`, checked.
    ///
    /// # Errors
    /// [`ServiceError::Name`] saying what is wrong.
    pub fn new(prefix: &str) -> Result<Self, ServiceError> {
        Self::try_from(prefix.to_string())
    }

    /// The prefix as text.
    pub fn as_str(&self) -> &str {
        self.0.as_str()
    }

    /// The prefix as a zenoh key expression.
    pub fn key_expr(&self) -> &KeyExpr<'static> {
        &self.0
    }
}

impl Name {
    /// `name` (a plant name, diagnoser id or stem: `what` says which), checked.
    ///
    /// # Errors
    /// [`ServiceError::Name`] saying what is wrong.
    pub fn new(what: &str, name: &str) -> Result<Self, ServiceError> {
        check_name(what, name)?;
        Ok(Self(name.to_string()))
    }

    /// The name as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// The default prefix, `fdi`.
impl Default for Prefix {
    fn default() -> Self {
        Self::from("fdi")
    }
}

/// What `markov-fdi --prefix` parses to.
impl FromStr for Prefix {
    type Err = ServiceError;
    fn from_str(s: &str) -> Result<Self, ServiceError> {
        Self::new(s)
    }
}

/// What `--id` and name arguments parse to.
impl FromStr for Name {
    type Err = ServiceError;
    fn from_str(s: &str) -> Result<Self, ServiceError> {
        Self::new("name", s)
    }
}

impl TryFrom<String> for Prefix {
    type Error = ServiceError;
    fn try_from(s: String) -> Result<Self, ServiceError> {
        check_prefix(&s)?;
        KeyExpr::try_from(s)
            .map(Self)
            .map_err(|e| ServiceError::Name(format!("prefix: {e}")))
    }
}

impl TryFrom<String> for Name {
    type Error = ServiceError;
    fn try_from(s: String) -> Result<Self, ServiceError> {
        check_name("name", &s)?;
        Ok(Self(s))
    }
}

/// A prefix written in code (`"fdi".into()`). Like `http::HeaderValue::from_static`,
/// it panics when the literal is not a valid prefix: the literal is the programmer's
/// invariant. Text from a user goes through [`Prefix::new`] or `parse`, which return
/// the error instead.
impl From<&'static str> for Prefix {
    fn from(s: &'static str) -> Self {
        match Self::new(s) {
            Ok(p) => p,
            Err(e) => panic!("a prefix literal in code: {e}"),
        }
    }
}

/// A name written in code (`"demo".into()`); panics on an invalid literal, as
/// [`Prefix`]'s does.
impl From<&'static str> for Name {
    fn from(s: &'static str) -> Self {
        match Self::new("name", s) {
            Ok(n) => n,
            Err(e) => panic!("a name literal in code: {e}"),
        }
    }
}

impl std::ops::Deref for Prefix {
    type Target = str;
    fn deref(&self) -> &str {
        self.0.as_str()
    }
}

impl std::ops::Deref for Name {
    type Target = str;
    fn deref(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for Prefix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.0.as_str())
    }
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Keys of one plant under a prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlantKeys {
    base: String,
}

impl PlantKeys {
    /// Keys of `plant` under `prefix`.
    pub fn new(prefix: &str, plant: &str) -> Self {
        Self {
            base: format!("{prefix}/{plant}"),
        }
    }
    /// `<prefix>/<plant>/io`.
    pub fn io(&self) -> String {
        format!("{}/io", self.base)
    }
    /// `<prefix>/<plant>/truth`.
    pub fn truth(&self) -> String {
        format!("{}/truth", self.base)
    }
    /// `<prefix>/<plant>/control/fault`.
    pub fn control_fault(&self) -> String {
        format!("{}/control/fault", self.base)
    }
    /// `<prefix>/<plant>/control/alarm/<operator>`: an operator's alarm command (the
    /// last chunk names who; a router's access control can bind it to the user).
    pub fn control_alarm(&self, operator: &str) -> String {
        format!("{}/control/alarm/{operator}", self.base)
    }
    /// `<prefix>/<plant>/status/plant`.
    pub fn plant_status(&self) -> String {
        format!("{}/status/plant", self.base)
    }
    /// `<prefix>/<plant>/history`.
    pub fn history(&self) -> String {
        format!("{}/history", self.base)
    }
    /// `<prefix>/<plant>/alive/plant`.
    pub fn plant_alive(&self) -> String {
        format!("{}/alive/plant", self.base)
    }
    /// `<prefix>/<plant>/estimate`.
    pub fn estimate(&self) -> String {
        format!("{}/estimate", self.base)
    }
    /// `<prefix>/<plant>/alarm`.
    pub fn alarm(&self) -> String {
        format!("{}/alarm", self.base)
    }
    /// `<prefix>/<plant>/alarms`: the alarm history of the diagnosers' journals.
    pub fn alarms(&self) -> String {
        format!("{}/alarms", self.base)
    }
    /// `<prefix>/<plant>/status/diagnoser`.
    pub fn diagnoser_status(&self) -> String {
        format!("{}/status/diagnoser", self.base)
    }
}

/// `<prefix>/*/alarms`, the queryable of a diagnoser's alarm journal.
pub fn all_alarm_histories(prefix: &str) -> String {
    format!("{prefix}/*/alarms")
}

/// `<prefix>/*/control/alarm/*`, the diagnoser's queryable of operators' commands.
pub fn all_alarm_controls(prefix: &str) -> String {
    format!("{prefix}/*/control/alarm/*")
}

/// The plant and the operator of an alarm command's key
/// `<prefix>/<plant>/control/alarm/<operator>` (`None` for another key).
pub fn alarm_control_of<'a>(prefix: &str, key: &'a str) -> Option<(&'a str, &'a str)> {
    let rest = key.strip_prefix(prefix)?.strip_prefix('/')?;
    let (plant, rest) = rest.split_once('/')?;
    let operator = rest.strip_prefix("control/alarm/")?;
    (!plant.is_empty() && !operator.is_empty() && !operator.contains('/'))
        .then_some((plant, operator))
}

/// `<prefix>/*/io`, the diagnoser's subscription.
pub fn all_io(prefix: &str) -> String {
    format!("{prefix}/*/io")
}

/// `<prefix>/*/alive/plant`: the liveliness tokens of all plants.
pub fn all_plants_alive(prefix: &str) -> String {
    format!("{prefix}/*/alive/plant")
}

/// `<prefix>/*/status/diagnoser`.
pub fn all_diagnoser_status(prefix: &str) -> String {
    format!("{prefix}/*/status/diagnoser")
}

/// `<prefix>/_diagnoser/<id>/status`.
pub fn diagnoser_status(prefix: &str, id: &str) -> String {
    format!("{prefix}/_diagnoser/{id}/status")
}

/// `<prefix>/_diagnoser/<id>/alive`.
pub fn diagnoser_alive(prefix: &str, id: &str) -> String {
    format!("{prefix}/_diagnoser/{id}/alive")
}

/// `<prefix>/*/alarm`: every plant's alarms (a fleet member follows them all).
pub fn all_alarms(prefix: &str) -> String {
    format!("{prefix}/*/alarm")
}

/// `<prefix>/_diagnoser/**`: every diagnoser's liveliness tokens (the fleet's
/// membership: `…/<id>/alive`, and `…/<id>/weight/<w>`).
pub fn all_diagnoser_tokens(prefix: &str) -> String {
    format!("{prefix}/_diagnoser/**")
}

/// `<prefix>/_diagnoser/<id>/weight/<w>`: the liveliness token that carries a member's
/// weight (declared before its `alive` token).
pub fn diagnoser_weight(prefix: &str, id: &str, weight: f64) -> String {
    format!("{prefix}/_diagnoser/{id}/weight/{weight}")
}

/// A diagnoser token's meaning: `<prefix>/_diagnoser/<id>/alive` or
/// `<prefix>/_diagnoser/<id>/weight/<w>` (`None` for any other key, or a weight that is
/// not a positive finite number).
pub fn diagnoser_token<'a>(prefix: &str, key: &'a str) -> Option<DiagnoserToken<'a>> {
    let rest = key.strip_prefix(prefix)?.strip_prefix("/_diagnoser/")?;
    let mut chunks = rest.split('/');
    let id = chunks.next().filter(|id| !id.is_empty())?;
    let token = match (chunks.next()?, chunks.next()) {
        ("alive", None) => DiagnoserToken::Alive(id),
        ("weight", Some(w)) => {
            let w: f64 = w.parse().ok().filter(|w: &f64| w.is_finite() && *w > 0.0)?;
            DiagnoserToken::Weight(id, w)
        }
        _ => return None,
    };
    chunks.next().is_none().then_some(token)
}

/// What a diagnoser's liveliness token says ([`diagnoser_token`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DiagnoserToken<'a> {
    /// The diagnoser `id` is running.
    Alive(&'a str),
    /// Its weight.
    Weight(&'a str, f64),
}

/// The plant name in a key `<prefix>/<plant>/<suffix...>`, if the key is under `prefix`.
pub fn plant_of<'a>(prefix: &str, key: &'a str) -> Option<&'a str> {
    let rest = key.strip_prefix(prefix)?.strip_prefix('/')?;
    let plant = rest.split('/').next()?;
    (!plant.is_empty()).then_some(plant)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diagnoser_tokens_are_read_back() {
        use DiagnoserToken::*;
        let p = "fdi/zone";
        assert_eq!(
            diagnoser_token(p, &diagnoser_alive(p, "d1")),
            Some(Alive("d1"))
        );
        assert_eq!(
            diagnoser_token(p, &diagnoser_weight(p, "d1", 2.5)),
            Some(Weight("d1", 2.5))
        );
        assert_eq!(
            diagnoser_token(p, &diagnoser_weight(p, "d1", 1.0)),
            Some(Weight("d1", 1.0))
        );
        for bad in [
            "fdi/zone/_diagnoser/d1/status",
            "fdi/zone/_diagnoser/d1/alive/x",
            "fdi/zone/_diagnoser//alive",
            "fdi/zone/_diagnoser/d1/weight/-1",
            "fdi/zone/_diagnoser/d1/weight/NaN",
            "fdi/zone/_diagnoser/d1/weight/inf",
            "fdi/zone/_diagnoser/d1/weight",
            "fdi/zone/_diagnoser/d1/weight/2/x",
            "fdi/other/_diagnoser/d1/alive",
            "fdi/zone/p1/alive/plant",
        ] {
            assert_eq!(diagnoser_token(p, bad), None, "{bad}");
        }
    }

    #[test]
    fn keys_and_names() {
        let k = PlantKeys::new("fdi", "p1");
        assert_eq!(k.io(), "fdi/p1/io");
        assert_eq!(k.control_fault(), "fdi/p1/control/fault");
        assert_eq!(k.history(), "fdi/p1/history");
        assert_eq!(plant_of("fdi", "fdi/p1/io"), Some("p1"));
        assert_eq!(plant_of("a/b", "a/b/x/io"), Some("x"));
        assert_eq!(plant_of("fdi", "other/p1/io"), None);
        assert!(check_name("plant", "p-1_x").is_ok());
        assert!(check_name("plant", "a/b").is_err());
        assert!(check_name("plant", "").is_err());
        assert!(check_prefix("fdi/site1").is_ok());
        assert!(check_prefix("fdi//x").is_err());
    }

    #[test]
    fn options_carry_checked_keys() {
        assert_eq!("fdi/site1".parse::<Prefix>().unwrap().as_str(), "fdi/site1");
        assert_eq!(Prefix::default(), Prefix::from("fdi"));
        for bad in ["", "fdi//x", "fdi/*", "a b", "x/$y", "p@1"] {
            let e = bad.parse::<Prefix>().unwrap_err();
            assert!(matches!(e, ServiceError::Name(_)), "{bad}: {e}");
        }
        assert!(Prefix::try_from("ok/two".to_string()).is_ok());
        assert_eq!(&*Name::new("diagnoser id", "d-1").unwrap(), "d-1");
        let e = Name::new("diagnoser id", "d/1").unwrap_err().to_string();
        assert!(e.contains("diagnoser id 'd/1'"), "{e}");
        assert!("".parse::<Name>().is_err());
        let caught = std::panic::catch_unwind(|| Prefix::from("bad prefix"));
        assert!(caught.is_err(), "an invalid literal in code panics");
    }

    /// The leading `_` is allowed (see the module doc): the diagnoser's keys end in
    /// suffixes no plant key has, so no plant, `_diagnoser` included, takes them or
    /// matches the diagnoser's subscriptions.
    #[test]
    fn the_diagnoser_keys_are_apart_from_every_plant_key() {
        use zenoh::key_expr::KeyExpr;
        assert!(check_name("plant", "_diagnoser").is_ok());
        let ke = |k: String| KeyExpr::try_from(k).unwrap();
        for id in ["diagnoser", "status", "alive", "plant", "diagnoser"] {
            let theirs = [diagnoser_status("fdi", id), diagnoser_alive("fdi", id)];
            for plant in ["_diagnoser", "p1", id] {
                let k = PlantKeys::new("fdi", plant);
                let mine = [
                    k.io(),
                    k.truth(),
                    k.control_fault(),
                    k.plant_status(),
                    k.history(),
                    k.plant_alive(),
                    k.estimate(),
                    k.alarm(),
                    k.diagnoser_status(),
                ];
                for (a, b) in mine.iter().flat_map(|a| theirs.iter().map(move |b| (a, b))) {
                    assert!(!ke(a.clone()).intersects(&ke(b.clone())), "{a} ~ {b}");
                }
            }
            for sub in [
                all_io("fdi"),
                all_plants_alive("fdi"),
                all_diagnoser_status("fdi"),
            ] {
                for b in &theirs {
                    assert!(!ke(sub.clone()).intersects(&ke(b.clone())), "{sub} ~ {b}");
                }
            }
        }
    }
}
