//! Helpers shared by the integration tests: random stable systems, simulation, config
//! edits, child processes; the service fixture in [`service`] (re-exported here).
#![allow(dead_code)]

pub mod service;

pub use service::*;

use markov_fdi::StateSpace;
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A seeded RNG.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A Gaussian matrix.
pub fn gaussian(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    DMatrix::from_fn(rows, cols, |_, _| rng.sample::<f64, _>(StandardNormal))
}

/// A random orthogonal matrix (Q of a Gaussian matrix).
pub fn orthogonal(n: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
    gaussian(n, n, rng).qr().q()
}

/// A random stable system of order n with eigenvalue moduli in [0.2, 0.9]: real
/// eigenvalues and complex pairs mixed, rotated by a random orthogonal similarity.
pub fn random_stable(n: usize, m: usize, l: usize, rng: &mut ChaCha8Rng) -> StateSpace {
    let mut lambda = DMatrix::zeros(n, n);
    let mut k = 0;
    while k < n {
        let radius = rng.random_range(0.2..0.9);
        if k + 1 < n && rng.random_bool(0.5) {
            let angle = rng.random_range(0.3..2.8);
            let (re, im) = (radius * f64::cos(angle), radius * f64::sin(angle));
            lambda[(k, k)] = re;
            lambda[(k + 1, k + 1)] = re;
            lambda[(k, k + 1)] = im;
            lambda[(k + 1, k)] = -im;
            k += 2;
        } else {
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            lambda[(k, k)] = sign * radius;
            k += 1;
        }
    }
    let q = orthogonal(n, rng);
    let a = &q * lambda * q.transpose();
    StateSpace::new(
        a,
        gaussian(n, m, rng),
        gaussian(l, n, rng),
        gaussian(l, m, rng),
    )
    .unwrap()
}

/// Simulate `model` from x0 with Gaussian input; returns row-major [u, y] rows.
pub fn simulate_gaussian(
    model: &StateSpace,
    x0: &DVector<f64>,
    samples: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    let (m, l) = (model.n_inputs(), model.n_outputs());
    let mut x = x0.clone();
    let mut scratch = DVector::zeros(model.n_states());
    let mut out = Vec::with_capacity(samples * (m + l));
    let mut y = vec![0.0; l];
    for _ in 0..samples {
        let u: Vec<f64> = (0..m).map(|_| rng.sample(StandardNormal)).collect();
        model.step(&mut x, &u, &mut y, &mut scratch);
        out.extend_from_slice(&u);
        out.extend_from_slice(&y);
    }
    out
}

/// Simulate `model` from x = 0 with inputs uniform in [0, 1) (as
/// scripts/compare_numpy.py draws them) and white output noise of std `sigma`; returns
/// [u, y] rows.
pub fn simulate_uniform(
    model: &StateSpace,
    samples: usize,
    sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<f64> {
    let (n, m, l) = (model.n_states(), model.n_inputs(), model.n_outputs());
    let (mut x, mut scratch) = (DVector::zeros(n), DVector::zeros(n));
    let (mut u, mut y) = (vec![0.0; m], vec![0.0; l]);
    let mut out = Vec::with_capacity(samples * (m + l));
    for _ in 0..samples {
        u.iter_mut().for_each(|v| *v = rng.random_range(0.0..1.0));
        model.step(&mut x, &u, &mut y, &mut scratch);
        out.extend_from_slice(&u);
        out.extend(
            y.iter()
                .map(|v| v + sigma * rng.sample::<f64, _>(StandardNormal)),
        );
    }
    out
}

/// Simulate `model` from x0 = 0 with the given SISO inputs; returns [u, y] rows.
pub fn simulate_siso(model: &StateSpace, u: &[f64]) -> Vec<f64> {
    let rows: Vec<Vec<f64>> = u.iter().map(|&v| vec![v]).collect();
    let y = model.simulate(&DVector::zeros(model.n_states()), &rows);
    u.iter().zip(y).flat_map(|(&u, y)| [u, y[0]]).collect()
}

/// Largest entry error of h_from..h_K relative to the largest entry of the true h_1..h_K.
pub fn markov_rel_error(truth: &markov_fdi::Markov, got: &markov_fdi::Markov, from: usize) -> f64 {
    let scale = truth
        .h
        .iter()
        .skip(1)
        .map(|h| h.amax())
        .fold(0.0, f64::max)
        .max(1e-300);
    truth.max_abs_diff(got, from) / scale
}

/// Median of a slice (sorted copy).
pub fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// Path of the shared folder (data, paper) if it is present beside the repository.
pub fn shared_dir() -> Option<std::path::PathBuf> {
    let dir = std::env::var_os("MARKOV_FDI_SHARED")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    dir.join("data/daisy").is_dir().then_some(dir)
}

/// Whether the tests run in CI (`CI` set and not empty), where nothing that can run may
/// be skipped.
pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty())
}

