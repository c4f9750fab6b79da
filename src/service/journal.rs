//! The alarm journal: every alarm a diagnoser publishes (raise, update, clear, stale,
//! with its whole evidence as published) is first written to an SQLite file on the
//! diagnoser's disk, one transaction per alarm. A restarted diagnoser reads from it the
//! alarms it left active and continues them; the history queryable answers from it.
//!
//! Why SQLite (through rusqlite, the bundled library) in WAL mode: weighed against redb
//! on this machine (`scripts/weigh_store`, docs/service.md *The alarm journal*), a
//! commit costs ~13 µs with `synchronous = NORMAL` and every committed alarm survives the
//! process dying (`kill -9`: WAL frames are in the OS cache once the commit returns);
//! the last commits before a power loss or an OS crash may be lost (they reach the disk
//! at the next checkpoint). `synchronous = FULL` survives power loss too, at ~270 µs
//! per alarm (an fsync each). redb with `Durability::None` lost every commit to a
//! process abort, and with `Immediate` costs as much as FULL. The queries by plant, time
//! and k are SQL, with an index.
//!
//! Bounded disk: entries older than `max_age` and beyond the newest `max_entries` are
//! deleted (on open and every [`PRUNE_EVERY`] writes; freed pages are reused, so the
//! file stops growing), and `max_bytes`, when set, is a hard quota on the file (SQLite's
//! `max_page_count`): a write that finds it full deletes the oldest tenth of the entries
//! and tries once more. Beside the file, the WAL takes up to ~4 MB between checkpoints
//! and is cut back to 1 MB after each. A failing journal (disk full, corrupt file, unwritable
//! directory) never stops the diagnosis: the error is counted and shown in the status,
//! and the alarm is published all the same.

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, OptionalExtension, params};

use crate::message::{Alarm, AlarmEvent, JournalEntry, JournalStatus, OperatorAction};
use crate::service::alarm_book::Restored;

/// Prune by age and count every this many writes.
pub const PRUNE_EVERY: u64 = 1000;

/// Most entries one history query returns (one page).
pub const MAX_PAGE: usize = 1000;

/// When a committed alarm is on the disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Synchronous {
    /// It survives the process dying; the last ones may be lost to a power loss.
    #[default]
    Normal,
    /// It survives a power loss too (an fsync per alarm).
    Full,
}

impl Synchronous {
    fn pragma(self) -> &'static str {
        match self {
            Synchronous::Normal => "NORMAL",
            Synchronous::Full => "FULL",
        }
    }
}

/// Where and how the journal is kept.
#[derive(Debug, Clone, PartialEq)]
pub struct JournalOptions {
    /// The SQLite file (its directory is made if missing).
    pub path: PathBuf,
    /// When a committed alarm is on the disk.
    pub synchronous: Synchronous,
    /// Entries older than this are deleted; `None`: kept by count only.
    pub max_age: Option<Duration>,
    /// Only the newest this many entries are kept.
    pub max_entries: u64,
    /// A hard quota on the file's size; `None`: bounded by the retention alone.
    pub max_bytes: Option<u64>,
}

impl JournalOptions {
    /// The defaults at `path`: NORMAL, 30 days, 100 000 entries (~75 MB), no quota.
    pub fn at(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            synchronous: Synchronous::Normal,
            max_age: Some(Duration::from_secs(30 * 24 * 3600)),
            max_entries: 100_000,
            max_bytes: None,
        }
    }
}

/// What can go wrong with the journal.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    /// SQLite refused (not a database, corrupt, disk full, ...).
    #[error("alarm journal {path}: {source}")]
    Sqlite {
        /// The journal's file.
        path: String,
        /// SQLite's reason.
        #[source]
        source: rusqlite::Error,
    },
    /// The file or its directory cannot be made or used.
    #[error("alarm journal {path}: {source}")]
    Io {
        /// The journal's file.
        path: String,
        /// The system's reason.
        #[source]
        source: std::io::Error,
    },
    /// The alarm cannot be written as text.
    #[error("alarm journal: cannot encode the alarm: {0}")]
    Encode(#[from] serde_json::Error),
}

/// A history query (the selector parameters of `<prefix>/<plant>/alarms`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HistoryQuery {
    /// One plant, or all.
    pub plant: Option<String>,
    /// Written at or after (ms since the epoch).
    pub since_ms: Option<u64>,
    /// Written before (ms since the epoch).
    pub until_ms: Option<u64>,
    /// k at or after.
    pub from_k: Option<u64>,
    /// k before.
    pub to_k: Option<u64>,
    /// Only this event.
    pub event: Option<AlarmEvent>,
    /// Only entries after this seq (the previous page's `next`).
    pub after: Option<u64>,
    /// Page size (at most [`MAX_PAGE`]).
    pub limit: usize,
}

/// One page of history, oldest first; `next`: the `after` of the next page, if any.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HistoryPage {
    /// The entries, oldest first.
    pub entries: Vec<JournalEntry>,
    /// The `after` of the next page; `None` on the last.
    pub next: Option<u64>,
}

