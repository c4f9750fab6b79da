//! The input generator of the fuzz targets: seeded, structure-aware mutations of valid
//! seeds (byte flips, truncation, splicing, hostile tokens in place of numbers, deep
//! nesting, long strings, JSON and TOML tree edits with wrong types and duplicate keys)
//! plus purely random bytes, and the runner that checks each input under
//! `catch_unwind` and fails with the input escaped.

use std::panic::{AssertUnwindSafe, catch_unwind};

use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

/// Inputs per target: `MARKOV_FDI_FUZZ_CASES`, or `default` (10⁴ in `cargo test`).
pub fn cases(default: usize) -> usize {
    match std::env::var("MARKOV_FDI_FUZZ_CASES") {
        Ok(s) => s
            .trim()
            .parse()
            .unwrap_or_else(|_| panic!("MARKOV_FDI_FUZZ_CASES = '{s}' is not a count")),
        Err(_) => default,
    }
}

/// The input as a Rust byte-string literal body (paste into `b"..."` for a regression
/// test), cut at 4 KiB.
pub fn escaped(input: &[u8]) -> String {
    let cut = &input[..input.len().min(4096)];
    let more = if input.len() > cut.len() {
        format!(" … ({} bytes in all)", input.len())
    } else {
        String::new()
    };
    format!("b\"{}\"{more}", cut.escape_ascii())
}

/// Run `check` on `n` inputs from `generate` (seeded by `seed`), each a payload and the
/// context it is decoded in; panic with the first input that panics `check` or breaks
/// its contract (`Err(why)`). `check` says whether the decoder accepted the input; the
/// generator must make both kinds (else it tests only one side of the contract).
pub fn run<C: std::fmt::Debug>(
    target: &str,
    seed: u64,
    n: usize,
    mut generate: impl FnMut(&mut ChaCha8Rng) -> (Vec<u8>, C),
    check: impl Fn(&[u8], &C) -> Result<bool, String>,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let started = std::time::Instant::now();
    let mut accepted = 0usize;
    for case in 0..n {
        let (input, context) = generate(&mut rng);
        let outcome = catch_unwind(AssertUnwindSafe(|| check(&input, &context)));
        let why = match outcome {
            Ok(Ok(ok)) => {
                accepted += usize::from(ok);
                continue;
            }
            Ok(Err(why)) => format!("contract broken: {why}"),
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                format!("panic: {msg}")
            }
        };
        panic!(
            "{target}, case {case} of {n} (seed {seed}): {why}\ncontext: {context:?}\ninput: {}",
            escaped(&input)
        );
    }
    // Printed for the README's table, not asserted (timing is no test result).
    eprintln!(
        "{target}: {n} inputs ({accepted} accepted) in {:.2?}",
        started.elapsed()
    );
    assert!(
        n < 1000 || (accepted > 0 && accepted < n),
        "{target}: {accepted} of {n} inputs accepted: the generator is one-sided"
    );
}

/// Hostile tokens put in place of numbers, values and anywhere in the text.
pub const TOKENS: &[&str] = &[
    "0",
    "-0",
    "-0.0",
    "1",
    "-1",
    "2",
    "0.5",
    "1e308",
    "-1e308",
    "1.7976931348623157e308",
    "1e309",
    "-1e999",
    "5e-324",
    "1e-400",
    "4294967295",
    "4294967296",
    "65535",
    "65536",
    "9007199254740993",
    "9223372036854775807",
    "9223372036854775808",
    "-9223372036854775808",
    "-9223372036854775809",
    "18446744073709551615",
    "18446744073709551616",
    "340282366920938463463374607431768211456",
    "NaN",
    "nan",
    "-nan",
    "inf",
    "-inf",
    "Infinity",
    "\"NaN\"",
    "\"inf\"",
    "\"-Infinity\"",
    "\"1e999\"",
    "\" 0.3 \"",
    "null",
    "true",
    "false",
    "[]",
    "{}",
    "[[]]",
    "[[[]]]",
    "\"\"",
    "\"a_row1\"",
    "\"\\u0000\"",
    "\"\\ud800\"",
    "\"\\uDFFF\\uD800\"",
    "\"\u{10FFFF}\"",
    "\u{feff}",
    "\u{0}",
    "0x10",
    "1_000",
    "+1",
    ".5",
    "1.",
    "00",
    "1e",
    "--1",
    "#",
    "\n",
    "\r\n",
    ",",
    ":",
    "-",
    "=",
    "'",
    "\"\"\"",
    "[",
    "]",
    "{",
    "}",
    "\"",
    "\\",
];

