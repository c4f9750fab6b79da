//! Value parsers shared by every subcommand: an argument is checked when clap parses it,
//! so a bad value is refused before anything runs, with the same message wherever it is
//! given (`--rate-hz 0` reads alike for `commission`, `plant` and `bench`).
//!
//! Each parser is a plain `fn(&str) -> Result<T, String>` for `#[arg(value_parser = …)]`;
//! clap prefixes its message with the flag and the value.

use markov_fdi::service::keys::{Name, Prefix};

/// A finite number.
pub fn finite_f64(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{v} is not finite"))
    }
}

/// A finite number > 0 (a rate, a duration, a size of δ).
pub fn positive_f64(s: &str) -> Result<f64, String> {
    match finite_f64(s)? {
        v if v > 0.0 => Ok(v),
        v => Err(format!("{v}: give a positive number")),
    }
}

/// A finite number ≥ 0 (a time where 0 means "none").
pub fn non_negative_f64(s: &str) -> Result<f64, String> {
    match finite_f64(s)? {
        v if v >= 0.0 => Ok(v),
        v => Err(format!("{v}: give a number >= 0")),
    }
}

/// A fraction strictly inside (0, 1) (a held-out share of a record).
pub fn open_fraction(s: &str) -> Result<f64, String> {
    match finite_f64(s)? {
        v if v > 0.0 && v < 1.0 => Ok(v),
        v => Err(format!("{v}: give a fraction in (0, 1)")),
    }
}

/// A count ≥ 1.
pub fn at_least_one(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("'{s}': give a whole number >= 1")),
    }
}

/// A whole number ≥ 1 (64-bit).
pub fn at_least_one_u64(s: &str) -> Result<u64, String> {
    match s.trim().parse::<u64>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("'{s}': give a whole number >= 1")),
    }
}

/// An interval `LO,HI` of finite numbers with LO < HI.
pub fn interval(s: &str) -> Result<(f64, f64), String> {
    let Some((lo, hi)) = s.split_once(',') else {
        return Err(format!("'{s}': give LO,HI"));
    };
    let (lo, hi) = (finite_f64(lo)?, finite_f64(hi)?);
    if lo < hi {
        Ok((lo, hi))
    } else {
        Err(format!("'{s}': give LO,HI with LO < HI"))
    }
}

// Issue 19, networked arguments: durations, and the names of the key space.

/// The longest time a duration flag takes, in seconds (about 31 years: beyond it a
/// deadline may overflow the clock, and no timeout needs more).
const MAX_DURATION_S: f64 = 1e9;

/// A time ≥ 0 given in units of `unit_s` seconds.
fn duration(s: &str, unit_s: f64) -> Result<std::time::Duration, String> {
    let v = non_negative_f64(s)?;
    if v * unit_s > MAX_DURATION_S {
        return Err(format!("'{s}': too long (at most {MAX_DURATION_S:e} s)"));
    }
    Ok(std::time::Duration::from_secs_f64(v * unit_s))
}

/// A span of time with its unit: `<n>s`, `<n>m`, `<n>h` or `<n>d` (n a whole number > 0).
pub fn span(s: &str) -> Result<std::time::Duration, String> {
    let s = s.trim();
    let bad = || format!("'{s}': give a whole number and a unit: 30s, 10m, 2h, 1d");
    let unit_s: u64 = match s.chars().last() {
        Some('s') => 1,
        Some('m') => 60,
        Some('h') => 3_600,
        Some('d') => 86_400,
        _ => return Err(bad()),
    };
    let n: u64 = s[..s.len() - 1].parse().map_err(|_| bad())?;
    if n == 0 {
        return Err(bad());
    }
    match n.checked_mul(unit_s) {
        Some(secs) if secs as f64 <= MAX_DURATION_S => Ok(std::time::Duration::from_secs(secs)),
        _ => Err(format!("'{s}': too long (at most {MAX_DURATION_S:e} s)")),
    }
}

/// A time ≥ 0 in seconds (where 0 means "none" or "never").
pub fn seconds(s: &str) -> Result<std::time::Duration, String> {
    duration(s, 1.0)
}

/// A time > 0 in seconds.
pub fn positive_seconds(s: &str) -> Result<std::time::Duration, String> {
    positive_f64(s)?;
    duration(s, 1.0)
}

/// A time ≥ 0 in milliseconds (where 0 means "none").
pub fn millis(s: &str) -> Result<std::time::Duration, String> {
    duration(s, 1e-3)
}

/// A key prefix: chunks separated by `/`, each a name by the rule of
/// [`markov_fdi::message::names`].
pub fn prefix(s: &str) -> Result<Prefix, String> {
    markov_fdi::message::names::check_prefix(s).map_err(|e| e.to_string())?;
    Prefix::new(s).map_err(|e| e.to_string())
}

/// A plant name or diagnoser id, by the rule of [`markov_fdi::message::names`].
pub fn name(s: &str) -> Result<Name, String> {
    markov_fdi::message::names::check_name(s).map_err(|e| e.to_string())?;
    Name::new("name", s).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parsers_refuse_what_they_say() {
        assert_eq!(positive_f64(" 2.5 "), Ok(2.5));
        assert!(positive_f64("0").is_err());
        assert!(positive_f64("nan").is_err());
        assert!(positive_f64("inf").is_err());
        assert_eq!(non_negative_f64("0"), Ok(0.0));
        assert!(non_negative_f64("-1e-9").is_err());
        assert!(open_fraction("1").is_err());
        assert_eq!(open_fraction("0.25"), Ok(0.25));
        assert_eq!(at_least_one("3"), Ok(3));
        assert!(at_least_one("0").is_err());
        assert_eq!(interval("-0.5, 0.5"), Ok((-0.5, 0.5)));
        assert!(interval("0.5,-0.5").is_err());
        assert!(interval("0.5").is_err());
    }

    #[test]
    fn durations_and_names_refuse_what_they_say() {
        use std::time::Duration;
        assert_eq!(seconds("0"), Ok(Duration::ZERO));
        assert_eq!(millis("250"), Ok(Duration::from_millis(250)));
        assert!(seconds("-1").is_err());
        assert!(seconds("inf").is_err());
        assert_eq!(
            seconds("1e300"),
            Err("'1e300': too long (at most 1e9 s)".to_string())
        );
        assert!(millis("1e300").is_err());
        assert!(positive_seconds("0").is_err());
        assert_eq!(positive_seconds("1.5"), Ok(Duration::from_millis(1500)));
        assert_eq!(name("p-1").as_deref(), Ok("p-1"));
        assert!(name("a b").unwrap_err().contains("it holds a space"));
        assert!(name("").is_err());
        assert_eq!(prefix("fdi/site1").as_deref(), Ok("fdi/site1"));
        assert!(prefix("fdi//x").unwrap_err().starts_with("prefix chunk ''"));
    }
}