/// An open journal.
pub struct Journal {
    conn: Connection,
    opts: JournalOptions,
    writes: u64,
}

impl std::fmt::Debug for Journal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Journal").field("opts", &self.opts).finish()
    }
}

impl Journal {
    fn err(&self, source: rusqlite::Error) -> JournalError {
        JournalError::Sqlite {
            path: self.opts.path.display().to_string(),
            source,
        }
    }

    /// Open (or make) the journal at `opts.path`, and prune it.
    ///
    /// # Errors
    /// [`JournalError`]: the directory cannot be made, the file is not a journal (or is
    /// corrupt), the disk refuses.
    pub fn open(opts: &JournalOptions) -> Result<Self, JournalError> {
        let path = opts.path.display().to_string();
        if let Some(dir) = opts.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| JournalError::Io {
                path: path.clone(),
                source,
            })?;
        }
        let sqlite = |source| JournalError::Sqlite {
            path: path.clone(),
            source,
        };
        let conn = Connection::open(&opts.path).map_err(sqlite)?;
        // A busy file (another process writing) is waited for a little, not failed.
        conn.busy_timeout(Duration::from_millis(200))
            .map_err(sqlite)?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(sqlite)?;
        conn.pragma_update(None, "synchronous", opts.synchronous.pragma())
            .map_err(sqlite)?;
        // The WAL beside the file grows to ~4 MB between checkpoints (SQLite's automatic
        // checkpoint at 1 000 pages); it is cut back to 1 MB after each.
        conn.pragma_update(None, "journal_size_limit", 1i64 << 20)
            .map_err(sqlite)?;
        conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS alarm_journal (
                seq INTEGER PRIMARY KEY AUTOINCREMENT,
                plant TEXT NOT NULL,
                alarm_id INTEGER,
                event TEXT NOT NULL,
                k INTEGER NOT NULL,
                time_ms INTEGER NOT NULL,
                diagnoser TEXT,
                body TEXT NOT NULL
             );
             CREATE INDEX IF NOT EXISTS alarm_journal_plant ON alarm_journal (plant, seq);
             CREATE INDEX IF NOT EXISTS alarm_journal_time ON alarm_journal (time_ms);
             CREATE INDEX IF NOT EXISTS alarm_journal_id ON alarm_journal (plant, alarm_id);
             CREATE TABLE IF NOT EXISTS operator_actions (
                seq INTEGER PRIMARY KEY AUTOINCREMENT,
                plant TEXT NOT NULL,
                action TEXT NOT NULL,
                by TEXT NOT NULL,
                time_ms INTEGER NOT NULL,
                body TEXT NOT NULL
             );",
        )
        .map_err(sqlite)?;
        // Whether the alarm went on the bus (0: its plant shelved or out of service); a
        // journal of an earlier version gets the column, every entry published.
        let has_published = conn
            .prepare("SELECT published FROM alarm_journal LIMIT 0")
            .is_ok();
        if !has_published {
            conn.execute_batch(
                "ALTER TABLE alarm_journal ADD COLUMN published INTEGER NOT NULL DEFAULT 1",
            )
            .map_err(sqlite)?;
        }
        if let Some(max) = opts.max_bytes {
            let page: i64 = conn
                .pragma_query_value(None, "page_size", |r| r.get(0))
                .map_err(sqlite)?;
            let pages = (max / page.max(1) as u64).max(8);
            conn.pragma_update(None, "max_page_count", pages as i64)
                .map_err(sqlite)?;
        }
        let mut me = Self {
            conn,
            opts: opts.clone(),
            writes: 0,
        };
        me.prune(SystemTime::now())?;
        Ok(me)
    }

    /// Open an existing journal to read it only (another process may be writing it):
    /// no retention, no schema made, nothing written.
    ///
    /// # Errors
    /// [`JournalError`]: no such file, or not a journal.
    pub fn open_read_only(path: &std::path::Path) -> Result<Self, JournalError> {
        let sqlite = |source| JournalError::Sqlite {
            path: path.display().to_string(),
            source,
        };
        let conn = Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .map_err(sqlite)?;
        conn.busy_timeout(Duration::from_millis(200))
            .map_err(sqlite)?;
        // Fails here, not at the first query, when the file is not a journal.
        conn.query_row("SELECT count(*) FROM alarm_journal", [], |r| {
            r.get::<_, i64>(0)
        })
        .map_err(sqlite)?;
        Ok(Self {
            conn,
            opts: JournalOptions::at(path),
            writes: 0,
        })
    }

    /// The options it was opened with.
    pub fn options(&self) -> &JournalOptions {
        &self.opts
    }

    /// Write `alarm` of `plant` (encoded as published: `body`) at `now`; its seq.
    ///
    /// # Errors
    /// [`JournalError`] when the write fails (after one retry with the oldest tenth
    /// deleted, if the quota is full).
    pub fn record(
        &mut self,
        plant: &str,
        alarm: &Alarm,
        body: &[u8],
        now: SystemTime,
    ) -> Result<u64, JournalError> {
        self.record_as(plant, alarm, body, true, now)
    }

    /// As [`Journal::record`], saying whether the alarm goes on the bus (`published`
    /// false: its plant is shelved or out of service).
    ///
    /// # Errors
    /// As [`Journal::record`].
    pub fn record_as(
        &mut self,
        plant: &str,
        alarm: &Alarm,
        body: &[u8],
        published: bool,
        now: SystemTime,
    ) -> Result<u64, JournalError> {
        let item = Pending {
            plant,
            alarm,
            body,
            published,
        };
        self.record_batch(&[item], now)
    }

    /// Write `items` in one transaction (one commit, one fsync with
    /// [`Synchronous::Full`]): what a publisher thread has queued at once, e.g. an alarm
    /// storm. All or none go in; the last one's seq (0 for none).
    ///
    /// # Errors
    /// As [`Journal::record`].
    pub fn record_batch(
        &mut self,
        items: &[Pending<'_>],
        now: SystemTime,
    ) -> Result<u64, JournalError> {
        if items.is_empty() {
            return Ok(0);
        }
        let bodies = items
            .iter()
            .map(|it| std::str::from_utf8(it.body))
            .collect::<Result<Vec<&str>, _>>()
            .map_err(|_| JournalError::Encode(serde::de::Error::custom("an alarm is not UTF-8")))?;
        let time_ms = ms_of(now);
        let insert = |conn: &Connection| {
            let tx = conn.unchecked_transaction()?;
            {
                let mut st = tx.prepare_cached(
                    "INSERT INTO alarm_journal (plant, alarm_id, event, k, time_ms, diagnoser, body, published)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                )?;
                for (it, body) in items.iter().zip(&bodies) {
                    st.execute(params![
                        it.plant,
                        it.alarm.id.map(|i| i as i64),
                        it.alarm.event.as_str(),
                        it.alarm.k as i64,
                        time_ms,
                        it.alarm.diagnoser.as_deref(),
                        body,
                        it.published
                    ])?;
                }
            }
            tx.commit()?;
            Ok::<_, rusqlite::Error>(conn.last_insert_rowid() as u64)
        };
        self.write_n(insert, items.len() as u64, now)
    }

    /// Write an operator's action; its seq (in the actions' own sequence).
    ///
    /// # Errors
    /// As [`Journal::record`].
    pub fn record_action(&mut self, action: &OperatorAction) -> Result<u64, JournalError> {
        let body = serde_json::to_string(action)?;
        let insert = |conn: &Connection| {
            conn.prepare_cached(
                "INSERT INTO operator_actions (plant, action, by, time_ms, body)
                 VALUES (?1, ?2, ?3, ?4, ?5)",
            )?
            .execute(params![
                action.plant,
                action.action.as_str(),
                action.by,
                action.time_ms.min(i64::MAX as u64) as i64,
                body
            ])?;
            Ok::<_, rusqlite::Error>(conn.last_insert_rowid() as u64)
        };
        self.write(insert, UNIX_EPOCH + Duration::from_millis(action.time_ms))
    }

    /// Run `insert`, once more after freeing room when the quota is full; prune every
    /// [`PRUNE_EVERY`] writes.
    fn write(
        &mut self,
        insert: impl Fn(&Connection) -> Result<u64, rusqlite::Error>,
        now: SystemTime,
    ) -> Result<u64, JournalError> {
        self.write_n(insert, 1, now)
    }

    /// As [`Journal::write`] for an `insert` of `n` entries.
    fn write_n(
        &mut self,
        insert: impl Fn(&Connection) -> Result<u64, rusqlite::Error>,
        n: u64,
        now: SystemTime,
    ) -> Result<u64, JournalError> {
        let seq = match insert(&self.conn) {
            Err(rusqlite::Error::SqliteFailure(e, _))
                if e.code == rusqlite::ErrorCode::DiskFull =>
            {
                self.drop_oldest_tenth()?;
                insert(&self.conn).map_err(|e| self.err(e))?
            }
            other => other.map_err(|e| self.err(e))?,
        };
        let before = self.writes;
        self.writes += n;
        if before / PRUNE_EVERY != self.writes / PRUNE_EVERY {
            self.prune(now)?;
        }
        Ok(seq)
    }

    fn drop_oldest_tenth(&mut self) -> Result<(), JournalError> {
        let n: i64 = self
            .conn
            .query_row("SELECT count(*) FROM alarm_journal", [], |r| r.get(0))
            .map_err(|e| self.err(e))?;
        self.conn
            .execute(
                "DELETE FROM alarm_journal WHERE seq IN
                 (SELECT seq FROM alarm_journal ORDER BY seq LIMIT ?1)",
                [(n / 10).max(1)],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Delete what the retention no longer keeps; how many.
    ///
    /// # Errors
    /// [`JournalError`] when the deletion fails.
    pub fn prune(&mut self, now: SystemTime) -> Result<u64, JournalError> {
        let mut n = 0;
        if let Some(age) = self.opts.max_age {
            let cut = now
                .checked_sub(age)
                .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
                .map_or(0, |d| d.as_millis() as i64);
            n += self
                .conn
                .execute("DELETE FROM alarm_journal WHERE time_ms < ?1", [cut])
                .map_err(|e| self.err(e))?;
        }
        n += self
            .conn
            .execute(
                "DELETE FROM alarm_journal WHERE seq <= (SELECT max(seq) FROM alarm_journal) - ?1",
                [self.opts.max_entries.min(i64::MAX as u64) as i64],
            )
            .map_err(|e| self.err(e))?;
        // The operators' actions by the same age and count; the last one of each plant
        // is kept whatever its age (it may hold the plant out of service).
        let cut = match self.opts.max_age {
            Some(age) => now.checked_sub(age).map_or(0, ms_of),
            None => 0,
        };
        self.conn
            .execute(
                "DELETE FROM operator_actions
                 WHERE (time_ms < ?1 OR seq <= (SELECT max(seq) FROM operator_actions) - ?2)
                   AND seq NOT IN (SELECT max(seq) FROM operator_actions GROUP BY plant)",
                params![cut, self.opts.max_entries.min(i64::MAX as u64) as i64],
            )
            .map_err(|e| self.err(e))?;
        Ok(n as u64)
    }

    /// What restores the alarm book after a restart: the newest `limit` alarms (oldest
    /// first; each with its first and clear times and whether it was published) and
    /// every operator action kept, in order.
    ///
    /// # Errors
    /// [`JournalError`] when the read fails; unreadable entries are skipped with a
    /// warning.
    pub fn lifecycle(
        &self,
        limit: usize,
    ) -> Result<(Vec<Restored>, Vec<OperatorAction>), JournalError> {
        let mut st = self
            .conn
            .prepare(
                "SELECT j.plant, g.raised_ms, g.cleared_ms, g.published, j.body FROM
                   (SELECT plant, alarm_id, min(time_ms) AS raised_ms,
                           max(CASE WHEN event IN ('clear', 'stale') THEN time_ms END) AS cleared_ms,
                           max(published) AS published, max(seq) AS last
                    FROM alarm_journal WHERE alarm_id IS NOT NULL GROUP BY plant, alarm_id
                    ORDER BY last DESC LIMIT ?1) g
                 JOIN alarm_journal j ON j.seq = g.last ORDER BY g.last",
            )
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([limit.min(i64::MAX as usize) as i64], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, Option<i64>>(2)?,
                    r.get::<_, bool>(3)?,
                    r.get::<_, String>(4)?,
                ))
            })
            .map_err(|e| self.err(e))?;
        let mut alarms = Vec::new();
        for row in rows {
            let (plant, raised, cleared, published, body) = row.map_err(|e| self.err(e))?;
            match serde_json::from_str::<Alarm>(&body) {
                Ok(last) => alarms.push(Restored {
                    plant,
                    raised_ms: raised.max(0) as u64,
                    cleared_ms: cleared.map(|c| c.max(0) as u64),
                    published,
                    last,
                }),
                Err(e) => {
                    tracing::warn!(plant, error = %e, "unreadable alarm in the journal: skipped")
                }
            }
        }
        Ok((alarms, self.actions(None, 0)?))
    }

    /// The operators' actions (of `plant`, or all) written at or after `since_ms`, in
    /// order.
    ///
    /// # Errors
    /// [`JournalError`] when the read fails; unreadable entries are skipped.
    pub fn actions(
        &self,
        plant: Option<&str>,
        since_ms: u64,
    ) -> Result<Vec<OperatorAction>, JournalError> {
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT body FROM operator_actions
                 WHERE (?1 IS NULL OR plant = ?1) AND time_ms >= ?2 ORDER BY seq",
            )
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map(params![plant, since_ms.min(i64::MAX as u64) as i64], |r| {
                r.get::<_, String>(0)
            })
            .map_err(|e| self.err(e))?;
        let mut out = Vec::new();
        for row in rows {
            let body = row.map_err(|e| self.err(e))?;
            match serde_json::from_str::<OperatorAction>(&body) {
                Ok(a) => out.push(a),
                Err(e) => {
                    tracing::warn!(error = %e, "unreadable operator action in the journal: skipped")
                }
            }
        }
        Ok(out)
    }

    /// The alarms left active: per plant, its last entry when that is a raise or an
    /// update (a clear ends an alarm; a stale entry ends the plant's, the plant gone).
    ///
    /// # Errors
    /// [`JournalError`] when the read fails; an entry whose body cannot be read is
    /// skipped with a warning.
    pub fn active(&self) -> Result<Vec<(String, Alarm)>, JournalError> {
        let mut st = self
            .conn
            .prepare(
                "SELECT j.plant, j.body FROM alarm_journal j
                 JOIN (SELECT plant, max(seq) AS last FROM alarm_journal GROUP BY plant) l
                   ON j.seq = l.last
                 WHERE j.event IN ('raise', 'update') ORDER BY j.seq",
            )
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?)))
            .map_err(|e| self.err(e))?;
        let mut out = Vec::new();
        for row in rows {
            let (plant, body) = row.map_err(|e| self.err(e))?;
            match serde_json::from_str::<Alarm>(&body) {
                Ok(alarm) => out.push((plant, alarm)),
                Err(e) => {
                    tracing::warn!(plant, error = %e, "unreadable alarm in the journal: skipped")
                }
            }
        }
        Ok(out)
    }

    /// One page of the history that `q` selects, oldest first.
    ///
    /// # Errors
    /// [`JournalError`] when the read fails.
    pub fn history(&self, q: &HistoryQuery) -> Result<HistoryPage, JournalError> {
        let limit = q.limit.clamp(1, MAX_PAGE);
        let big = |v: Option<u64>, none: i64| v.map_or(none, |v| v.min(i64::MAX as u64) as i64);
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT seq, plant, time_ms, body, published FROM alarm_journal
                 WHERE (?1 IS NULL OR plant = ?1) AND time_ms >= ?2 AND time_ms < ?3
                   AND k >= ?4 AND k < ?5 AND (?6 IS NULL OR event = ?6) AND seq > ?7
                 ORDER BY seq LIMIT ?8",
            )
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map(
                params![
                    q.plant,
                    big(q.since_ms, 0),
                    big(q.until_ms, i64::MAX),
                    big(q.from_k, 0),
                    big(q.to_k, i64::MAX),
                    q.event.map(AlarmEvent::as_str),
                    big(q.after, 0),
                    (limit + 1) as i64
                ],
                |r| {
                    Ok((
                        r.get::<_, i64>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, i64>(2)?,
                        r.get::<_, String>(3)?,
                        r.get::<_, bool>(4)?,
                    ))
                },
            )
            .map_err(|e| self.err(e))?;
        let mut entries = Vec::new();
        for row in rows {
            let (seq, plant, time_ms, body, published) = row.map_err(|e| self.err(e))?;
            match serde_json::from_str::<Alarm>(&body) {
                Ok(alarm) => entries.push(JournalEntry {
                    seq: seq as u64,
                    plant,
                    time_ms: time_ms as u64,
                    published,
                    alarm,
                }),
                Err(e) => {
                    tracing::warn!(seq, error = %e, "unreadable alarm in the journal: skipped")
                }
            }
        }
        let next = (entries.len() > limit).then(|| {
            entries.truncate(limit);
            entries.last().map_or(0, |e| e.seq)
        });
        Ok(HistoryPage { entries, next })
    }

    /// Entries in the journal.
    ///
    /// # Errors
    /// [`JournalError`] when the read fails.
    pub fn entries(&self) -> Result<u64, JournalError> {
        self.conn
            .query_row("SELECT count(*) FROM alarm_journal", [], |r| {
                r.get::<_, i64>(0)
            })
            .map(|n| n as u64)
            .map_err(|e| self.err(e))
    }

    /// The last seq written (0 when empty).
    ///
    /// # Errors
    /// [`JournalError`] when the read fails.
    pub fn last_seq(&self) -> Result<u64, JournalError> {
        self.conn
            .query_row("SELECT max(seq) FROM alarm_journal", [], |r| {
                r.get::<_, Option<i64>>(0)
            })
            .optional()
            .map(|n| n.flatten().unwrap_or(0) as u64)
            .map_err(|e| self.err(e))
    }
}

