//! Weighs the alarm journal's candidate stores on this machine's disk: SQLite (through
//! rusqlite, the bundled library, WAL) and redb. For each durability setting: the cost
//! of writing one alarm in its own transaction (what the diagnoser does before it
//! publishes), what survives the process dying without cleanup right after its commits
//! (a child process commits alarms one by one and aborts), and the file size per 10^6
//! alarms (written in transactions of 1 000).
//!
//!   CARGO_TARGET_DIR=target/weigh-store cargo run --release --manifest-path scripts/weigh_store/Cargo.toml [DIR]
//!
//! DIR (default: target/weigh-store/run) is where the files go: use the disk the
//! diagnoser's journal will use.

use std::path::{Path, PathBuf};
use std::time::Instant;

use redb::{Database, Durability, ReadableDatabase, ReadableTableMetadata, TableDefinition};
use rusqlite::{Connection, params};

const ALARMS: TableDefinition<u64, &[u8]> = TableDefinition::new("alarms");

/// A raise as the diagnoser publishes it (about 700 bytes of JSON).
fn alarm(i: u64) -> String {
    format!(
        r#"{{"schema":1,"k":{k},"event":"raise","id":{k},"rule":"sequential","from":"healthy","to":"faulty","direction":"sensor_y1","runner_up":"actuator_u1","margin":1.8234567,"isolated":"sensor_y1","delta_model":0.1523456789,"delta_model_stderr":0.0123456789,"delta_ann":0.148765432,"evidence_windows":12,"direction_accumulated":"sensor_y1","margin_accumulated":3.456789,"delta_accumulated":0.15012345,"delta_accumulated_stderr":0.0045678,"score":23.456789,"threshold":18.42068,"diagnoser":"diagnoser-1","plant":"plant-{p}","time_ns":{t}}}"#,
        k = 1000 + i,
        p = i % 1000,
        t = 1_766_000_000_000_000_000u64 + i * 1_000_000,
    )
}

trait Store {
    fn name(&self) -> String;
    fn open(&self, path: &Path) -> Box<dyn Writer>;
}

trait Writer {
    /// Write alarms `from..to` in one transaction.
    fn write(&mut self, from: u64, to: u64);
    fn count(&mut self) -> u64;
}

struct Sqlite {
    synchronous: &'static str,
}

struct SqliteWriter(Connection);

impl Store for Sqlite {
    fn name(&self) -> String {
        format!("SQLite WAL, synchronous={}", self.synchronous)
    }
    fn open(&self, path: &Path) -> Box<dyn Writer> {
        let c = Connection::open(path).expect("open sqlite");
        c.pragma_update(None, "journal_mode", "WAL").unwrap();
        c.pragma_update(None, "synchronous", self.synchronous)
            .unwrap();
        c.execute_batch(
            "CREATE TABLE IF NOT EXISTS alarms (seq INTEGER PRIMARY KEY, plant TEXT NOT NULL, \
             id INTEGER, event TEXT NOT NULL, k INTEGER NOT NULL, time_ns INTEGER NOT NULL, \
             body TEXT NOT NULL);
             CREATE INDEX IF NOT EXISTS alarms_plant ON alarms (plant, time_ns);
             CREATE INDEX IF NOT EXISTS alarms_time ON alarms (time_ns);",
        )
        .unwrap();
        Box::new(SqliteWriter(c))
    }
}

impl Writer for SqliteWriter {
    fn write(&mut self, from: u64, to: u64) {
        let tx = self.0.transaction().unwrap();
        {
            let mut st = tx
                .prepare_cached("INSERT INTO alarms (plant, id, event, k, time_ns, body) VALUES (?1, ?2, 'raise', ?2, ?3, ?4)")
                .unwrap();
            for i in from..to {
                st.execute(params![
                    format!("plant-{}", i % 1000),
                    (1000 + i) as i64,
                    (i * 1_000_000) as i64,
                    alarm(i)
                ])
                .unwrap();
            }
        }
        tx.commit().unwrap();
    }
    fn count(&mut self) -> u64 {
        self.0
            .query_row("SELECT count(*) FROM alarms", [], |r| r.get::<_, i64>(0))
            .unwrap() as u64
    }
}

struct Redb {
    durability: Durability,
}

struct RedbWriter(Database, Durability);

