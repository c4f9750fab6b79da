//! Fuzzed decoders (issue 8, item 7): the io payloads, fault commands, the model file,
//! data files and column selections, every bus message and the TOML configuration, each
//! fed `MARKOV_FDI_FUZZ_CASES` inputs (10⁴ by default; the README's command runs 10⁶ in
//! release) from a seeded generator: structure-aware mutations of valid seeds made by
//! the library's own encoders, plus random bytes (tests/fuzz/mutate.rs). Each input
//! runs under `catch_unwind`; a panic or a broken contract fails the test with the
//! input as a byte string. Crashes found are kept below as named regression tests.

mod common;
#[path = "fuzz/mutate.rs"]
mod mutate;

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::sync::{Arc, OnceLock};

use markov_fdi::config::{Config, PAPER_TOML};
use markov_fdi::estimator::model_file::{FaultModel, MODEL_FORMAT, MODEL_VERSION, ModelFileError};
use markov_fdi::estimator::pipeline::Estimator;
use markov_fdi::message::{
    Alarm, DeltaValue, DiagnoserStatus, ErrorReply, Estimate, FaultAck, FaultCommand, HealthState,
    IoSample, MatrixList, ModelInfo, PlantCounters, PlantStatus, Schema, Thresholds, Totals, Truth,
};
use markov_fdi::numeric::ident::IdentPath;
use markov_fdi::numeric::sim::Plant;
use markov_fdi::numeric::window::Samples;
use markov_fdi::offline::data::{DataOptions, IoData, MAX_COLUMNS, parse_columns};
use markov_fdi::service::plant::apply_command;
use markov_fdi::service::wire::write_json_sample;
use markov_fdi::service::wire::{
    BINARY_HEADER, BINARY_MAGIC, Form, IoDecoder, MAX_BATCH, WireError, count_samples,
    write_binary_batch, write_json_batch,
};
use mutate::{Mutator, cases, json_input, mutate_toml, run};
use rand::seq::IndexedRandom;
use rand::{Rng, RngCore};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

/// Inputs per target in `cargo test` (the whole binary stays under ~30 s on 2 cores).
const DEFAULT_CASES: usize = 10_000;

/// `Err(format!(..))` unless `cond`.
macro_rules! ensure {
    ($cond:expr, $($why:tt)+) => {
        if !$cond {
            return Err(format!($($why)+));
        }
    };
}

fn paper() -> &'static Config {
    static PAPER: OnceLock<Config> = OnceLock::new();
    PAPER.get_or_init(Config::paper)
}

// ---------------------------------------------------------------------------------------
// io payloads

/// A value of an io sample: mostly ordinary, sometimes extreme but finite.
fn sample_value(rng: &mut ChaCha8Rng) -> f64 {
    match rng.random_range(0..8) {
        0 => *[0.0, -0.0, 1e308, -1e308, 5e-324, f64::MAX, 1e-300]
            .choose(rng)
            .unwrap(),
        _ => rng.random::<f64>() * 20.0 - 10.0,
    }
}

/// Valid payloads of every form, for several (m, l).
fn io_seeds(rng: &mut ChaCha8Rng) -> Vec<Vec<u8>> {
    let mut seeds = Vec::new();
    for (m, l) in [(1, 1), (1, 1), (2, 1), (1, 3), (2, 2)] {
        for n in [1usize, 2, 5] {
            let values: Vec<f64> = (0..n * (m + l)).map(|_| sample_value(rng)).collect();
            let k0 = *[0u64, 7, u64::MAX - 1].choose(rng).unwrap();
            let mut out = Vec::new();
            write_json_sample(&mut out, k0, 0.25, &values[..m], &values[m..m + l]);
            seeds.push(out.clone());
            // With the optional schema field first.
            let mut with_schema = b"{\"schema\":1,".to_vec();
            with_schema.extend_from_slice(&out[1..]);
            seeds.push(with_schema);
            out.clear();
            write_json_batch(&mut out, k0, m, l, &values);
            seeds.push(out.clone());
            out.clear();
            write_binary_batch(&mut out, k0, m, l, &values);
            seeds.push(out);
        }
    }
    seeds
}

/// A binary batch with hostile header fields; the length fits them half of the time.
fn binary_input(rng: &mut ChaCha8Rng) -> Vec<u8> {
    let pick16 = |rng: &mut ChaCha8Rng| *[0u16, 1, 1, 2, 3, 0xFFFF].choose(rng).unwrap();
    let (m, l) = (pick16(rng), pick16(rng));
    let n = *[0u32, 1, 2, 3, 65_536, 65_537, u32::MAX]
        .choose(rng)
        .unwrap();
    let mut p = BINARY_MAGIC.to_vec();
    p.push(if rng.random_range(0..8) == 0 { 2 } else { 1 });
    p.push(u8::from(rng.random_range(0..8) == 0));
    p.extend_from_slice(&m.to_le_bytes());
    p.extend_from_slice(&l.to_le_bytes());
    p.extend_from_slice(&[0, u8::from(rng.random_range(0..8) == 0)]);
    p.extend_from_slice(&n.to_le_bytes());
    p.extend_from_slice(&rng.next_u64().to_le_bytes());
    let values = usize::from(m + l.min(0xFFFF - m)) * n as usize;
    let count = if values <= 64 && rng.random_bool(0.5) {
        values
    } else {
        rng.random_range(0..16)
    };
    for _ in 0..count {
        // Any bit pattern: NaN, infinities and subnormals included.
        let bits = if rng.random_bool(0.5) {
            rng.next_u64()
        } else {
            sample_value(rng).to_bits()
        };
        p.extend_from_slice(&bits.to_le_bytes());
    }
    p
}

fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// The decoder's contract for one payload, with `dec` reused from earlier payloads as
/// the worker reuses it.
fn check_io(dec: &mut IoDecoder, p: &[u8], m: usize, l: usize) -> Result<bool, String> {
    let got = dec.decode(p, m, l);
    let mut fresh = IoDecoder::new();
    let again = fresh.decode(p, m, l);
    ensure!(got == again, "reused decoder: {got:?}, fresh: {again:?}");
    let count = count_samples(p, m, l);
    match got {
        Ok(form) => {
            let n = dec.len();
            ensure!(
                (1..=MAX_BATCH).contains(&n) && !dec.is_empty(),
                "{n} samples"
            );
            ensure!(count == n, "count_samples {count}, decoded {n}");
            ensure!(form != Form::Sample || n == 1, "a sample of {n}");
            ensure!(
                p.starts_with(&BINARY_MAGIC) == (form == Form::Binary),
                "form {form:?}"
            );
            for i in 0..n {
                ensure!(dec.k(i) == dec.k(0).wrapping_add(i as u64), "k({i})");
                ensure!(fresh.k(i) == dec.k(i), "k({i}) of the fresh decoder");
                let (u, y) = (dec.u(i), dec.y(i));
                ensure!(
                    same_bits(u, fresh.u(i)) && same_bits(y, fresh.y(i)),
                    "sample {i} differs from the fresh decoder's"
                );
                if form == Form::Binary {
                    ensure!(u.len() == m && y.len() == l, "binary row {i} of {m}, {l}");
                } else {
                    // JSON has no non-finite numbers (binary NaN is the estimator's to refuse).
                    ensure!(
                        u.iter().chain(y).all(|v| v.is_finite()),
                        "non-finite value in sample {i}"
                    );
                }
            }
            reencode(dec, form, p, m, l)?;
            Ok(true)
        }
        Err(WireError::Malformed(why)) => {
            ensure!(!why.is_empty(), "malformed without a reason");
            ensure!(dec.is_empty(), "samples left after an error");
            ensure!(count == 1, "a malformed message counted as {count}");
            Ok(false)
        }
        Err(WireError::Dimension {
            n,
            m: hm,
            l: hl,
            want_m,
            want_l,
        }) => {
            ensure!(p.starts_with(&BINARY_MAGIC), "dimension error of JSON");
            ensure!((want_m, want_l) == (m, l), "wants {want_m}, {want_l}");
            ensure!((hm, hl) != (m, l), "dimension error with the plant's sizes");
            ensure!((1..=MAX_BATCH).contains(&n), "n = {n}");
            ensure!(
                p.len() == BINARY_HEADER + 8 * n * (hm + hl),
                "length {}",
                p.len()
            );
            ensure!(count == n, "count_samples {count}, n {n}");
            ensure!(dec.is_empty(), "samples left after an error");
            Ok(false)
        }
    }
}

/// A decoded message written again by the library's encoders decodes to the same
/// samples (a binary batch to the very same bytes).
fn reencode(dec: &IoDecoder, form: Form, p: &[u8], m: usize, l: usize) -> Result<(), String> {
    let n = dec.len();
    let (mu, ly) = (dec.u(0).len(), dec.y(0).len());
    if (0..n).any(|i| dec.u(i).len() != mu || dec.y(i).len() != ly) || mu + ly == 0 {
        return Ok(()); // Ragged rows: the estimator refuses them; no encoder writes them.
    }
    let values: Vec<f64> = (0..n)
        .flat_map(|i| dec.u(i).iter().chain(dec.y(i)).copied())
        .collect();
    let mut out = Vec::new();
    match form {
        Form::Binary => {
            write_binary_batch(&mut out, dec.k(0), m, l, &values);
            ensure!(out == p, "binary batch not rewritten to the same bytes");
            return Ok(());
        }
        Form::JsonBatch => write_json_batch(&mut out, dec.k(0), mu, ly, &values),
        Form::Sample => write_json_sample(&mut out, dec.k(0), 0.0, dec.u(0), dec.y(0)),
    }
    let mut d2 = IoDecoder::new();
    ensure!(
        d2.decode(&out, mu, ly) == Ok(form),
        "re-encoded {form:?} refused"
    );
    ensure!(
        d2.len() == n && d2.k(0) == dec.k(0),
        "re-encoded length or k"
    );
    for i in 0..n {
        ensure!(
            same_bits(d2.u(i), dec.u(i)) && same_bits(d2.y(i), dec.y(i)),
            "re-encoded sample {i} differs"
        );
    }
    Ok(())
}

#[test]
fn fuzz_io_payloads() {
    let mut rng = common::rng(1);
    let seeds = io_seeds(&mut rng);
    let trees: Vec<Value> = seeds
        .iter()
        .filter_map(|s| serde_json::from_slice(s).ok())
        .collect();
    let mutator = Mutator::new(seeds);
    let dec = RefCell::new(IoDecoder::new());
    run(
        "io payloads",
        11,
        cases(DEFAULT_CASES),
        |rng| {
            let dims = if rng.random_bool(0.75) {
                (1, 1)
            } else {
                (rng.random_range(0..4), rng.random_range(0..4))
            };
            let p = match rng.random_range(0..8) {
                0 => binary_input(rng),
                1..=3 => json_input(&mutator, &trees, rng),
                _ => mutator.input(rng),
            };
            (p, dims)
        },
        |p, &(m, l)| check_io(&mut dec.borrow_mut(), p, m, l),
    );
}

// ---------------------------------------------------------------------------------------
// fault commands