/// [`shared_dir`] for a test that reads the DaISy records (`what`: which, for the
/// message). Where they are absent: locally `None`, said on stderr (the test returns);
/// with `CI` set the test fails, since CI always lays ../shared beside the clone.
pub fn daisy_or_skip(what: &str) -> Option<std::path::PathBuf> {
    if let Some(dir) = shared_dir() {
        return Some(dir);
    }
    assert!(
        !in_ci(),
        "CI is set but ../shared/data/daisy is absent ({what}): lay ../shared beside the \
         clone, or point MARKOV_FDI_SHARED at it"
    );
    eprintln!("skipped: ../shared/data/daisy not present ({what})");
    None
}

/// The shipped `config/paper.toml` as a TOML table, edited by key path: a fixture builder
/// for tests that need another configuration. Every edit names the key it changes and
/// fails the test if that key (or its parent) is not there, so a change of the shipped
/// file cannot silently turn an edit into a no-op.
///
/// Paths are dotted keys; a number indexes an array of tables (`fault.0.interval`).
#[derive(Debug, Clone)]
pub struct PaperToml(toml::Table);

/// [`PaperToml`] of the shipped file.
pub fn paper_toml() -> PaperToml {
    PaperToml(toml::from_str(markov_fdi::config::PAPER_TOML).expect("paper.toml parses"))
}

fn to_toml(value: impl serde::Serialize) -> toml::Value {
    toml::Value::try_from(value).expect("a TOML value")
}

impl PaperToml {
    fn parent(&mut self, path: &str) -> (&mut toml::Table, String) {
        let mut keys: Vec<&str> = path.split('.').collect();
        let last = keys.pop().expect("a non-empty path").to_string();
        let mut table = &mut self.0;
        let mut i = 0;
        while i < keys.len() {
            let key = keys[i];
            let next = table
                .get_mut(key)
                .unwrap_or_else(|| panic!("{path}: no '{key}' in the config"));
            table = match next {
                toml::Value::Table(t) => t,
                toml::Value::Array(a) => {
                    i += 1;
                    let index: usize = keys
                        .get(i)
                        .and_then(|s| s.parse().ok())
                        .unwrap_or_else(|| panic!("{path}: '{key}' is an array, give an index"));
                    a.get_mut(index)
                        .and_then(toml::Value::as_table_mut)
                        .unwrap_or_else(|| panic!("{path}: no table {key}[{index}]"))
                }
                _ => panic!("{path}: '{key}' is not a table"),
            };
            i += 1;
        }
        (table, last)
    }

    /// Replace the value of an existing key.
    pub fn set(mut self, path: &str, value: impl serde::Serialize) -> Self {
        let (table, key) = self.parent(path);
        assert!(table.contains_key(&key), "{path}: no such key to set");
        table.insert(key, to_toml(value));
        self
    }

    /// Add a key that is not there yet (e.g. one commented out in the shipped file).
    pub fn insert(mut self, path: &str, value: impl serde::Serialize) -> Self {
        let (table, key) = self.parent(path);
        assert!(!table.contains_key(&key), "{path}: already set, use set");
        table.insert(key, to_toml(value));
        self
    }

    /// Remove an existing key (or a whole table or array of tables).
    pub fn remove(mut self, path: &str) -> Self {
        let (table, key) = self.parent(path);
        assert!(
            table.remove(&key).is_some(),
            "{path}: no such key to remove"
        );
        self
    }