/// One alarm to journal in a batch ([`Journal::record_batch`]).
#[derive(Debug, Clone, Copy)]
pub struct Pending<'a> {
    /// Its plant.
    pub plant: &'a str,
    /// The alarm.
    pub alarm: &'a Alarm,
    /// It encoded, as published.
    pub body: &'a [u8],
    /// Whether it goes on the bus.
    pub published: bool,
}

/// Milliseconds since the Unix epoch.
pub fn ms_of(t: SystemTime) -> i64 {
    t.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis().min(i64::MAX as u128) as i64)
}

/// The journal as the diagnoser shares it: its workers write through it, the history
/// queryable reads through it, the status shows how it fares.
#[derive(Debug)]
pub struct SharedJournal {
    path: PathBuf,
    synchronous: Synchronous,
    inner: Mutex<State>,
}

#[derive(Debug)]
struct State {
    /// `None` when it could not be opened.
    journal: Option<Journal>,
    written: u64,
    failures: u64,
    last_error: Option<String>,
}

impl SharedJournal {
    /// Open the journal; one that cannot be opened gives a failing journal (its error in
    /// the status, every later write counted as failed) rather than an error: the
    /// diagnoser diagnoses and publishes without it.
    pub fn open(opts: &JournalOptions) -> Self {
        let (journal, last_error) = match Journal::open(opts) {
            Ok(j) => (Some(j), None),
            Err(e) => {
                tracing::error!(error = %e, "the alarm journal cannot be opened: alarms are published but not journaled");
                (None, Some(e.to_string()))
            }
        };
        Self {
            path: opts.path.clone(),
            synchronous: opts.synchronous,
            inner: Mutex::new(State {
                journal,
                written: 0,
                failures: u64::from(last_error.is_some()),
                last_error,
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Write an alarm before it is published (`published` false: it is not, its plant
    /// silenced); a failure is counted, logged (the first of a run of failures as an
    /// error) and kept for the status.
    pub fn record(&self, plant: &str, alarm: &Alarm, body: &[u8], published: bool) {
        self.write(plant, |j| {
            j.record_as(plant, alarm, body, published, SystemTime::now())
        });
    }

    /// Write `items` in one transaction (as [`SharedJournal::record`], each counted).
    pub fn record_batch(&self, items: &[Pending<'_>]) {
        if items.is_empty() {
            return;
        }
        let plant = items[0].plant;
        self.write_counted(plant, items.len() as u64, |j| {
            j.record_batch(items, SystemTime::now())
        });
    }

    /// Write an operator's action (as [`SharedJournal::record`]).
    pub fn record_action(&self, action: &OperatorAction) {
        self.write(&action.plant, |j| j.record_action(action));
    }

    /// What restores the alarm book (nothing when the journal is not open or cannot be
    /// read; the error is logged).
    pub fn lifecycle(&self, limit: usize) -> (Vec<Restored>, Vec<OperatorAction>) {
        let s = self.lock();
        match s.journal.as_ref().map(|j| j.lifecycle(limit)) {
            Some(Ok(l)) => l,
            Some(Err(e)) => {
                tracing::error!(error = %e, "the alarm journal cannot be read: the alarm book starts empty");
                Default::default()
            }
            None => Default::default(),
        }
    }

    fn write(&self, plant: &str, f: impl FnOnce(&mut Journal) -> Result<u64, JournalError>) {
        self.write_counted(plant, 1, f);
    }

    fn write_counted(
        &self,
        plant: &str,
        n: u64,
        f: impl FnOnce(&mut Journal) -> Result<u64, JournalError>,
    ) {
        let mut s = self.lock();
        let result = match s.journal.as_mut() {
            Some(j) => f(j).map(|_| ()),
            None => Err(JournalError::Io {
                path: self.path.display().to_string(),
                source: std::io::Error::other("not open"),
            }),
        };
        match result {
            Ok(()) => {
                s.written += n;
                if s.last_error.take().is_some() {
                    tracing::info!("the alarm journal writes again");
                }
            }
            Err(e) => {
                let was = s.failures;
                s.failures += n;
                let first = s.last_error.is_none() || s.journal.is_none() && was == 1;
                if first {
                    tracing::error!(plant, error = %e, "alarm not journaled (published all the same)");
                }
                // A journal that never opened keeps its opening error.
                if s.journal.is_some() {
                    s.last_error = Some(e.to_string());
                }
            }
        }
    }

    /// The alarms left active (none when the journal is not open).
    pub fn active(&self) -> Vec<(String, Alarm)> {
        let s = self.lock();
        match s.journal.as_ref().map(Journal::active) {
            Some(Ok(a)) => a,
            Some(Err(e)) => {
                tracing::error!(error = %e, "the alarm journal cannot be read: no alarm continued");
                Vec::new()
            }
            None => Vec::new(),
        }
    }

    /// One page of history.
    ///
    /// # Errors
    /// [`JournalError`] when the journal is not open or the read fails.
    pub fn history(&self, q: &HistoryQuery) -> Result<HistoryPage, JournalError> {
        let s = self.lock();
        match s.journal.as_ref() {
            Some(j) => j.history(q),
            None => Err(JournalError::Io {
                path: self.path.display().to_string(),
                source: std::io::Error::other(
                    s.last_error.clone().unwrap_or_else(|| "not open".into()),
                ),
            }),
        }
    }

    /// How it fares, for the status.
    pub fn status(&self) -> JournalStatus {
        let s = self.lock();
        JournalStatus {
            path: self.path.display().to_string(),
            synchronous: self.synchronous.pragma().to_lowercase(),
            ok: s.journal.is_some() && s.last_error.is_none(),
            written: s.written,
            failures: s.failures,
            entries: s.journal.as_ref().and_then(|j| j.entries().ok()),
            last_error: s.last_error.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::message::HealthState;

    fn alarm(k: u64, event: AlarmEvent, id: u64) -> Alarm {
        Alarm {
            k,
            event,
            id: Some(id),
            to: Some(match event {
                AlarmEvent::Clear => HealthState::Healthy,
                _ => HealthState::Faulty,
            }),
            diagnoser: Some("d1".into()),
            ..Alarm::stale(k, None, None)
        }
    }

    fn write(j: &mut Journal, plant: &str, a: &Alarm, t_ms: u64) -> u64 {
        let body = serde_json::to_vec(a).unwrap();
        j.record(plant, a, &body, UNIX_EPOCH + Duration::from_millis(t_ms))
            .unwrap()
    }

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fdi-journal-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir.join("journal.sqlite")
    }

    fn no_age(path: &Path) -> JournalOptions {
        JournalOptions {
            max_age: None,
            ..JournalOptions::at(path)
        }
    }

    #[test]
    fn what_is_written_is_read_back_after_reopening_with_the_active_alarms() {
        let path = temp("reopen");
        {
            let mut j = Journal::open(&no_age(&path)).unwrap();
            write(&mut j, "p1", &alarm(10, AlarmEvent::Raise, 10), 1);
            write(&mut j, "p2", &alarm(12, AlarmEvent::Raise, 12), 2);
            write(&mut j, "p1", &alarm(20, AlarmEvent::Clear, 10), 3);
            write(&mut j, "p3", &alarm(30, AlarmEvent::Raise, 30), 4);
            write(&mut j, "p3", &alarm(35, AlarmEvent::Update, 30), 5);
        }
        let j = Journal::open(&no_age(&path)).unwrap();
        assert_eq!(j.entries().unwrap(), 5);
        let active: Vec<(String, u64, AlarmEvent)> = j
            .active()
            .unwrap()
            .into_iter()
            .map(|(p, a)| (p, a.id.unwrap(), a.event))
            .collect();
        assert_eq!(
            active,
            vec![
                ("p2".into(), 12, AlarmEvent::Raise),
                ("p3".into(), 30, AlarmEvent::Update)
            ]
        );
        let all = j
            .history(&HistoryQuery {
                limit: 100,
                ..Default::default()
            })
            .unwrap();
        assert_eq!(all.entries.len(), 5);
        assert_eq!(all.next, None);
        assert_eq!(all.entries[2].alarm, alarm(20, AlarmEvent::Clear, 10));
        assert_eq!(all.entries[2].plant, "p1");
        assert_eq!(all.entries[2].time_ms, 3);
    }

    #[test]
    fn a_batch_goes_in_whole_in_order_or_not_at_all() {
        let path = temp("batch");
        let mut j = Journal::open(&no_age(&path)).unwrap();
        let alarms = [
            alarm(10, AlarmEvent::Raise, 10),
            alarm(11, AlarmEvent::Raise, 11),
            alarm(12, AlarmEvent::Update, 10),
        ];
        let bodies: Vec<Vec<u8>> = alarms
            .iter()
            .map(|a| serde_json::to_vec(a).unwrap())
            .collect();
        let mut pending: Vec<Pending<'_>> = alarms
            .iter()
            .zip(&bodies)
            .enumerate()
            .map(|(i, (a, b))| Pending {
                plant: if i == 1 { "p2" } else { "p1" },
                alarm: a,
                body: b,
                published: i != 2,
            })
            .collect();
        // One body not UTF-8: nothing goes in.
        pending[2].body = b"\xff";
        assert!(j.record_batch(&pending, UNIX_EPOCH).is_err());
        assert_eq!(j.entries().unwrap(), 0);
        pending[2].body = &bodies[2];
        j.record_batch(&pending, UNIX_EPOCH + Duration::from_millis(5))
            .unwrap();
        let page = j
            .history(&HistoryQuery {
                limit: 10,
                ..Default::default()
            })
            .unwrap();
        let got: Vec<(&str, u64, bool)> = page
            .entries
            .iter()
            .map(|e| (e.plant.as_str(), e.alarm.k, e.published))
            .collect();
        assert_eq!(got, [("p1", 10, true), ("p2", 11, true), ("p1", 12, false)]);
    }

    #[test]
    fn a_reader_opens_read_only_and_cannot_write() {
        let path = temp("read-only");
        let mut j = Journal::open(&no_age(&path)).unwrap();
        write(&mut j, "p1", &alarm(10, AlarmEvent::Raise, 10), 1);
        let mut r = Journal::open_read_only(&path).unwrap();
        assert_eq!(r.active().unwrap().len(), 1);
        let a = alarm(11, AlarmEvent::Clear, 10);
        let e = r
            .record("p1", &a, &serde_json::to_vec(&a).unwrap(), UNIX_EPOCH)
            .unwrap_err();
        assert!(e.to_string().contains("readonly"), "{e}");
        assert!(Journal::open_read_only(&temp("absent").join("none.sqlite")).is_err());
    }

    #[test]
    fn history_selects_by_plant_time_k_and_event_and_pages() {
        let path = temp("history");
        let mut j = Journal::open(&no_age(&path)).unwrap();
        for i in 0..50u64 {
            let plant = if i % 2 == 0 { "even" } else { "odd" };
            let event = if i % 5 == 0 {
                AlarmEvent::Raise
            } else {
                AlarmEvent::Update
            };
            write(&mut j, plant, &alarm(i, event, i - i % 5), 1000 + i);
        }
        let q = |q: HistoryQuery| j.history(&HistoryQuery { limit: 100, ..q }).unwrap();
        let ks = |p: &HistoryPage| p.entries.iter().map(|e| e.alarm.k).collect::<Vec<_>>();
        let even = q(HistoryQuery {
            plant: Some("even".into()),
            ..Default::default()
        });
        assert_eq!(ks(&even), (0..50).step_by(2).collect::<Vec<_>>());
        let window = q(HistoryQuery {
            since_ms: Some(1010),
            until_ms: Some(1020),
            ..Default::default()
        });
        assert_eq!(ks(&window), (10..20).collect::<Vec<_>>());
        let by_k = q(HistoryQuery {
            from_k: Some(40),
            to_k: Some(43),
            ..Default::default()
        });
        assert_eq!(ks(&by_k), vec![40, 41, 42]);
        let raises = q(HistoryQuery {
            event: Some(AlarmEvent::Raise),
            ..Default::default()
        });
        assert_eq!(ks(&raises), (0..50).step_by(5).collect::<Vec<_>>());
        // Pages of 7: every entry once, in order, the last page without a next.
        let mut seen = Vec::new();
        let mut after = None;
        for _ in 0..20 {
            let page = j
                .history(&HistoryQuery {
                    after,
                    limit: 7,
                    ..Default::default()
                })
                .unwrap();
            seen.extend(ks(&page));
            match page.next {
                Some(n) => after = Some(n),
                None => break,
            }
        }
        assert_eq!(seen, (0..50).collect::<Vec<_>>());
    }

    #[test]
    fn retention_keeps_the_newest_entries_and_the_recent_ones() {
        let path = temp("retention");
        let opts = JournalOptions {
            max_entries: 30,
            max_age: Some(Duration::from_secs(10)),
            ..JournalOptions::at(&path)
        };
        let mut j = Journal::open(&opts).unwrap();
        for i in 0..100u64 {
            write(&mut j, "p", &alarm(i, AlarmEvent::Update, 0), i * 1000);
        }
        // At 100 s: entries written before 90 s are too old, and only 30 are kept.
        let pruned = j.prune(UNIX_EPOCH + Duration::from_secs(100)).unwrap();
        assert_eq!(pruned, 90);
        let left = j
            .history(&HistoryQuery {
                limit: 100,
                ..Default::default()
            })
            .unwrap();
        let ks: Vec<u64> = left.entries.iter().map(|e| e.alarm.k).collect();
        assert_eq!(ks, (90..100).collect::<Vec<_>>());
        let _ = j.prune(UNIX_EPOCH + Duration::from_secs(100)).unwrap();
        // Without the age limit, the count alone.
        let mut j = Journal::open(&JournalOptions {
            max_age: None,
            ..opts
        })
        .unwrap();
        for i in 100..200u64 {
            write(&mut j, "p", &alarm(i, AlarmEvent::Update, 0), i * 1000);
        }
        j.prune(UNIX_EPOCH).unwrap();
        assert_eq!(j.entries().unwrap(), 30);
    }

    #[test]
    fn a_full_quota_drops_the_oldest_and_the_file_stays_bounded() {
        let path = temp("quota");
        let opts = JournalOptions {
            max_bytes: Some(256 * 1024),
            max_age: None,
            max_entries: u64::MAX >> 2,
            ..JournalOptions::at(&path)
        };
        let mut j = Journal::open(&opts).unwrap();
        let mut a = alarm(1, AlarmEvent::Update, 1);
        a.direction = Some("x".repeat(400).into());
        for i in 0..5000u64 {
            a.k = i;
            write(&mut j, "p", &a, i);
        }
        let n = j.entries().unwrap();
        assert!(n > 50 && n < 5000, "{n} entries kept");
        assert_eq!(j.last_seq().unwrap(), 5000, "every write went in");
        let size = std::fs::metadata(&path).unwrap().len();
        assert!(size <= 256 * 1024, "file {size} bytes");
        let wal = std::fs::metadata(path.with_extension("sqlite-wal")).map_or(0, |m| m.len());
        assert!(wal <= 1100 * 4096, "WAL {wal} bytes");
    }

    #[test]
    fn a_corrupt_file_is_a_clear_error_and_the_shared_journal_says_so() {
        let path = temp("corrupt");
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, vec![0x5a; 8192]).unwrap();
        let e = Journal::open(&JournalOptions::at(&path)).unwrap_err();
        assert!(e.to_string().contains("not a database"), "{e}");
        let shared = SharedJournal::open(&JournalOptions::at(&path));
        let a = alarm(1, AlarmEvent::Raise, 1);
        shared.record("p", &a, &serde_json::to_vec(&a).unwrap(), true);
        let s = shared.status();
        assert!(!s.ok);
        assert_eq!((s.written, s.failures), (0, 2));
        assert!(s.last_error.unwrap().contains("not a database"));
        assert!(shared.active().is_empty());
        assert!(shared.history(&HistoryQuery::default()).is_err());
    }
}