fn command_seeds() -> Vec<Vec<u8>> {
    let text = |t: &str| DeltaValue::from_text(t);
    let mut cmds = vec![
        FaultCommand::set("a_row1", 0.3),
        FaultCommand::set("a_row1", -1.2).for_samples(10),
        FaultCommand::set("a_row1", 0.0).for_samples(1),
        FaultCommand::set("b_row1", 0.1),
        FaultCommand::clear_all(),
        FaultCommand {
            direction: Some("a_row1".into()),
            ..FaultCommand::clear_all()
        },
    ];
    for t in ["NaN", "inf", "-inf", " 0.2 ", "x", "1e999"] {
        cmds.push(FaultCommand {
            delta: Some(text(t)),
            ..FaultCommand::set("a_row1", 0.0)
        });
    }
    let mut seeds: Vec<Vec<u8>> = cmds
        .iter()
        .map(|c| serde_json::to_vec(c).unwrap())
        .collect();
    seeds.push(br#"{"direction": "a_row1", "delta": "0.3", "duration_samples": 5}"#.to_vec());
    seeds
}

/// Paper plants at sample 0 and at sample 3.
fn command_plants() -> Vec<Plant> {
    let mut p0 = paper().plant(0).unwrap();
    let p3 = {
        let (mut u, mut y) = ([0.0], [0.0]);
        let mut p = p0.clone();
        for _ in 0..3 {
            p.step(&mut u, &mut y);
        }
        p
    };
    p0.set_fault("a_row1", 0.1).unwrap();
    vec![paper().plant(0).unwrap(), p0, p3]
}

fn check_command(p: &[u8], base: &Plant) -> Result<bool, String> {
    let config = paper();
    let parsed = serde_json::from_slice::<FaultCommand>(p);
    let mut plant = base.clone();
    let reply = apply_command(config, &mut plant, p);
    let before = base.deltas();
    let k = base.k();
    let cmd = match parsed {
        Err(e) => {
            ensure!(!e.to_string().is_empty(), "parse error without a reason");
            ensure!(
                matches!(&reply, Err(why) if why.starts_with("malformed command")),
                "unparsable command answered {reply:?}"
            );
            ensure!(
                plant.deltas() == before,
                "a malformed command changed the plant"
            );
            return Ok(false);
        }
        Ok(cmd) => cmd,
    };
    let back: FaultCommand = serde_json::from_slice(&serde_json::to_vec(&cmd).unwrap())
        .map_err(|e| format!("{cmd:?} does not read back: {e}"))?;
    ensure!(back == cmd, "{cmd:?} reads back as {back:?}");
    // The public checks the plant runs.
    let value = cmd.delta.as_ref().map(DeltaValue::value);
    if let Some(Err(why)) = &value {
        ensure!(
            !why.is_empty() && matches!(cmd.delta, Some(DeltaValue::Text(_))),
            "value() refused {:?} without a reason",
            cmd.delta
        );
    }
    if let (Some(name), Some(Ok(x))) = (&cmd.direction, &value)
        && config.check_delta(name, *x).is_ok()
    {
        let spec = config
            .fault(name)
            .ok_or("check_delta took an unknown direction")?;
        ensure!(
            x.is_finite() && (*x == 0.0 || spec.stable.contains(*x)),
            "check_delta took {x} for {name}"
        );
    }
    let accepted = reply.is_ok();
    match reply {
        Ok(ack) => {
            ensure!(ack.ok && ack.from_k == k, "ack {ack:?} at k = {k}");
            let now: BTreeMap<String, f64> = plant
                .directions()
                .iter()
                .zip(plant.deltas())
                .map(|(d, &v)| (d.name.clone(), v))
                .collect();
            ensure!(ack.applied == now, "ack {:?}, plant {now:?}", ack.applied);
            ensure!(ack.applied.values().all(|v| v.is_finite()), "non-finite δ");
            let back: FaultAck = serde_json::from_slice(&serde_json::to_vec(&ack).unwrap())
                .map_err(|e| e.to_string())?;
            ensure!(back == ack, "ack reads back as {back:?}");
            if cmd.clear {
                ensure!(
                    cmd.delta.is_none() && ack.until_k.is_none(),
                    "clear {cmd:?}"
                );
                for (name, v) in &ack.applied {
                    if cmd.direction.as_deref().is_none_or(|d| d == name) {
                        ensure!(*v == 0.0, "{name} not cleared");
                    }
                }
            } else {
                let name = cmd
                    .direction
                    .as_deref()
                    .ok_or("applied without direction")?;
                let x = match value {
                    Some(Ok(x)) => x,
                    _ => return Err(format!("applied without a delta: {cmd:?}")),
                };
                ensure!(ack.applied.get(name) == Some(&x), "{name} is not {x}");
                ensure!(
                    config.check_delta(name, x).is_ok(),
                    "applied a refused δ {x}"
                );
                let want = cmd.duration_samples.map(|d| k.checked_add(d));
                ensure!(
                    want.is_none_or(|w| w.is_some() && w == ack.until_k),
                    "until_k {:?} for k = {k} and duration {:?}",
                    ack.until_k,
                    cmd.duration_samples
                );
                ensure!(ack.until_k.is_none_or(|u| u > k), "until_k before from_k");
            }
        }
        Err(why) => {
            ensure!(!why.is_empty(), "refused without a reason");
            ensure!(
                plant.deltas() == before,
                "a refused command changed the plant"
            );
        }
    }
    Ok(accepted)
}

#[test]
fn fuzz_fault_commands() {
    let seeds = command_seeds();
    let trees: Vec<Value> = seeds
        .iter()
        .map(|s| serde_json::from_slice(s).unwrap())
        .collect();
    let mutator = Mutator::new(seeds);
    let plants = command_plants();
    run(
        "fault commands",
        12,
        cases(DEFAULT_CASES),
        |rng| {
            let i = rng.random_range(0..plants.len());
            (json_input(&mutator, &trees, rng), i)
        },
        |p, &i| check_command(p, &plants[i]),
    );
}

// ---------------------------------------------------------------------------------------
// model file

/// A small model for the paper's config (same plant, directions and identification,
/// fewer training points and calibration windows), trained once per process.
fn small_model() -> &'static FaultModel {
    static MODEL: OnceLock<FaultModel> = OnceLock::new();
    MODEL.get_or_init(|| {
        let mut t: toml::Table = toml::from_str(PAPER_TOML).unwrap();
        let set = |t: &mut toml::Table, path: &[&str], v: toml::Value| {
            let mut node = t;
            for p in &path[..path.len() - 1] {
                node = node
                    .get_mut(*p)
                    .and_then(toml::Value::as_table_mut)
                    .unwrap();
            }
            node.insert(path[path.len() - 1].to_string(), v);
        };
        use toml::Value::{Float, Integer};
        set(&mut t, &["training", "points"], Integer(12));
        set(&mut t, &["training", "heldout_points"], Integer(4));
        set(&mut t, &["training", "network", "max_epochs"], Integer(8));
        set(&mut t, &["training", "network", "hidden"], Integer(3));
        set(&mut t, &["detection", "false_alarm"], Float(0.1));
        set(&mut t, &["detection", "calibration_windows"], Integer(100));
        let config = Config::from_toml(&toml::to_string(&t).unwrap()).unwrap();
        markov_fdi::offline::training::train::train_model(&config, |_, _| {}).unwrap()
    })
}

