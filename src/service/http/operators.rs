//! The operators the dashboard accepts alarm commands from (`diagnose --http-operators
//! FILE`): one `user:password` a line, the format of zenoh's `usrpwd` dictionary (blank
//! lines and lines starting with `#` are skipped). A command from the page carries HTTP
//! Basic credentials; without this file the page is read-only.
//!
//! Basic authentication sends the password with every command, readable by anyone on
//! the path: the HTTP side binds loopback by default; beyond this machine, put it behind
//! a TLS proxy. The passwords are compared in time independent of where they differ.

use base64::Engine;
use base64::engine::general_purpose::STANDARD;

/// Most operators in a file.
pub const MAX_OPERATORS: usize = 1000;

/// The operators' names and passwords.
#[derive(Clone, PartialEq, Eq)]
pub struct Operators {
    users: Vec<(String, Vec<u8>)>,
}

impl std::fmt::Debug for Operators {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<&str> = self.users.iter().map(|(u, _)| u.as_str()).collect();
        f.debug_struct("Operators").field("users", &names).finish()
    }
}

impl Operators {
    /// Read `text` (the file's content; `what` names it in errors).
    ///
    /// # Errors
    /// A line that is not `user:password` with a valid name and a non-empty password, a
    /// name given twice, no operator at all, more than [`MAX_OPERATORS`].
    pub fn parse(text: &str, what: &str) -> Result<Self, String> {
        let mut users: Vec<(String, Vec<u8>)> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim_end_matches('\r');
            if line.trim().is_empty() || line.starts_with('#') {
                continue;
            }
            let n = i + 1;
            let Some((user, password)) = line.split_once(':') else {
                return Err(format!("{what}:{n}: give user:password"));
            };
            crate::message::names::check_name(user)
                .map_err(|e| format!("{what}:{n}: user '{user}': {e}"))?;
            if password.is_empty() {
                return Err(format!("{what}:{n}: user '{user}' has an empty password"));
            }
            if users.iter().any(|(u, _)| u == user) {
                return Err(format!("{what}:{n}: user '{user}' given twice"));
            }
            users.push((user.to_string(), password.as_bytes().to_vec()));
        }
        if users.is_empty() {
            return Err(format!("{what}: no user:password line"));
        }
        if users.len() > MAX_OPERATORS {
            return Err(format!("{what}: more than {MAX_OPERATORS} operators"));
        }
        Ok(Self { users })
    }

    /// Read the file at `path`.
    ///
    /// # Errors
    /// As [`Operators::parse`], or the file cannot be read.
    pub fn from_file(path: &std::path::Path) -> Result<Self, String> {
        let what = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| format!("{what}: {e}"))?;
        Self::parse(&text, &what)
    }

    /// The operator an `Authorization: Basic …` header value authenticates, if any.
    pub fn check(&self, authorization: Option<&[u8]>) -> Option<&str> {
        let value = std::str::from_utf8(authorization?).ok()?;
        let (scheme, token) = value.trim().split_once(' ')?;
        if !scheme.eq_ignore_ascii_case("basic") {
            return None;
        }
        let decoded = STANDARD.decode(token.trim()).ok()?;
        let split = decoded.iter().position(|&b| b == b':')?;
        let (user, password) = (&decoded[..split], &decoded[split + 1..]);
        let mut found = None;
        for (u, p) in &self.users {
            // Every user is compared, and every password in full.
            let same = u.as_bytes() == user;
            let right = equal(p, password);
            if same && right {
                found = Some(u.as_str());
            }
        }
        found
    }
}

/// Equal bytes, in time that depends on the lengths only.
fn equal(a: &[u8], b: &[u8]) -> bool {
    let mut diff = a.len() ^ b.len();
    for (i, &x) in a.iter().enumerate() {
        diff |= usize::from(x ^ b.get(i).copied().unwrap_or(!x));
    }
    diff == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn basic(user_password: &str) -> Vec<u8> {
        format!("Basic {}", STANDARD.encode(user_password)).into_bytes()
    }

    #[test]
    fn credentials_are_checked() {
        let ops = Operators::parse("# test\nann:s3cret\n\nbob:pw:with:colons\n", "f").unwrap();
        assert_eq!(ops.check(Some(&basic("ann:s3cret"))), Some("ann"));
        assert_eq!(ops.check(Some(&basic("bob:pw:with:colons"))), Some("bob"));
        for bad in [
            "ann:s3cre",
            "ann:s3cret2",
            "ann:",
            "bob:s3cret",
            "eve:s3cret",
            "ann",
        ] {
            assert_eq!(ops.check(Some(&basic(bad))), None, "{bad}");
        }
        assert_eq!(ops.check(None), None);
        assert_eq!(ops.check(Some(b"Bearer x")), None);
        assert_eq!(ops.check(Some(b"Basic !!!")), None);
        assert!(
            !format!("{ops:?}").contains("s3cret"),
            "no password in Debug"
        );
    }

    #[test]
    fn bad_files_are_refused_with_the_line() {
        for (text, says) in [
            ("", "no user"),
            ("ann\n", "f:1"),
            ("ann:\n", "empty password"),
            ("a/b:pw\n", "f:1"),
            ("ann:x\nann:y\n", "twice"),
        ] {
            let e = Operators::parse(text, "f").unwrap_err();
            assert!(e.contains(says), "{text:?}: {e}");
        }
    }
}