    /// Append a table to an array of tables (`fault`, `schedule`), made if absent.
    pub fn push(mut self, array: &str, table: toml::Table) -> Self {
        let entry = self
            .0
            .entry(array.to_string())
            .or_insert_with(|| toml::Value::Array(Vec::new()));
        entry
            .as_array_mut()
            .unwrap_or_else(|| panic!("{array} is not an array of tables"))
            .push(toml::Value::Table(table));
        self
    }

    /// The TOML text.
    pub fn text(&self) -> String {
        toml::to_string(&self.0).expect("a TOML table serialises")
    }

    /// The validated configuration.
    pub fn config(&self) -> markov_fdi::config::Config {
        markov_fdi::config::Config::from_toml(&self.text()).unwrap_or_else(|e| panic!("{e}"))
    }
}

/// A TOML table from `key = value` text, for [`PaperToml::push`].
pub fn table(text: &str) -> toml::Table {
    toml::from_str(text).expect("a TOML table")
}

/// One `[[schedule]]` entry: δ along `fault` from `start` on (until `end`).
pub fn schedule(fault: &str, start: u64, end: Option<u64>, delta: f64) -> toml::Table {
    let mut t = table(&format!(
        "fault = \"{fault}\"\nstart = {start}\ndelta = {delta:?}"
    ));
    if let Some(end) = end {
        t.insert("end".into(), to_toml(end));
    }
    t
}

/// A free TCP port on 127.0.0.1 (checked by binding it; the listener is closed again at
/// once), below Linux's ephemeral range (32768–60999 by default). A port the kernel picks
/// for `bind(0)` is an ephemeral one, which an outgoing connection of another test may
/// take as its source port before the listener is declared ("Address already in use":
/// it happened to `a_recorded_plant_loops…` under the whole suite). Ports here come from
/// a counter, so two tests of one binary never get the same one, starting at a point set
/// by the process id.
pub fn free_port() -> u16 {
    use std::sync::atomic::{AtomicU32, Ordering};
    const LOW: u32 = 20_000;
    const SPAN: u32 = 12_000;
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let start = std::process::id() % SPAN;
    for _ in 0..SPAN {
        let i = NEXT.fetch_add(1, Ordering::Relaxed);
        let port = (LOW + (start + i) % SPAN) as u16;
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    panic!("no free TCP port in {LOW}..{}", LOW + SPAN);
}

/// The model of the paper plant, trained once per test binary.
pub fn paper_model() -> &'static markov_fdi::estimator::model_file::FaultModel {
    static MODEL: std::sync::OnceLock<markov_fdi::estimator::model_file::FaultModel> =
        std::sync::OnceLock::new();
    MODEL.get_or_init(|| {
        markov_fdi::offline::training::train::train_model(
            &markov_fdi::config::Config::paper(),
            |_, _| {},
        )
        .unwrap()
    })
}

/// A child process killed when dropped (a failing test leaves nothing running).
pub struct Proc(pub std::process::Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The exit status and stderr of `p`; fails the test after [`PATIENCE`].
pub fn wait_exit(p: &mut Proc) -> (bool, String) {
    let start = std::time::Instant::now();
    loop {
        if let Some(status) = p.0.try_wait().unwrap() {
            let mut err = String::new();
            if let Some(mut e) = p.0.stderr.take() {
                use std::io::Read;
                let _ = e.read_to_string(&mut err);
            }
            return (status.success(), err);
        }
        assert!(start.elapsed() < PATIENCE, "process did not exit");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Send signal `sig` (`"TERM"`, `"STOP"`, …) to `p`.
pub fn signal(p: &Proc, sig: &str) {
    let pid = p.0.id().to_string();
    let sent = std::process::Command::new("kill")
        .args([&format!("-{sig}"), &pid])
        .status()
        .unwrap();
    assert!(sent.success(), "kill -{sig} {pid}");
}

/// SIGTERM, then the exit status and stderr (bounded by [`PATIENCE`]).
pub fn terminate(mut p: Proc) -> (bool, String) {
    signal(&p, "TERM");
    wait_exit(&mut p)
}