/// A model accepted for the paper's config runs in an Estimator (checked on every 8th
/// accepted model: a window takes 24 pushes).
fn check_estimator(model: &FaultModel) -> Result<(), String> {
    let config = paper();
    let mut est = Estimator::new(config, model)
        .map_err(|e| format!("accepted for the paper config, refused by Estimator: {e}"))?;
    let mut plant = config.plant(3).unwrap();
    let (mut u, mut y) = ([0.0], [0.0]);
    for _ in 0..est.window_len() + 1 {
        let k = plant.step(&mut u, &mut y);
        let e = est.push(k, &u, &y).map_err(|e| format!("push: {e}"))?;
        ensure!(e.k == k, "estimate of k {} for {k}", e.k);
    }
    Ok(())
}

fn check_model(p: &[u8], accepted: &RefCell<usize>) -> Result<bool, String> {
    let text = String::from_utf8_lossy(p);
    let model = match FaultModel::from_json(&text) {
        Ok(model) => model,
        Err(e) => {
            ensure!(!e.to_string().is_empty(), "refused without a reason");
            return Ok(false);
        }
    };
    let f = &model.features;
    ensure!(
        model.format == MODEL_FORMAT && model.version == MODEL_VERSION,
        "format {}",
        model.format
    );
    let count = f
        .k_max
        .checked_mul(f.n_inputs)
        .and_then(|x| x.checked_mul(f.n_outputs));
    ensure!(
        f.kind == "markov" && count == Some(f.count) && f.count > 0,
        "features {f:?}"
    );
    ensure!(!model.directions.is_empty(), "no directions");
    for d in &model.directions {
        ensure!(
            d.network.n_inputs() == f.count && d.network.n_outputs() == 1,
            "network of {}",
            d.name
        );
        ensure!(d.network.validate().is_ok(), "invalid network {}", d.name);
    }
    let again = model.to_json().map_err(|e| format!("to_json: {e}"))?;
    let back = FaultModel::from_json(&again).map_err(|e| format!("written file refused: {e}"))?;
    ensure!(
        back == model,
        "the written file reads back as another model"
    );
    if model.check_against(paper()).is_ok() {
        let mut n = accepted.borrow_mut();
        *n += 1;
        if *n % 8 == 1 {
            check_estimator(&model)?;
        }
    }
    Ok(true)
}

#[test]
fn fuzz_model_file() {
    let model = small_model();
    let pretty = model.to_json().unwrap();
    let tree: Value = serde_json::from_str(&pretty).unwrap();
    let seeds = vec![pretty.into_bytes(), serde_json::to_vec(model).unwrap()];
    let mutator = Mutator::new(seeds);
    let trees = [tree];
    let accepted = RefCell::new(0);
    run(
        "model file",
        13,
        cases(DEFAULT_CASES),
        |rng| {
            // Mostly tree edits: byte edits of a 10 KB file are nearly all syntax errors.
            let p = if rng.random_bool(0.8) {
                json_input(&Mutator::new(vec![b"{}".to_vec()]), &trees, rng)
            } else {
                mutator.input(rng)
            };
            (p, ())
        },
        |p, ()| check_model(p, &accepted),
    );
    assert!(
        *accepted.borrow() > 0,
        "no mutated model was accepted: the generator is too destructive"
    );
}

// ---------------------------------------------------------------------------------------
// data files and column selections

fn data_seeds(rng: &mut ChaCha8Rng) -> Vec<Vec<u8>> {
    let mut seeds = vec![
        include_bytes!("data/paper_eq18.dat").to_vec(),
        b"time, u, y\n# comment\n0, 1.5, 2\n1 2.5 3 # trailing\n\n2,3.5,4\n".to_vec(),
        b"u1,u2,y1\r\n1,2,3\r\n4,5,6\r\n".to_vec(),
    ];
    for (m, l) in [(1, 1), (2, 1), (1, 2)] {
        let t = rng.random_range(1..6);
        let values = (0..t * (m + l)).map(|_| sample_value(rng)).collect();
        seeds.push(
            IoData::from_values(m, l, values)
                .unwrap()
                .to_text()
                .into_bytes(),
        );
    }
    seeds
}

fn data_options(rng: &mut ChaCha8Rng) -> DataOptions {
    let small = |rng: &mut ChaCha8Rng| rng.random_range(0..4);
    let (n_inputs, n_outputs) = match rng.random_range(0..16) {
        0..8 => (1, 1),
        8..14 => (small(rng), small(rng)),
        // As `identify --inputs N --outputs N` may give them.
        _ => (usize::MAX, *[0, 1, usize::MAX].choose(rng).unwrap()),
    };
    let columns = match rng.random_range(0..4) {
        0 => {
            let width = n_inputs.saturating_add(n_outputs).min(6);
            let len = if rng.random_bool(0.8) {
                width
            } else {
                small(rng)
            };
            Some(
                (0..len)
                    .map(|_| {
                        if rng.random_range(0..16) == 0 {
                            *[usize::MAX, usize::MAX - 1, 1 << 40].choose(rng).unwrap()
                        } else {
                            rng.random_range(0..6)
                        }
                    })
                    .collect(),
            )
        }
        _ => None,
    };
    let skip_rows = match rng.random_range(0..8) {
        0 => rng.random_range(1..4),
        1 => usize::MAX,
        _ => 0,
    };
    DataOptions {
        n_inputs,
        n_outputs,
        columns,
        skip_rows,
    }
}

