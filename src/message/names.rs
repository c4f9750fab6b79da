//! The one rule for the names that become chunks of zenoh keys: plant names, diagnoser
//! ids and the chunks of a key prefix. It is part of the wire contract (a plant's name
//! is a chunk of every key it publishes on, [`crate::service::keys`]), so it lives here,
//! pure (no zenoh): the configuration (`[plant] name`), the command line (`--name`,
//! `--plant`, `--id`, `--prefix`) and the service all call it, and a bad name is refused
//! with the same reason wherever it is given.
//!
//! A name is non-empty and holds none of [`FORBIDDEN`]: `/` separates key chunks,
//! `* $ ? #` are zenoh's wildcard and selector characters, `@` starts zenoh's verbatim
//! chunks, and a space is refused because it cannot be typed unquoted in a key on a
//! command line and is most often a mistake.

use std::fmt;

/// The characters a name may not hold.
pub const FORBIDDEN: [char; 7] = ['/', '*', '$', '?', '#', '@', ' '];

/// What is wrong with a name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NameFault {
    /// The name is empty.
    Empty,
    /// The name holds this character of [`FORBIDDEN`] (the first one found).
    Forbidden(char),
}

impl fmt::Display for NameFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NameFault::Empty => f.write_str("it is empty"),
            NameFault::Forbidden(' ') => f.write_str("it holds a space"),
            NameFault::Forbidden(c) => write!(f, "it holds '{c}'"),
        }
    }
}

/// A name refused by [`check_name`]: the name and the reason. Its text does not say what
/// the name is for (the caller does: `plant …`, `config plant.name: …`, a flag).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("'{name}' must be non-empty without / * $ ? # @ or spaces ({fault})")]
pub struct NameError {
    /// The name as given.
    pub name: String,
    /// Why it is refused.
    pub fault: NameFault,
}

/// Check a plant name, diagnoser id or prefix chunk against the rule of the module doc.
///
/// # Errors
/// [`NameError`] with the reason.
pub fn check_name(name: &str) -> Result<(), NameError> {
    let fault = if name.is_empty() {
        Some(NameFault::Empty)
    } else {
        name.chars()
            .find(|c| FORBIDDEN.contains(c))
            .map(NameFault::Forbidden)
    };
    match fault {
        None => Ok(()),
        Some(fault) => Err(NameError {
            name: name.to_string(),
            fault,
        }),
    }
}

/// A key prefix refused by [`check_prefix`]: the chunk that breaks the rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("prefix chunk {chunk}")]
pub struct PrefixError {
    /// The prefix as given.
    pub prefix: String,
    /// Its first bad chunk.
    pub chunk: NameError,
}

/// Check a key prefix: one or more chunks separated by `/`, each a valid name (so no
/// leading, trailing or doubled `/`).
///
/// # Errors
/// [`PrefixError`] naming the first bad chunk.
pub fn check_prefix(prefix: &str) -> Result<(), PrefixError> {
    prefix
        .split('/')
        .try_for_each(check_name)
        .map_err(|chunk| PrefixError {
            prefix: prefix.to_string(),
            chunk,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_one_rule() {
        assert_eq!(check_name("p-1_x.2"), Ok(()));
        assert_eq!(check_name("_diagnoser"), Ok(()));
        for c in FORBIDDEN {
            let name = format!("a{c}b");
            let e = check_name(&name).unwrap_err();
            assert_eq!(e.fault, NameFault::Forbidden(c), "{name}");
        }
        let e = check_name("").unwrap_err();
        assert_eq!(e.fault, NameFault::Empty);
        assert_eq!(
            check_name("a b").unwrap_err().to_string(),
            "'a b' must be non-empty without / * $ ? # @ or spaces (it holds a space)"
        );
        assert_eq!(
            check_name("x@y").unwrap_err().to_string(),
            "'x@y' must be non-empty without / * $ ? # @ or spaces (it holds '@')"
        );
    }

    #[test]
    fn prefixes_are_chunks_of_names() {
        assert_eq!(check_prefix("fdi"), Ok(()));
        assert_eq!(check_prefix("fdi/site1"), Ok(()));
        for bad in ["", "fdi/", "/fdi", "fdi//x", "fdi/*", "a b/c"] {
            assert!(check_prefix(bad).is_err(), "{bad}");
        }
        let e = check_prefix("fdi//x").unwrap_err();
        assert_eq!(e.chunk.fault, NameFault::Empty);
        assert_eq!(
            e.to_string(),
            "prefix chunk '' must be non-empty without / * $ ? # @ or spaces (it is empty)"
        );
    }
}