/// Characters of JSON, TOML and data text, for random inputs that get past a tokenizer.
const ALPHABET: &[u8] = b"{}[]\":,.-+eE0123456789 \n\t#=_abkltuy0MFIO\\";

/// A seeded mutator over a set of valid seeds.
pub struct Mutator {
    seeds: Vec<Vec<u8>>,
}

impl Mutator {
    /// A mutator of `seeds` (at least one).
    pub fn new(seeds: Vec<Vec<u8>>) -> Self {
        assert!(!seeds.is_empty(), "a mutator needs a seed");
        Self { seeds }
    }

    /// A seed, unchanged.
    pub fn seed(&self, rng: &mut ChaCha8Rng) -> Vec<u8> {
        self.seeds[rng.random_range(0..self.seeds.len())].clone()
    }

    /// One input: 1 in 16 purely random bytes, else a seed under 1 to 4 byte-level
    /// mutations (1 in 32 left valid).
    pub fn input(&self, rng: &mut ChaCha8Rng) -> Vec<u8> {
        match rng.random_range(0..32) {
            0 => self.seed(rng),
            1 => random_bytes(rng, 0..256),
            2 => (0..rng.random_range(0..128))
                .map(|_| ALPHABET[rng.random_range(0..ALPHABET.len())])
                .collect(),
            _ => {
                let mut b = self.seed(rng);
                self.mutate_n(&mut b, rng);
                b
            }
        }
    }

    /// 1 (half of the time) to 4 byte-level mutations of `b`.
    pub fn mutate_n(&self, b: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
        let n = if rng.random_bool(0.5) {
            1
        } else {
            rng.random_range(2..=4)
        };
        for _ in 0..n {
            self.mutate(b, rng);
        }
    }

    /// One byte-level mutation.
    pub fn mutate(&self, b: &mut Vec<u8>, rng: &mut ChaCha8Rng) {
        let at = |rng: &mut ChaCha8Rng, b: &[u8]| rng.random_range(0..=b.len());
        match rng.random_range(0..12) {
            0 if !b.is_empty() => {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
            1 if !b.is_empty() => {
                let i = rng.random_range(0..b.len());
                b[i] = *[0u8, 0xFF, 0x7F, 0x80, b'"', b'\\', b'-', b'0', b'9', b'e']
                    .choose(rng)
                    .unwrap_or(&0);
            }
            2 => {
                let i = at(rng, b);
                b.truncate(i);
            }
            3 => {
                let (i, j) = range(rng, b.len());
                b.drain(i..j);
            }
            4 => {
                let (i, j) = range(rng, b.len());
                let copy = b[i..j].to_vec();
                let k = at(rng, b);
                b.splice(k..k, copy);
            }
            5 => {
                let other = self.seed(rng);
                let (i, j) = range(rng, other.len());
                let (k, l) = range(rng, b.len());
                b.splice(k..l, other[i..j].iter().copied());
            }
            6 | 7 => {
                // A number (digit run) replaced by a hostile token or an ordinary number.
                let numbers = number_spans(b);
                let ordinary = if rng.random_bool(0.5) {
                    format!("{}", rng.random::<f64>() * 4.0 - 2.0)
                } else {
                    format!("{}", rng.random_range(0..40))
                };
                let tok = if rng.random_bool(0.5) {
                    ordinary.as_bytes()
                } else {
                    TOKENS.choose(rng).unwrap_or(&"0").as_bytes()
                };
                match numbers.choose(rng) {
                    Some(&(i, j)) => drop(b.splice(i..j, tok.iter().copied())),
                    None => {
                        let k = at(rng, b);
                        b.splice(k..k, tok.iter().copied());
                    }
                }
            }
            8 => {
                let tok = TOKENS.choose(rng).unwrap_or(&"0").as_bytes();
                let k = at(rng, b);
                b.splice(k..k, tok.iter().copied());
            }
            9 => {
                // Deep nesting around a span.
                let depth = *[2usize, 64, 127, 128, 129, 1000, 20_000]
                    .choose(rng)
                    .unwrap_or(&2);
                let (i, j) = range(rng, b.len());
                let (open, close) = if rng.random_bool(0.5) {
                    (b'[', b']')
                } else {
                    (b'{', b'}')
                };
                let inner = b[i..j].to_vec();
                let mut nested = vec![open; depth];
                nested.extend(inner);
                nested.extend(std::iter::repeat_n(close, depth));
                b.splice(i..j, nested);
            }
            10 => {
                // A long string or number.
                let len = *[256usize, 4096, 70_000].choose(rng).unwrap_or(&256);
                let fill = *[b'a', b'9', b' ', b'\\'].choose(rng).unwrap_or(&b'a');
                let mut s = vec![b'"'];
                s.extend(std::iter::repeat_n(fill, len));
                s.push(b'"');
                if fill == b'9' && rng.random_bool(0.5) {
                    s.retain(|&c| c != b'"');
                }
                let k = at(rng, b);
                b.splice(k..k, s);
            }
            _ => {
                let k = at(rng, b);
                let junk = random_bytes(rng, 1..8);
                b.splice(k..k, junk);
            }
        }
    }
}

/// Random bytes, their count drawn from `len`.
pub fn random_bytes(rng: &mut ChaCha8Rng, len: std::ops::Range<usize>) -> Vec<u8> {
    let n = rng.random_range(len);
    (0..n).map(|_| rng.random()).collect()
}

fn range(rng: &mut ChaCha8Rng, len: usize) -> (usize, usize) {
    let i = rng.random_range(0..=len);
    let j = rng.random_range(i..=len.min(i + 64));
    (i, j)
}

/// Byte spans of the numbers in text (a digit with the sign, dots and exponent around it).
fn number_spans(b: &[u8]) -> Vec<(usize, usize)> {
    let num = |c: u8| c.is_ascii_digit() || matches!(c, b'.' | b'e' | b'E' | b'+' | b'-');
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_digit() || (b[i] == b'-' && b.get(i + 1).is_some_and(u8::is_ascii_digit)) {
            let start = i;
            while i < b.len() && num(b[i]) {
                i += 1;
            }
            out.push((start, i));
        } else {
            i += 1;
        }
    }
    out
}