fn check_data(p: &[u8], opts: &DataOptions) -> Result<bool, String> {
    let text = String::from_utf8_lossy(p);
    let data = match IoData::parse(&text, opts) {
        Ok(data) => data,
        Err(e) => {
            ensure!(!e.to_string().is_empty(), "refused without a reason");
            return Ok(false);
        }
    };
    let width = opts.n_inputs.checked_add(opts.n_outputs);
    ensure!(
        width.is_some_and(|w| w > 0),
        "accepted for m + l = {width:?}"
    );
    let width = width.unwrap_or(1);
    let v = data.values();
    ensure!(
        !v.is_empty() && v.len() % width == 0 && data.len() * width == v.len(),
        "{} values for width {width}",
        v.len()
    );
    ensure!(v.iter().all(|x| x.is_finite()), "non-finite value");
    ensure!(data.sample(data.len() - 1).len() == width, "last sample");
    let plain = DataOptions {
        n_inputs: opts.n_inputs,
        n_outputs: opts.n_outputs,
        columns: None,
        skip_rows: 0,
    };
    let back = IoData::parse(&data.to_text(), &plain).map_err(|e| format!("to_text: {e}"))?;
    ensure!(back == data, "to_text reads back as other data");
    Ok(true)
}

#[test]
fn fuzz_data_files() {
    let mut rng = common::rng(4);
    let mutator = Mutator::new(data_seeds(&mut rng));
    run(
        "data files",
        14,
        cases(DEFAULT_CASES),
        |rng| (mutator.input(rng), data_options(rng)),
        check_data,
    );
}

fn check_columns(p: &[u8]) -> Result<bool, String> {
    let spec = String::from_utf8_lossy(p);
    match parse_columns(&spec) {
        Ok(cols) => {
            ensure!(cols.len() <= MAX_COLUMNS, "{} columns", cols.len());
            let text: Vec<String> = cols.iter().map(usize::to_string).collect();
            let back = parse_columns(&text.join(",")).map_err(|e| e.to_string())?;
            ensure!(back == cols, "'{}' reads back as {back:?}", text.join(","));
            Ok(true)
        }
        Err(e) => {
            ensure!(!e.to_string().is_empty(), "refused without a reason");
            Ok(false)
        }
    }
}

#[test]
fn fuzz_column_selections() {
    let seeds = ["1,2", "1-3", "0,2-3,5", "0", " 1 , 2 ", "3-3,0-1"];
    let mutator = Mutator::new(seeds.iter().map(|s| s.as_bytes().to_vec()).collect());
    run(
        "column selections",
        15,
        cases(DEFAULT_CASES),
        |rng| (mutator.input(rng), ()),
        |p, ()| check_columns(p),
    );
}

// ---------------------------------------------------------------------------------------
// bus messages

/// One value of every message type.
fn message_seeds() -> Vec<Vec<u8>> {
    let h = |v: f64| nalgebra::DMatrix::from_element(1, 2, v);
    let mut markov = MatrixList::default();
    markov.set_from(&[h(0.0), h(1.0), h(-0.5)]);
    let estimate = Estimate {
        k: 41,
        state: Some(HealthState::Faulty),
        consistency: Some(3.5e-9),
        n: Some(2),
        path: Some(IdentPath::Tracked),
        markov: Some(markov.clone()),
        residue: Some(markov),
        residue_norm: Some(2.2e-3),
        delta_ann: Some(0.2001),
        delta_model: Some(0.2),
        delta_model_stderr: Some(1e-7),
        direction: Some(Arc::from("a_row1")),
        margin: Some(12.5),
        runner_up: Some(Arc::from("b2")),
        error: Some("not identified".into()),
        ..Estimate::default()
    };
    let thresholds = Thresholds {
        false_alarm: 1e-3,
        consistency: 1e-6,
        residue: 0.1,
        windows: 20_000,
        measurement_std: 0.0,
        process_std: 0.0,
        block_rows: 4,
        columns: 16,
        path: IdentPath::Tracked,
    };
    let counters = {
        let mut c = PlantCounters {
            last_k: Some(9),
            window_fill: 23,
            window_len: 23,
            state: Some(HealthState::Healthy),
            ..PlantCounters::default()
        };
        c.counts.received = 10;
        c.counts.processed = 8;
        c.counts.rejected.insert("malformed".into(), 2);
        c
    };
    let status = DiagnoserStatus {
        schema: Schema,
        role: "diagnoser".into(),
        id: "d1".into(),
        workers: 2,
        uptime_s: 1.5,
        cpu_s: Some(0.5),
        rss_bytes: Some(1 << 20),
        push_s: 0.1,
        unroutable: 0,
        max_plants: 10,
        refused_plants: 0,
        evicted_plants: 0,
        evicted_samples: 0,
        fleet: markov_fdi::message::FleetStatus::default(),
        journal: None,
        alarms: Default::default(),
        totals: Totals::of([&counters]),
        plants: Some(BTreeMap::from([("p1".to_string(), counters.clone())])),
        model: ModelInfo {
            created_by: "markov-fdi".into(),
            directions: vec!["a_row1".into()],
            thresholds,
        },
    };
    let mut deltas = BTreeMap::new();
    deltas.insert("a_row1".to_string(), 0.3);
    let to = |v: &dyn erased::Json| v.json();
    vec![
        to(&IoSample {
            schema: Schema,
            k: 3,
            t: 0.5,
            u: vec![1.0],
            y: vec![-2.0, 3.0],
        }),
        to(&Truth {
            schema: Schema,
            k: 3,
            deltas: deltas.clone(),
        }),
        to(&FaultCommand::set("a_row1", 0.3).for_samples(4)),
        to(&FaultAck {
            schema: Schema,
            ok: true,
            plant: "p1".into(),
            applied: deltas.clone(),
            from_k: 4,
            until_k: Some(8),
            warning: None,
        }),
        to(&ErrorReply::new("no")),
        to(&estimate),
        to(&Alarm::of_change(Some(HealthState::Healthy), &estimate)),
        to(&PlantStatus {
            role: "plant".into(),
            plant: "p1".into(),
            k: 5,
            deltas,
            ..PlantStatus::default()
        }),
        to(&counters),
        to(&status),
    ]
}

