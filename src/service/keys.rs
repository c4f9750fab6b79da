//! The key space. With prefix `fdi` and plant `p`:
//!
//! | key | what |
//! |---|---|
//! | `fdi/p/io` | samples from the plant |
//! | `fdi/p/truth` | δ in force (simulated plants) |
//! | `fdi/p/control/fault` | queryable on the plant: fault commands |
//! | `fdi/p/status/plant` | queryable on the plant: its status |
//! | `fdi/p/history` | queryable on the plant: its last samples (one binary io batch) |
//! | `fdi/p/alive/plant` | liveliness token of the plant |
//! | `fdi/p/estimate` | the Estimate of every sample, from the diagnoser |
//! | `fdi/p/alarm` | detection state changes |
//! | `fdi/p/status/diagnoser` | queryable on the diagnoser: that plant's counters |
//! | `fdi/_diagnoser/<id>/status` | queryable: the whole diagnoser's status |
//! | `fdi/_diagnoser/<id>/alive` | liveliness token of the diagnoser |

use super::ServiceError;
use crate::message::names;

/// Check a plant name, diagnoser id or prefix chunk by the one rule of
/// [`crate::message::names`]; the message starts with `what`.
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
    /// `<prefix>/<plant>/status/diagnoser`.
    pub fn diagnoser_status(&self) -> String {
        format!("{}/status/diagnoser", self.base)
    }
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
}