/// A hostile JSON value: extreme numbers, wrong types, deep arrays, long strings.
pub fn hostile_value(rng: &mut ChaCha8Rng) -> Value {
    use serde_json::json;
    match rng.random_range(0..14) {
        0 => Value::Null,
        1 => Value::Bool(rng.random()),
        2 => json!(
            *[0u64, 1, 2, 65_535, 65_536, u64::from(u32::MAX), u64::MAX]
                .choose(rng)
                .unwrap_or(&0)
        ),
        3 => json!(
            *[-1i64, i64::MIN, i64::MAX, -65_536]
                .choose(rng)
                .unwrap_or(&-1)
        ),
        4 => json!(
            *[
                0.0f64,
                -0.0,
                0.5,
                -0.5,
                1e308,
                -1e308,
                f64::MAX,
                f64::MIN_POSITIVE,
                5e-324,
                1e-300,
                3.0,
                1e15
            ]
            .choose(rng)
            .unwrap_or(&0.0)
        ),
        5 => json!(rng.random::<f64>() * 10.0 - 5.0),
        6 => Value::String(
            (*[
                "", "NaN", "inf", "-inf", "a_row1", "markov", "batch", "tracked", "auto:4",
                "faulty", "x/y", "*",
            ]
            .choose(rng)
            .unwrap_or(&""))
            .to_string(),
        ),
        7 => Value::String("x".repeat(*[100usize, 10_000].choose(rng).unwrap_or(&100))),
        8 => json!([]),
        9 => json!({}),
        10 => {
            let mut v = json!(1.0);
            for _ in 0..rng.random_range(1..200) {
                v = json!([v]);
            }
            v
        }
        11 => Value::Array(
            (0..rng.random_range(0..40))
                .map(|_| json!(rng.random::<f64>()))
                .collect(),
        ),
        12 => json!([[1.0, 2.0], [3.0]]),
        _ => json!({"unknown": 1}),
    }
}