/// `serde_json::to_vec` behind a trait object, for the seed list above.
mod erased {
    pub trait Json {
        fn json(&self) -> Vec<u8>;
    }
    impl<T: serde::Serialize> Json for T {
        fn json(&self) -> Vec<u8> {
            serde_json::to_vec(self).unwrap()
        }
    }
}

/// Ok ⇒ written again and read back, the value is equal (after `known`, which forgives
/// a reported loss) and is written the same.
fn check_message<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(
    p: &[u8],
    known: fn(&mut T),
) -> Result<bool, String> {
    let name = std::any::type_name::<T>()
        .rsplit("::")
        .next()
        .unwrap_or("?");
    match serde_json::from_slice::<T>(p) {
        Ok(v) => {
            let bytes = serde_json::to_vec(&v).map_err(|e| format!("{name}: write: {e}"))?;
            let mut back: T = serde_json::from_slice(&bytes)
                .map_err(|e| format!("{name}: written value refused: {e}"))?;
            let twice = serde_json::to_vec(&back).map_err(|e| e.to_string())?;
            ensure!(twice == bytes, "{name} written twice differs");
            let mut v = v;
            known(&mut v);
            known(&mut back);
            ensure!(back == v, "{name}: {v:?} reads back as {back:?}");
            Ok(true)
        }
        Err(e) => {
            ensure!(
                !e.to_string().is_empty(),
                "{name}: refused without a reason"
            );
            Ok(false)
        }
    }
}

/// No loss to forgive.
fn exact<T>(_: &mut T) {}

/// Every message type reads the input (accepted if one of them takes it).
fn check_messages(p: &[u8]) -> Result<bool, String> {
    let results = [
        check_message::<IoSample>(p, exact)?,
        check_message::<Truth>(p, exact)?,
        check_message::<FaultCommand>(p, exact)?,
        check_message::<FaultAck>(p, exact)?,
        check_message::<ErrorReply>(p, exact)?,
        check_message::<Estimate>(p, exact)?,
        check_message::<Alarm>(p, exact)?,
        check_message::<PlantStatus>(p, exact)?,
        check_message::<PlantCounters>(p, exact)?,
        check_message::<DiagnoserStatus>(p, exact)?,
    ];
    Ok(results.contains(&true))
}

#[test]
fn fuzz_messages() {
    let seeds = message_seeds();
    let trees: Vec<Value> = seeds
        .iter()
        .map(|s| serde_json::from_slice(s).unwrap())
        .collect();
    let mutator = Mutator::new(seeds);
    run(
        "messages",
        16,
        cases(DEFAULT_CASES),
        |rng| (json_input(&mutator, &trees, rng), ()),
        |p, ()| check_messages(p),
    );
}

// ---------------------------------------------------------------------------------------
// configuration

fn config_seeds() -> Vec<String> {
    let variants = [
        ("order = 2 ", "order = \"auto\"\nmax_order = 3 "),
        (
            "kind = \"uniform\"\nlow = 0.0\nhigh = 1.0",
            "kind = \"prbs\"\nbits = 7\nlow = -1.0\nhigh = 1.0\nhold = 2",
        ),
        (
            "kind = \"uniform\"\nlow = 0.0\nhigh = 1.0",
            "kind = \"sequence\"\nvalues = [[0.5], [1.0], [-0.2]]",
        ),
        (
            "kind = \"uniform\"\nlow = 0.0\nhigh = 1.0",
            "kind = \"gaussian\"\nstd = 0.5",
        ),
        ("scaling = \"none\"", "scaling = \"rms\""),
        ("path = \"tracked\"", "path = \"batch\""),
        ("measurement_std = 0.0\n\n", "measurement_std = 0.01\n\n"),
        (
            "# [[schedule]]\n# fault = \"a_row1\"\n# start = 100\n# end = 200\n# delta = 0.2",
            "[[schedule]]\nfault = \"a_row1\"\nstart = 100\nend = 200\ndelta = 0.2",
        ),
        (
            "[identification]",
            "[[fault]]\nname = \"b_row1\"\ntarget = \"b\"\ne = [[1.0], [0.0]]\ninterval = [-0.5, 0.5]\n\n[identification]",
        ),
    ];
    let mut seeds = vec![PAPER_TOML.to_string()];
    for (from, to) in variants {
        assert!(PAPER_TOML.contains(from), "{from}");
        seeds.push(PAPER_TOML.replacen(from, to, 1));
    }
    seeds
}

fn check_config(p: &[u8]) -> Result<bool, String> {
    let text = String::from_utf8_lossy(p);
    let config = match Config::from_toml(&text) {
        Ok(c) => c,
        Err(e) => {
            ensure!(!e.to_string().is_empty(), "refused without a reason");
            return Ok(false);
        }
    };
    let name = config.name();
    ensure!(
        !name.is_empty() && !name.contains(['/', '*', '$', '?', '#']),
        "name '{name}'"
    );
    let (m, l) = (config.model().n_inputs(), config.model().n_outputs());
    let id = config.ident();
    ensure!(
        id.n_inputs == m && id.n_outputs == l && m > 0 && l > 0,
        "ident sizes"
    );
    ensure!(config.markov() >= 1, "K = 0");
    for (i, f) in config.faults().iter().enumerate() {
        let n = &f.direction.name;
        ensure!(
            config.faults()[..i].iter().all(|g| &g.direction.name != n),
            "{n} twice"
        );
        ensure!(config.check_delta(n, 0.0).is_ok(), "δ = 0 refused for {n}");
        ensure!(
            config.check_delta(n, f64::NAN).is_err(),
            "NaN taken for {n}"
        );
        let (lo, hi) = f.range;
        ensure!(lo.is_finite() && hi.is_finite() && lo < hi, "range of {n}");
    }
    // The validated config simulates: a few samples of its plant, of its length.
    let mut plant = config.plant(config.seed()).map_err(|e| e.to_string())?;
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    for k in 0..3 {
        ensure!(plant.step(&mut u, &mut y) == k, "plant k");
    }
    Ok(true)
}