impl Store for Redb {
    fn name(&self) -> String {
        format!("redb, Durability::{:?}", self.durability)
    }
    fn open(&self, path: &Path) -> Box<dyn Writer> {
        Box::new(RedbWriter(
            Database::create(path).expect("open redb"),
            self.durability,
        ))
    }
}

impl Writer for RedbWriter {
    fn write(&mut self, from: u64, to: u64) {
        let mut tx = self.0.begin_write().unwrap();
        tx.set_durability(self.1).unwrap();
        {
            let mut t = tx.open_table(ALARMS).unwrap();
            for i in from..to {
                t.insert(i, alarm(i).as_bytes()).unwrap();
            }
        }
        tx.commit().unwrap();
    }
    fn count(&mut self) -> u64 {
        let tx = self.0.begin_read().unwrap();
        match tx.open_table(ALARMS) {
            Ok(t) => t.len().unwrap(),
            Err(_) => 0,
        }
    }
}

fn stores() -> Vec<Box<dyn Store>> {
    vec![
        Box::new(Sqlite {
            synchronous: "NORMAL",
        }),
        Box::new(Sqlite {
            synchronous: "FULL",
        }),
        Box::new(Redb {
            durability: Durability::None,
        }),
        Box::new(Redb {
            durability: Durability::Immediate,
        }),
    ]
}

fn size_of(path: &Path) -> u64 {
    // The file and SQLite's -wal / -shm beside it.
    let mut total = 0;
    for ext in ["", "-wal", "-shm"] {
        let mut p = path.as_os_str().to_owned();
        p.push(ext);
        total += std::fs::metadata(PathBuf::from(p)).map_or(0, |m| m.len());
    }
    total
}

fn fresh(dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    for ext in ["", "-wal", "-shm"] {
        let mut p = path.as_os_str().to_owned();
        p.push(ext);
        let _ = std::fs::remove_file(PathBuf::from(p));
    }
    path
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    // The child of the crash check: commit alarms one by one, then die without cleanup.
    if args.get(1).map(String::as_str) == Some("--crash-child") {
        let (i, path, n): (usize, PathBuf, u64) = (
            args[2].parse().unwrap(),
            PathBuf::from(&args[3]),
            args[4].parse().unwrap(),
        );
        let mut w = stores()[i].open(&path);
        for a in 0..n {
            w.write(a, a + 1);
        }
        std::process::abort();
    }
    let dir = PathBuf::from(
        args.get(1)
            .cloned()
            .unwrap_or_else(|| "target/weigh-store/run".into()),
    );
    std::fs::create_dir_all(&dir).unwrap();
    let me = std::env::current_exe().unwrap();
    println!(
        "| store | one alarm per transaction: median µs [p90] | alarms surviving an abort right after 1 000 commits | bytes per alarm (10^6 in transactions of 1 000) |"
    );
    println!("|---|---|---|---|");
    for (i, store) in stores().iter().enumerate() {
        // Write cost, one alarm per transaction, after a warm-up.
        let path = fresh(&dir, &format!("cost-{i}.db"));
        let mut w = store.open(&path);
        w.write(0, 100);
        let mut t: Vec<f64> = (0..2000u64)
            .map(|a| {
                let t0 = Instant::now();
                w.write(100 + a, 101 + a);
                t0.elapsed().as_secs_f64() * 1e6
            })
            .collect();
        t.sort_by(f64::total_cmp);
        drop(w);
        // What survives the writer's death.
        let path = fresh(&dir, &format!("crash-{i}.db"));
        let status = std::process::Command::new(&me)
            .args([
                "--crash-child",
                &i.to_string(),
                path.to_str().unwrap(),
                "1000",
            ])
            .status()
            .unwrap();
        assert!(!status.success(), "the child aborts");
        let survived = store.open(&path).count();
        // Size per 10^6 alarms.
        let path = fresh(&dir, &format!("size-{i}.db"));
        let mut w = store.open(&path);
        for b in 0..1000u64 {
            w.write(b * 1000, (b + 1) * 1000);
        }
        let n = w.count();
        drop(w);
        let bytes = size_of(&path);
        println!(
            "| {} | {:.0} [{:.0}] | {} of 1 000 | {:.0} ({} MB for {} alarms) |",
            store.name(),
            t[t.len() / 2],
            t[t.len() * 9 / 10],
            survived,
            bytes as f64 / n as f64,
            bytes / 1_000_000,
            n
        );
    }
}