/// A structure-aware edit of a JSON tree: a node replaced by a hostile value, an object
/// key removed, added or renamed, an array emptied, shortened, grown or nested.
pub fn mutate_json(v: &mut Value, rng: &mut ChaCha8Rng) {
    let node = pick(v, rng);
    match (rng.random_range(0..10), &mut *node) {
        (0, Value::Object(map)) if !map.is_empty() => {
            let i = rng.random_range(0..map.len());
            if let Some(k) = map.keys().nth(i).cloned() {
                map.remove(&k);
            }
        }
        (1, Value::Object(map)) => {
            let key = (*["schema", "k", "unknown", "format", "version", "delta", ""]
                .choose(rng)
                .unwrap_or(&"x"))
            .to_string();
            map.insert(key, hostile_value(rng));
        }
        (2, Value::Array(items)) if !items.is_empty() => {
            let n = rng.random_range(0..items.len());
            items.truncate(n);
        }
        (3, Value::Array(items)) if !items.is_empty() => {
            let i = rng.random_range(0..items.len());
            let copy = items[i].clone();
            for _ in 0..rng.random_range(1..4) {
                items.push(copy.clone());
            }
        }
        (4, _) => {
            let inner = node.take();
            *node = Value::Array(vec![inner]);
        }
        (5..=7, Value::Number(n)) => {
            let x = n.as_f64().unwrap_or(0.0);
            *node = match rng.random_range(0..3) {
                0 => serde_json::json!(rng.random_range(0..8u64)),
                1 => serde_json::json!(rng.random::<f64>() * 4.0 - 2.0),
                _ => {
                    let scale = *[-1.0, 0.0, 1e-9, 1.000_001, 2.0, 1e6, 1e300]
                        .choose(rng)
                        .unwrap_or(&-1.0);
                    serde_json::Number::from_f64(x * scale).map_or(Value::Null, Value::Number)
                }
            };
        }
        (5..=7, Value::String(_)) => {
            let names = [
                "a_row1",
                "b_row1",
                "markov",
                "none",
                "rms",
                "tracked",
                "batch",
                "a",
                "b",
                "c",
                "faulty",
                "healthy",
                "transient",
            ];
            *node = Value::String((*names.choose(rng).unwrap_or(&"")).to_string());
        }
        _ => *node = hostile_value(rng),
    }
}

/// A random node of the tree: each level descended into with probability 7/8 (most
/// edits land on leaves, where a type-correct change gets past the parser).
fn pick<'a>(node: &'a mut Value, rng: &mut ChaCha8Rng) -> &'a mut Value {
    let len = match &*node {
        Value::Object(m) => m.len(),
        Value::Array(a) => a.len(),
        _ => 0,
    };
    if len == 0 || rng.random_range(0..8) == 0 {
        return node;
    }
    let i = rng.random_range(0..len);
    match node {
        Value::Object(m) => pick(m.values_mut().nth(i).expect("i < len"), rng),
        Value::Array(a) => pick(&mut a[i], rng),
        other => other,
    }
}

/// `v` as compact JSON, repeating an object key now and then (`serde_json::Value` cannot
/// hold duplicate keys, a payload can).
pub fn write_json(v: &Value, rng: &mut ChaCha8Rng, dup: f64, out: &mut Vec<u8>) {
    match v {
        Value::Object(map) => {
            out.push(b'{');
            let mut first = true;
            for (k, x) in map {
                let times = if rng.random_bool(dup) { 2 } else { 1 };
                for _ in 0..times {
                    if !first {
                        out.push(b',');
                    }
                    first = false;
                    out.extend_from_slice(&serde_json::to_vec(k).unwrap_or_default());
                    out.push(b':');
                    write_json(x, rng, dup, out);
                }
            }
            out.push(b'}');
        }
        Value::Array(items) => {
            out.push(b'[');
            for (i, x) in items.iter().enumerate() {
                if i > 0 {
                    out.push(b',');
                }
                write_json(x, rng, dup, out);
            }
            out.push(b']');
        }
        leaf => out.extend_from_slice(&serde_json::to_vec(leaf).unwrap_or_default()),
    }
}

/// One input of a JSON decoder from JSON seeds: half tree edits (1 half of the time, up
/// to 3, written with an occasional duplicate key), half byte-level mutations.
pub fn json_input(mutator: &Mutator, trees: &[Value], rng: &mut ChaCha8Rng) -> Vec<u8> {
    if trees.is_empty() || rng.random_bool(0.5) {
        return mutator.input(rng);
    }
    let mut v = trees[rng.random_range(0..trees.len())].clone();
    let edits = if rng.random_bool(0.5) {
        1
    } else {
        rng.random_range(2..=3)
    };
    for _ in 0..edits {
        mutate_json(&mut v, rng);
    }
    let mut out = Vec::new();
    write_json(&v, rng, 0.02, &mut out);
    if rng.random_bool(0.2) {
        mutator.mutate(&mut out, rng);
    }
    out
}