#[test]
fn fuzz_config() {
    let seeds = config_seeds();
    let tables: Vec<toml::Table> = seeds.iter().map(|s| toml::from_str(s).unwrap()).collect();
    let mutator = Mutator::new(seeds.into_iter().map(String::into_bytes).collect());
    run(
        "config",
        17,
        cases(DEFAULT_CASES),
        |rng| {
            let p = if rng.random_bool(0.5) {
                let mut t = tables[rng.random_range(0..tables.len())].clone();
                for _ in 0..rng.random_range(1..=3) {
                    mutate_toml(&mut t, rng);
                }
                toml::to_string(&t).unwrap_or_default().into_bytes()
            } else {
                mutator.input(rng)
            };
            (p, ())
        },
        |p, ()| check_config(p),
    );
}

// ---------------------------------------------------------------------------------------
// Regression tests: the inputs the fuzzer found, as it printed them, each with its fix.

/// `parse_columns` allocated a range's indices before anything could refuse them: a
/// range to 2³² (a hostile token of the mutator) aborted the process on a failed
/// allocation, so the fuzzer could not print it; this is its shape. Fixed: at most
/// `MAX_COLUMNS` columns.
#[test]
fn regression_column_range_too_long_for_memory() {
    for spec in ["0-4294967296", "1-18446744073709551615", "0-65535,1"] {
        assert!(
            parse_columns(spec).is_err_and(|e| e.to_string().contains("more than 65536")),
            "{spec}"
        );
        assert_eq!(check_columns(spec.as_bytes()), Ok(false));
    }
    assert_eq!(parse_columns("0-65535").map(|c| c.len()), Ok(MAX_COLUMNS));
}

/// `--inputs` + `--outputs` overflowed in `IoData::parse` (a panic in debug, a wrapped
/// width in release). Fixed: refused as a column error.
#[test]
fn regression_data_width_overflow() {
    let input = b"# u1 y1\n-8.603642905836633e0 8.197315078594219e0\n-6.21177\"821693789e0 1e-300\n7.90050107e0\n1e-300 6.995083707731446e0\n-3.2847636392942325e0 8.154\r\n929609806736e0\n";
    let opts = DataOptions {
        n_inputs: usize::MAX,
        n_outputs: usize::MAX,
        columns: None,
        skip_rows: 3,
    };
    let text = String::from_utf8_lossy(input);
    assert!(IoData::parse(&text, &opts).is_err_and(|e| e.to_string().contains("inputs +")));
    assert_eq!(check_data(input, &opts), Ok(false));
}

/// A selected column of usize::MAX overflowed `max + 1` (a panic in debug; in release
/// the bound wrapped to 0 and the row was indexed out of range). Fixed: the largest
/// column is compared with the row's width, not incremented.
#[test]
fn regression_data_column_usize_max() {
    let input = b"time, u, y\n# comment\n0, 1.5, 2\n1 2.5 3 # treiling\n\n2,3.5,4\n";
    let opts = DataOptions {
        n_inputs: 1,
        n_outputs: 1,
        columns: Some(vec![2, usize::MAX]),
        skip_rows: 1,
    };
    let text = String::from_utf8_lossy(input);
    assert!(IoData::parse(&text, &opts).is_err_and(|e| {
        e.to_string()
            .contains("column 18446744073709551615 is out of range")
    }));
    assert_eq!(check_data(input, &opts), Ok(false));
}

/// `duration_samples` of u64::MAX at sample 3 overflowed `from_k + d` in the plant (a
/// panic in debug; in release an ack with `until_k` before `from_k` and a fault that
/// never ends). Fixed: refused with the reason, before the plant is changed.
#[test]
fn regression_command_duration_overflow() {
    let input = b"{\"delta\":0.0,\"direction\":\"a_row1\",\"duration_samples\":18446744073709551615,\"schema\":1}";
    let plants = command_plants();
    let mut plant = plants[2].clone();
    let reply = apply_command(paper(), &mut plant, input);
    assert!(
        reply
            .as_ref()
            .is_err_and(|why| why.contains("runs past the last sample index")),
        "{reply:?}"
    );
    assert_eq!(plant.deltas(), plants[2].deltas());
    assert_eq!(check_command(input, &plants[2]), Ok(false));
    // At sample 0 the same command fits exactly.
    assert!(apply_command(paper(), &mut plants[0].clone(), input).is_ok());
}

/// `block_rows = 2⁶²` overflowed the window size in `IdentSettings::validate` (a panic
/// in debug). Fixed: sizes that overflow usize are refused with the key.
#[test]
fn regression_config_block_rows_overflow() {
    let input = b"seed = 0\n\n[detection]\ncalibration_windows = 20000\nfalse_alarm = 0.001\nseed = 7\n\n[excitation]\nhigh = 1.0\nkind = \"uniform\"\nlow = 0.0\n\n[[fault]]\nallow_unstable = false\ne = [[1.0, 1.0], [0.0, 0.0]]\nname = \"a_row1\"\ntarget = \"a\"\n\n[identification]\nblock_rows = 4611686018427387904\ncolumns = 16\nmarkov = 5\norder = 2\npath = \"tracked\"\nrank_tolerance = 0.0000000000001\nscaling = \"none\"\n\n[identification.tracking]\nabsolute_tolerance = 0.00000000001\nill_separated = 0.3333\nmax_steps = 6\nrefresh_interval = 10000\nrelative_tolerance = 0.001\n\n[noise]\nmeasurement_std = 0.01\nprocess_std = 0.0\n\n[plant]\na = [[-0.2, 0.3], [1.0, 0.0]]\nb = [[1.0], [0.0]]\nc = [[1.0, -1.0]]\nd = [[0.0]]\nname = \"paper\"\n\n[training]\nheldout_points = 200\nmargin = 0.01\nmeasurement_std = 0.0\npoints = 200\nseed = 1\n\n[training.network]\ngoal = 0.0\nhidden = 10\nmax_epochs = 1000\nmax_fail = 6\nmin_grad = 0.0000000001\nmu_dec = 10.0\nmu_inc = 10.0\nmu_init = 0.001\nmu_max = 10000000000.0\nseed = 0\nvalidation_fraction = 0.15\n";
    let text = String::from_utf8_lossy(input);
    let err = Config::from_toml(&text).unwrap_err().to_string();
    assert!(
        err.contains("[identification]") && err.contains("too large"),
        "{err}"
    );
    assert_eq!(check_config(input), Ok(false));
}

/// A model file with `features.n_inputs` = u64::MAX overflowed K·m·l in `check_self`
/// (a panic in debug; in release a wrapped product could match `count`: 5·3·(3⁻¹ mod
/// 2⁶⁴) = 5 passed both `check_self` and `check_against`). Fixed: checked products.
#[test]
fn regression_model_feature_count_overflow() {
    let input = b"{\"created_by\":\"markov-fdi 0.1.0\",\"directions\":[{\"allow_unstable\":false,\"e\":[[1.0,1.0],[0.0,0.0]],\"heldout\":{\"max_abs_error\":0.03635524201985585,\"points\":4,\"rms_error\":0.026582634927607443},\"name\":\"a_row1\",\"network\":{\"hidden_biases\":[-0.8945893839825075,-0.4147346886826458,0.8301566281564408],\"hidden_weights\":[[0.5517409251069607,-0.48202570178299803,0.45748771679703415,-0.6592591424922646,-0.03822148762494724],[-0.07493311510144166,1.0513242883623803,0.20175296885934307,0.18976988963088368,0.0045231430786265014],[0.5482620870378332,0.6060153526366755,0.03190057774367319,-0.6979394855742996,0.3973777834498688]],\"input_scaling\":{\"max\":[1.000000000000002,-0.7674999999997059,2.697806249998277,-0.3532164462457392,0.30508635941423995],\"min\":[0.9999999999999966,-2.4824999999994155,0.5058661673554189,-1.560441515622896,-0.4422139644306384]},\"output_biases\":[-0.1523839981485603],\"output_weights\":[[-0.409316187229011,0.9225116959897778,0.21873222764216277]],\"target_scaling\":{\"max\":[0.43250000000029387],\"min\":[-1.2824999999994209]}},\"patterns\":12,\"range\":[-1.2824999999994209,0.432500000000294],\"skipped\":0,\"target\":\"a\",\"training\":{\"best_epoch\":2,\"epochs\":8,\"final_mu\":0.0001,\"gradient_norm\":0.000657676886952697,\"n_train\":10,\"n_validation\":2,\"stop\":\"validation_stop\",\"train_mse\":[0.5773532173451186,0.08735975965889292,0.0009888360841470985,0.000030620491986180015,3.3290370712864303e-6,1.8549856809100958e-6,1.5310707459566976e-6,1.358313824985648e-6,1.2293601935671512e-6],\"val_mse\":[0.5418257378077631,0.05999574197000314,0.005434322669636055,0.008869952075811288,0.008152283160148667,0.007515016945887846,0.007040083081215812,0.006636802092184857,0.006280095306892101]}}],\"features\":{\"count\":5,\"k_max\":5,\"kind\":\"markov\",\"n_inputs\":18446744073709551615,\"n_outputs\":1},\"format\":\"markov-fdi/fault-model\",\"identification\":{\"block_rows\":4,\"columns\":16,\"order\":\"2\",\"scaling\":\"none\"},\"nominal\":{\"a\":[[-0.2,0.3],[1.0,0.0]],\"b\":[[1.0],[0.0]],\"c\":[[1.0,-1.0]],\"d\":[[0.0]]},\"thresholds\":{\"block_rows\":4,\"columns\":16,\"consistency\":1e-6,\"false_alarm\":0.1,\"measurement_std\":0.0,\"path\":\"tracked\",\"process_std\":0.0,\"residue\":1.2e-9,\"windows\":100},\"version\":1}";
    let text = String::from_utf8_lossy(input);
    assert!(matches!(
        FaultModel::from_json(&text),
        Err(ModelFileError::Features(_))
    ));
    assert_eq!(check_model(input, &RefCell::new(0)), Ok(false));
    // The same file with n_inputs = 1 is a valid model of the paper's plant.
    let fixed = text.replace("18446744073709551615", "1");
    assert_eq!(check_model(fixed.as_bytes(), &RefCell::new(0)), Ok(true));
    // m = 3, l = 3⁻¹ mod 2⁶⁴: K·m·l wraps to exactly K = count.
    let wrapped = text.replace(
        "\"n_inputs\":18446744073709551615,\"n_outputs\":1",
        "\"n_inputs\":3,\"n_outputs\":12297829382473034411",
    );
    assert_eq!(3u64.wrapping_mul(12_297_829_382_473_034_411), 1);
    assert_ne!(wrapped, text);
    assert!(matches!(
        FaultModel::from_json(&wrapped),
        Err(ModelFileError::Features(_))
    ));
}

// Found in src/message.

/// A list of matrices with no columns (`[[[]], [[]]]`) was read as 1×0 matrices but
/// written as `[]`, which reads back as 0×0: the Estimate did not round-trip. Found at
/// 10⁶ inputs (case 559 051 of seed 16: `"residue":[[[]]]` in the seed Estimate).
#[test]
fn regression_estimate_matrix_list_without_columns() {
    // Refused: an Estimate's matrices are l×m with l, m ≥ 1 (it read as an empty list).
    assert_eq!(
        check_message::<Estimate>(br#"{"k":1,"markov":[[[]],[[]]]}"#, exact),
        Ok(false)
    );
}

/// Counters read from the bus whose `rejected` values sum past u64::MAX make
/// `Counts::rejected_total` (and `accounted`) panic in debug builds, wrap in release.
#[test]
fn regression_counters_rejected_total_overflow() {
    let c: PlantCounters = serde_json::from_slice(
        br#"{"messages":0,"received":0,"processed":0,"identified":0,"alarms":0,"gaps":0,"rejected":{"a":18446744073709551615,"b":1},"rate_hz":0,"last_k":null,"window_fill":0,"window_len":0,"state":null}"#,
    )
    .unwrap();
    let total = std::panic::catch_unwind(|| c.counts.rejected_total());
    assert!(total.is_ok(), "rejected_total panicked");
}