/// A hostile TOML value: integers at the i64 ends, NaN and infinities (TOML has them),
/// wrong types, matrices of other shapes.
fn hostile_toml(rng: &mut ChaCha8Rng) -> toml::Value {
    use toml::Value as T;
    match rng.random_range(0..10) {
        0 => T::Integer(
            *[
                0i64,
                1,
                -1,
                2,
                3,
                64,
                1 << 20,
                1 << 32,
                1 << 62,
                i64::MAX,
                i64::MIN,
            ]
            .choose(rng)
            .unwrap_or(&0),
        ),
        1 => T::Float(
            *[
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                0.0,
                -0.0,
                1e308,
                -1e308,
                5e-324,
                0.5,
                1.5,
                -2.0,
            ]
            .choose(rng)
            .unwrap_or(&0.0),
        ),
        2 => T::Float(rng.random::<f64>() * 4.0 - 2.0),
        3 => T::String(
            (*[
                "", "auto", "a", "b", "c", "uniform", "prbs", "sequence", "gaussian", "rms",
                "batch", "x/y",
            ]
            .choose(rng)
            .unwrap_or(&""))
            .to_string(),
        ),
        4 => T::Boolean(rng.random()),
        5 => T::Array(Vec::new()),
        6 => T::Array(vec![T::Array(Vec::new())]),
        7 => {
            let n = rng.random_range(1..5);
            let m = rng.random_range(0..5);
            T::Array(
                (0..n)
                    .map(|_| {
                        T::Array(
                            (0..m)
                                .map(|_| T::Float(rng.random::<f64>() - 0.5))
                                .collect(),
                        )
                    })
                    .collect(),
            )
        }
        8 => T::Table(toml::Table::new()),
        _ => T::Array(vec![T::Integer(1), T::String("x".into())]),
    }
}

/// A structure-aware edit of a TOML tree: a value replaced, a key removed or added, an
/// array shortened or grown, a number scaled.
pub fn mutate_toml(table: &mut toml::Table, rng: &mut ChaCha8Rng) {
    use toml::Value as T;
    let mut node: &mut toml::Table = table;
    // Descend through sub-tables (and arrays of tables) now and then.
    for _ in 0..3 {
        if rng.random_bool(0.3) || node.is_empty() {
            break;
        }
        let i = rng.random_range(0..node.len());
        let key = node.keys().nth(i).cloned().unwrap_or_default();
        let is_table = matches!(node.get(&key), Some(T::Table(_)))
            || matches!(node.get(&key), Some(T::Array(a)) if matches!(a.first(), Some(T::Table(_))));
        if !is_table {
            break;
        }
        node = match node.get_mut(&key) {
            Some(T::Table(t)) => t,
            Some(T::Array(a)) => match a.first_mut() {
                Some(T::Table(t)) => t,
                _ => return,
            },
            _ => return,
        };
    }
    let keys: Vec<String> = node.keys().cloned().collect();
    let key = keys.choose(rng).cloned().unwrap_or_else(|| "x".into());
    match rng.random_range(0..6) {
        0 => {
            node.remove(&key);
        }
        1 => {
            let name = (*[
                "unknown",
                "name",
                "order",
                "max_order",
                "interval",
                "allow_unstable",
                "seed",
                "hold",
                "bits",
            ]
            .choose(rng)
            .unwrap_or(&"x"))
            .to_string();
            node.insert(name, hostile_toml(rng));
        }
        2 => match node.get_mut(&key) {
            Some(T::Array(a)) if !a.is_empty() => {
                if rng.random_bool(0.5) {
                    a.truncate(rng.random_range(0..a.len()));
                } else {
                    let copy = a[rng.random_range(0..a.len())].clone();
                    a.push(copy);
                }
            }
            Some(T::Float(x)) => {
                *x *= *[-1.0, 0.0, 1e-9, 2.0, 1e6, 1e308]
                    .choose(rng)
                    .unwrap_or(&-1.0)
            }
            Some(T::Integer(x)) => {
                *x = x.wrapping_mul(*[-1i64, 0, 2, 1000, 1 << 40].choose(rng).unwrap_or(&-1))
            }
            _ => {
                node.insert(key, hostile_toml(rng));
            }
        },
        _ => {
            node.insert(key, hostile_toml(rng));
        }
    }
}
