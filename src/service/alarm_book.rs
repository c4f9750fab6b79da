//! The alarm book: the lifecycle of a diagnoser's alarms (ISA-18.2 / IEC 62682).
//!
//! An alarm is active from its raise to its clear (or its plant gone stale) and is
//! acknowledged or not: unacknowledged → acknowledged → (cleared) normal, or unacknowledged
//! → cleared unacknowledged → (acknowledged) normal. An alarm is over once it is cleared
//! and acknowledged; the book keeps the ones not over and the latest [`RECENT`] over.
//!
//! A plant can be silenced: shelved for a while (an expiry is required, at most the
//! diagnoser's longest shelve) or out of service (until returned to service). A silenced
//! plant still diagnoses, publishes its estimates and journals its alarms, but its raises
//! and updates are not published; the clear of an alarm that was published is published
//! all the same (its readers would otherwise hold it active forever). When the silence
//! ends (unshelved, returned to service, or the shelve runs out), the plant's active
//! alarms that were never published are announced with their last event.
//!
//! Pure state behind one lock: the workers call [`AlarmBook::on_alarm`] for every alarm
//! (rare events), the control queryable [`AlarmBook::apply`] for every operator command;
//! the journal and the bus are the callers' business.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::message::{
    Alarm, AlarmAction, AlarmCommand, AlarmCounts, AlarmEvent, AlarmList, AlarmRecord, AlarmState,
    OperatorAction, Schema, Suppression, SuppressionKind,
};

/// Alarms over kept for the list.
pub const RECENT: usize = 100;

/// Alarms not over kept at most (the oldest cleared ones go first beyond it).
pub const MAX_RECORDS: usize = 10_000;

/// The longest shelve by default.
pub const MAX_SHELVE: Duration = Duration::from_secs(7 * 24 * 3600);

/// What an applied command did: the reply's content, the journal's entry and the alarms
/// to announce now (active, never published, their plant's silence ended).
#[derive(Debug, Clone, PartialEq)]
pub struct Applied {
    /// For the journal.
    pub action: OperatorAction,
    /// The ids acknowledged.
    pub acknowledged: Vec<u64>,
    /// The plant's suppression in force afterwards.
    pub suppression: Option<Suppression>,
    /// The plant's alarms not over, afterwards.
    pub alarms: Vec<AlarmRecord>,
    /// Alarms to publish now.
    pub announce: Vec<Alarm>,
}

/// A shelve that ran out: the journal's entry and the alarms to announce.
#[derive(Debug, Clone, PartialEq)]
pub struct Expired {
    /// For the journal (`expire`, by "diagnoser").
    pub action: OperatorAction,
    /// Alarms to publish now.
    pub announce: Vec<Alarm>,
}

/// One alarm as the journal held it, to restore the book after a restart.
#[derive(Debug, Clone, PartialEq)]
pub struct Restored {
    /// The plant.
    pub plant: String,
    /// When its first entry was written (ms).
    pub raised_ms: u64,
    /// When its clear was written (ms), if any.
    pub cleared_ms: Option<u64>,
    /// Whether any of its entries was published.
    pub published: bool,
    /// Its last entry.
    pub last: Alarm,
}

#[derive(Debug, Default)]
struct Book {
    /// Alarms not over, by (plant, id).
    open: BTreeMap<(Arc<str>, u64), AlarmRecord>,
    /// Alarms over, newest first.
    recent: VecDeque<AlarmRecord>,
    /// Silenced plants.
    suppressed: BTreeMap<String, Suppression>,
    /// Alarms not over dropped beyond [`MAX_RECORDS`].
    dropped: u64,
    /// Alarm events not published (their plant silenced).
    unpublished: u64,
    /// Commands refused.
    refused: u64,
}

/// The lifecycle of one diagnoser's alarms.
#[derive(Debug)]
pub struct AlarmBook {
    book: Mutex<Book>,
    max_shelve: Duration,
}

impl Default for AlarmBook {
    fn default() -> Self {
        Self::new(MAX_SHELVE)
    }
}

impl AlarmBook {
    /// An empty book whose shelves last at most `max_shelve`.
    pub fn new(max_shelve: Duration) -> Self {
        Self {
            book: Mutex::new(Book::default()),
            max_shelve,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Book> {
        self.book.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// An alarm of `plant` made at `now_ms`: whether to publish it.
    pub fn on_alarm(&self, plant: &Arc<str>, alarm: &Alarm, now_ms: u64) -> bool {
        let mut b = self.lock();
        let publish = b.on_alarm(plant, alarm, now_ms);
        b.unpublished += u64::from(!publish);
        publish
    }

    /// Apply `command` of operator `by` on `plant` at `now_ms`.
    ///
    /// # Errors
    /// The reason a command is refused (nothing changed).
    pub fn apply(
        &self,
        plant: &str,
        command: &AlarmCommand,
        by: &str,
        now_ms: u64,
    ) -> Result<Applied, String> {
        let mut b = self.lock();
        let applied = b.apply(plant, command, by, now_ms, self.max_shelve);
        b.refused += u64::from(applied.is_err());
        applied
    }

    /// Count a command refused before it reached the book (unreadable).
    pub fn refuse(&self) {
        self.lock().refused += 1;
    }
    /// End the shelves that ran out by `now_ms`.
    pub fn expire(&self, now_ms: u64) -> Vec<Expired> {
        let mut b = self.lock();
        let due: Vec<String> = b
            .suppressed
            .values()
            .filter(|s| s.until_ms.is_some_and(|u| u <= now_ms))
            .map(|s| s.plant.clone())
            .collect();
        due.into_iter()
            .map(|plant| Expired {
                action: OperatorAction {
                    plant: plant.clone(),
                    action: AlarmAction::Expire,
                    by: "diagnoser".into(),
                    time_ms: now_ms,
                    ids: Vec::new(),
                    until_ms: None,
                    note: None,
                },
                announce: b.unsilence(&plant),
            })
            .collect()
    }

    /// Restore the book from the journal: the alarms (oldest first), then the operators'
    /// actions in their order.
    pub fn restore(&self, alarms: Vec<Restored>, actions: &[OperatorAction]) {
        let mut b = self.lock();
        for a in alarms {
            let Some(id) = a.last.id else { continue };
            let active = matches!(a.last.event, AlarmEvent::Raise | AlarmEvent::Update);
            b.insert(AlarmRecord {
                plant: a.plant,
                id,
                state: AlarmState::of(active, false),
                raised_ms: a.raised_ms,
                cleared_ms: if active { None } else { a.cleared_ms },
                acknowledged_by: None,
                acknowledged_ms: None,
                published: a.published,
                last: a.last,
            });
        }
        for action in actions {
            match action.action {
                AlarmAction::Ack => {
                    for &id in &action.ids {
                        b.acknowledge(&action.plant, id, &action.by, action.time_ms);
                    }
                }
                AlarmAction::Shelve => b.silence(action, SuppressionKind::Shelved),
                AlarmAction::OutOfService => b.silence(action, SuppressionKind::OutOfService),
                AlarmAction::Unshelve | AlarmAction::InService | AlarmAction::Expire => {
                    b.suppressed.remove(&action.plant);
                }
            }
        }
    }

    /// Every alarm not over, the latest over, the silenced plants.
    pub fn list(&self) -> AlarmList {
        let b = self.lock();
        let mut alarms: Vec<AlarmRecord> = b.open.values().cloned().collect();
        alarms.sort_by_key(|r| (r.raised_ms, r.id));
        AlarmList {
            schema: Schema,
            alarms,
            recent: b.recent.iter().cloned().collect(),
            suppressed: b.suppressed.values().cloned().collect(),
            commands: false,
        }
    }

    /// The suppression of `plant`, if silenced.
    pub fn suppression(&self, plant: &str) -> Option<Suppression> {
        self.lock().suppressed.get(plant).cloned()
    }

    /// Counts by state.
    pub fn counts(&self) -> AlarmCounts {
        let b = self.lock();
        let mut c = AlarmCounts {
            unpublished: b.unpublished,
            refused_commands: b.refused,
            dropped: b.dropped,
            ..AlarmCounts::default()
        };
        for r in b.open.values() {
            match r.state {
                AlarmState::Unacknowledged => c.unacknowledged += 1,
                AlarmState::Acknowledged => c.acknowledged += 1,
                AlarmState::ClearedUnacknowledged => c.cleared_unacknowledged += 1,
                AlarmState::Normal => {}
            }
        }
        for s in b.suppressed.values() {
            match s.kind {
                SuppressionKind::Shelved => c.shelved += 1,
                SuppressionKind::OutOfService => c.out_of_service += 1,
            }
        }
        c
    }
}

impl AlarmRecord {
    fn state_active(&self) -> bool {
        matches!(
            self.state,
            AlarmState::Unacknowledged | AlarmState::Acknowledged
        )
    }
}

impl Book {
    fn on_alarm(&mut self, plant: &Arc<str>, alarm: &Alarm, now_ms: u64) -> bool {
        let silenced = self.silenced(plant, now_ms);
        let Some(id) = alarm.id else {
            return true; // a plant gone stale without an alarm: not an alarm's event
        };
        let key = (plant.clone(), id);
        match alarm.event {
            AlarmEvent::Raise | AlarmEvent::Update => {
                if let Some(r) = self.open.get_mut(&key) {
                    r.last.clone_from(alarm);
                    if !r.state_active() {
                        // Raised again under the same id (a replay): active again.
                        r.cleared_ms = None;
                        r.state = AlarmState::of(true, r.acknowledged_by.is_some());
                    }
                    return r.published && !silenced;
                }
                // A raise, or the update of an alarm continued from a journal or a
                // fleet member (published by whoever raised it).
                let published = alarm.event == AlarmEvent::Update || !silenced;
                self.insert(AlarmRecord {
                    plant: plant.to_string(),
                    id,
                    state: AlarmState::Unacknowledged,
                    raised_ms: now_ms,
                    cleared_ms: None,
                    acknowledged_by: None,
                    acknowledged_ms: None,
                    published,
                    last: alarm.clone(),
                });
                published && !silenced
            }
            AlarmEvent::Clear | AlarmEvent::Stale => match self.open.get_mut(&key) {
                Some(r) => {
                    r.last.clone_from(alarm);
                    r.cleared_ms.get_or_insert(now_ms);
                    r.state = AlarmState::of(false, r.acknowledged_by.is_some());
                    let published = r.published;
                    if r.state == AlarmState::Normal {
                        self.close(&key);
                    }
                    published
                }
                None => !silenced,
            },
        }
    }

    /// [`AlarmBook::apply`], with the book's longest shelve `max_shelve`.
    fn apply(
        &mut self,
        plant: &str,
        command: &AlarmCommand,
        by: &str,
        now_ms: u64,
        max_shelve: Duration,
    ) -> Result<Applied, String> {
        let mut action = OperatorAction {
            plant: plant.to_string(),
            action: command.action,
            by: by.to_string(),
            time_ms: now_ms,
            ids: Vec::new(),
            until_ms: None,
            note: command.note.clone(),
        };
        let mut announce = Vec::new();
        match command.action {
            AlarmAction::Ack => {
                let ids: Vec<u64> = match command.id {
                    Some(id) => match self.open.get(&(Arc::from(plant), id)) {
                        Some(r) if r.acknowledged_by.is_some() => Vec::new(),
                        Some(_) => vec![id],
                        None => {
                            return Err(format!(
                                "plant {plant} has no alarm {id} that is active or unacknowledged"
                            ));
                        }
                    },
                    None => self
                        .of_plant(plant)
                        .filter(|r| r.acknowledged_by.is_none())
                        .map(|r| r.id)
                        .collect(),
                };
                for &id in &ids {
                    self.acknowledge(plant, id, by, now_ms);
                }
                action.ids = ids;
            }
            AlarmAction::Shelve => {
                let Some(secs) = command.for_s.filter(|&s| s > 0) else {
                    return Err("shelve: give for_s, the shelve's length in seconds (> 0)".into());
                };
                if secs > max_shelve.as_secs() {
                    return Err(format!(
                        "shelve: for_s={secs} is longer than this diagnoser's longest shelve ({} s); take the plant out of service instead",
                        max_shelve.as_secs()
                    ));
                }
                if self
                    .suppressed
                    .get(plant)
                    .is_some_and(|s| s.kind == SuppressionKind::OutOfService)
                {
                    return Err(format!(
                        "plant {plant} is out of service: return it to service first"
                    ));
                }
                let until = now_ms.saturating_add(secs.saturating_mul(1000));
                action.until_ms = Some(until);
                self.silence(&action, SuppressionKind::Shelved);
            }
            AlarmAction::OutOfService => self.silence(&action, SuppressionKind::OutOfService),
            AlarmAction::Unshelve | AlarmAction::InService => {
                if !self.suppressed.contains_key(plant) {
                    return Err(format!(
                        "plant {plant} is neither shelved nor out of service"
                    ));
                }
                announce = self.unsilence(plant);
            }
            AlarmAction::Expire => {
                return Err("expire: written by the diagnoser when a shelve runs out, not an operator's command".into());
            }
        }
        Ok(Applied {
            acknowledged: action.ids.clone(),
            suppression: self.suppressed.get(plant).cloned(),
            alarms: self.of_plant(plant).cloned().collect(),
            announce,
            action,
        })
    }

    fn silenced(&self, plant: &str, now_ms: u64) -> bool {
        self.suppressed
            .get(plant)
            .is_some_and(|s| s.until_ms.is_none_or(|u| now_ms < u))
    }

    fn of_plant<'a>(&'a self, plant: &'a str) -> impl Iterator<Item = &'a AlarmRecord> + 'a {
        self.open
            .range((Arc::from(plant), 0)..=(Arc::from(plant), u64::MAX))
            .map(|(_, r)| r)
    }

    fn insert(&mut self, r: AlarmRecord) {
        let key = (Arc::from(r.plant.as_str()), r.id);
        let over = r.state == AlarmState::Normal;
        self.open.insert(key.clone(), r);
        if over {
            self.close(&key);
        }
        if self.open.len() > MAX_RECORDS {
            let oldest = self
                .open
                .iter()
                .filter(|(_, r)| !r.state_active())
                .min_by_key(|(_, r)| r.cleared_ms)
                .or_else(|| self.open.iter().min_by_key(|(_, r)| r.raised_ms))
                .map(|(k, _)| k.clone());
            if let Some(k) = oldest {
                self.open.remove(&k);
                self.dropped += 1;
            }
        }
    }

    fn close(&mut self, key: &(Arc<str>, u64)) {
        if let Some(r) = self.open.remove(key) {
            self.recent.push_front(r);
            self.recent.truncate(RECENT);
        }
    }

    fn acknowledge(&mut self, plant: &str, id: u64, by: &str, now_ms: u64) {
        let key = (Arc::from(plant), id);
        let Some(r) = self.open.get_mut(&key) else {
            return;
        };
        if r.acknowledged_by.is_some() {
            return;
        }
        r.acknowledged_by = Some(by.to_string());
        r.acknowledged_ms = Some(now_ms);
        r.state = AlarmState::of(r.state_active(), true);
        if r.state == AlarmState::Normal {
            self.close(&key);
        }
    }

    fn silence(&mut self, action: &OperatorAction, kind: SuppressionKind) {
        self.suppressed.insert(
            action.plant.clone(),
            Suppression {
                plant: action.plant.clone(),
                kind,
                by: action.by.clone(),
                since_ms: action.time_ms,
                until_ms: action.until_ms,
                note: action.note.clone(),
            },
        );
    }

    /// End the silence of `plant`: its active alarms never published, to announce now
    /// (marked published).
    fn unsilence(&mut self, plant: &str) -> Vec<Alarm> {
        self.suppressed.remove(plant);
        let lo = (Arc::from(plant), 0);
        let hi = (Arc::from(plant), u64::MAX);
        self.open
            .range_mut(lo..=hi)
            .filter(|(_, r)| r.state_active() && !r.published)
            .map(|(_, r)| {
                r.published = true;
                r.last.clone()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn alarm(event: AlarmEvent, id: u64, k: u64) -> Alarm {
        let mut a = Alarm::stale(k, None, Some(id));
        a.event = event;
        a
    }

    fn cmd(action: AlarmAction) -> AlarmCommand {
        AlarmCommand::new(action)
    }

    fn p() -> Arc<str> {
        Arc::from("p1")
    }

    #[test]
    fn an_alarm_goes_unacknowledged_acknowledged_normal() {
        let book = AlarmBook::default();
        assert!(book.on_alarm(&p(), &alarm(AlarmEvent::Raise, 10, 10), 1));
        assert_eq!(book.list().alarms[0].state, AlarmState::Unacknowledged);
        let a = book.apply("p1", &cmd(AlarmAction::Ack), "ann", 2).unwrap();
        assert_eq!(a.acknowledged, vec![10]);
        assert_eq!(a.alarms[0].state, AlarmState::Acknowledged);
        assert_eq!(a.alarms[0].acknowledged_by.as_deref(), Some("ann"));
        assert_eq!(a.action.ids, vec![10]);
        // A second ack acknowledges nothing more.
        let again = book.apply("p1", &cmd(AlarmAction::Ack), "bob", 3).unwrap();
        assert!(again.acknowledged.is_empty());
        assert!(book.on_alarm(&p(), &alarm(AlarmEvent::Clear, 10, 40), 4));
        let l = book.list();
        assert!(l.alarms.is_empty());
        assert_eq!(l.recent[0].state, AlarmState::Normal);
        assert_eq!(l.recent[0].cleared_ms, Some(4));
    }

    #[test]
    fn a_cleared_alarm_waits_for_its_acknowledgement() {
        let book = AlarmBook::default();
        book.on_alarm(&p(), &alarm(AlarmEvent::Raise, 10, 10), 1);
        book.on_alarm(&p(), &alarm(AlarmEvent::Clear, 10, 40), 2);
        assert_eq!(
            book.list().alarms[0].state,
            AlarmState::ClearedUnacknowledged
        );
        assert_eq!(book.counts().cleared_unacknowledged, 1);
        let mut one = cmd(AlarmAction::Ack);
        one.id = Some(11);
        let err = book.apply("p1", &one, "ann", 3).unwrap_err();
        assert!(err.contains("no alarm 11"), "{err}");
        one.id = Some(10);
        book.apply("p1", &one, "ann", 3).unwrap();
        assert!(book.list().alarms.is_empty());
        let refused = AlarmCounts {
            refused_commands: 1,
            ..AlarmCounts::default()
        };
        assert_eq!(book.counts(), refused, "nothing left, one command refused");
    }

    #[test]
    fn a_shelved_plant_publishes_no_raise_and_announces_it_when_unshelved() {
        let book = AlarmBook::default();
        let mut shelve = cmd(AlarmAction::Shelve);
        assert!(
            book.apply("p1", &shelve, "ann", 0)
                .unwrap_err()
                .contains("for_s")
        );
        shelve.for_s = Some(MAX_SHELVE.as_secs() + 1);
        assert!(
            book.apply("p1", &shelve, "ann", 0)
                .unwrap_err()
                .contains("longest")
        );
        shelve.for_s = Some(60);
        let a = book.apply("p1", &shelve, "ann", 1_000).unwrap();
        assert_eq!(a.suppression.as_ref().unwrap().until_ms, Some(61_000));
        assert!(!book.on_alarm(&p(), &alarm(AlarmEvent::Raise, 10, 10), 2_000));
        assert!(!book.on_alarm(&p(), &alarm(AlarmEvent::Update, 10, 20), 3_000));
        // Another plant is not silenced.
        assert!(book.on_alarm(&Arc::from("p2"), &alarm(AlarmEvent::Raise, 5, 5), 3_000));
        assert_eq!(book.counts().shelved, 1);
        let u = book
            .apply("p1", &cmd(AlarmAction::Unshelve), "ann", 4_000)
            .unwrap();
        assert_eq!(u.announce.len(), 1);
        assert_eq!(u.announce[0].k, 20, "the last event is announced");
        assert!(u.suppression.is_none());
        // Now published, so are its next events.
        assert!(book.on_alarm(&p(), &alarm(AlarmEvent::Clear, 10, 30), 5_000));
        assert!(
            book.apply("p1", &cmd(AlarmAction::Unshelve), "ann", 6_000)
                .is_err()
        );
    }

    #[test]
    fn the_clear_of_a_published_alarm_is_published_while_shelved() {
        let book = AlarmBook::default();
        assert!(book.on_alarm(&p(), &alarm(AlarmEvent::Raise, 10, 10), 1));
        let mut shelve = cmd(AlarmAction::Shelve);
        shelve.for_s = Some(60);
        book.apply("p1", &shelve, "ann", 2).unwrap();
        assert!(!book.on_alarm(&p(), &alarm(AlarmEvent::Update, 10, 20), 3));
        assert!(book.on_alarm(&p(), &alarm(AlarmEvent::Clear, 10, 30), 4));
        // A raise and clear wholly inside the shelve: neither is published.
        assert!(!book.on_alarm(&p(), &alarm(AlarmEvent::Raise, 40, 40), 5));
        assert!(!book.on_alarm(&p(), &alarm(AlarmEvent::Clear, 40, 50), 6));
        let records = book.list().alarms;
        assert_eq!(records.len(), 2);
        assert!(
            records
                .iter()
                .all(|r| r.state == AlarmState::ClearedUnacknowledged)
        );
        assert!(!records[1].published);
    }

    #[test]
    fn a_shelve_runs_out_and_out_of_service_does_not() {
        let book = AlarmBook::default();
        let mut shelve = cmd(AlarmAction::Shelve);
        shelve.for_s = Some(1);
        book.apply("p1", &shelve, "ann", 0).unwrap();
        let mut oos = cmd(AlarmAction::OutOfService);
        oos.note = Some("valve swap".into());
        book.apply("p2", &oos, "bob", 0).unwrap();
        assert!(!book.on_alarm(&p(), &alarm(AlarmEvent::Raise, 10, 10), 500));
        assert!(book.expire(999).is_empty());
        let e = book.expire(1_000);
        assert_eq!(e.len(), 1);
        assert_eq!(e[0].action.action, AlarmAction::Expire);
        assert_eq!(e[0].announce.len(), 1);
        assert!(
            book.expire(u64::MAX).is_empty(),
            "out of service has no expiry"
        );
        assert!(
            book.apply("p2", &shelve, "ann", 5)
                .unwrap_err()
                .contains("out of service")
        );
        let s = book.suppression("p2").unwrap();
        assert_eq!(
            (s.kind, s.by.as_str(), s.note.as_deref()),
            (SuppressionKind::OutOfService, "bob", Some("valve swap"))
        );
        book.apply("p2", &cmd(AlarmAction::InService), "bob", 6)
            .unwrap();
        assert!(book.suppression("p2").is_none());
    }

    #[test]
    fn a_full_book_lets_the_oldest_cleared_alarm_go_and_counts_it() {
        let book = AlarmBook::default();
        let plant = p();
        for id in 0..MAX_RECORDS as u64 {
            book.on_alarm(&plant, &alarm(AlarmEvent::Raise, id, id), id);
            book.on_alarm(&plant, &alarm(AlarmEvent::Clear, id, id), 1_000_000 + id);
        }
        assert_eq!(book.counts().cleared_unacknowledged, MAX_RECORDS as u64);
        let new = MAX_RECORDS as u64;
        assert!(book.on_alarm(&plant, &alarm(AlarmEvent::Raise, new, new), 2_000_000));
        let c = book.counts();
        assert_eq!((c.dropped, c.unacknowledged), (1, 1));
        let list = book.list();
        assert_eq!(list.alarms.len(), MAX_RECORDS);
        assert!(
            list.alarms.iter().all(|r| r.id != 0),
            "the oldest cleared one went"
        );
    }

    #[test]
    fn the_book_is_restored_from_the_journal() {
        let journal_alarms = vec![
            Restored {
                plant: "p1".into(),
                raised_ms: 1,
                cleared_ms: None,
                published: true,
                last: alarm(AlarmEvent::Update, 10, 20),
            },
            Restored {
                plant: "p2".into(),
                raised_ms: 2,
                cleared_ms: Some(3),
                published: true,
                last: alarm(AlarmEvent::Clear, 7, 30),
            },
            Restored {
                plant: "p3".into(),
                raised_ms: 2,
                cleared_ms: Some(3),
                published: true,
                last: alarm(AlarmEvent::Clear, 8, 30),
            },
        ];
        let actions = vec![
            OperatorAction {
                plant: "p1".into(),
                action: AlarmAction::Ack,
                by: "ann".into(),
                time_ms: 4,
                ids: vec![10],
                until_ms: None,
                note: None,
            },
            OperatorAction {
                plant: "p3".into(),
                action: AlarmAction::Ack,
                by: "ann".into(),
                time_ms: 4,
                ids: vec![8],
                until_ms: None,
                note: None,
            },
            OperatorAction {
                plant: "p2".into(),
                action: AlarmAction::Shelve,
                by: "bob".into(),
                time_ms: 5,
                ids: vec![],
                until_ms: Some(100),
                note: None,
            },
        ];
        let book = AlarmBook::default();
        book.restore(journal_alarms, &actions);
        let l = book.list();
        let states: Vec<_> = l
            .alarms
            .iter()
            .map(|r| (r.plant.as_str(), r.state))
            .collect();
        assert_eq!(
            states,
            [
                ("p1", AlarmState::Acknowledged),
                ("p2", AlarmState::ClearedUnacknowledged)
            ]
        );
        assert_eq!(l.recent.len(), 1);
        assert_eq!(l.suppressed[0].plant, "p2");
        // The restored alarm continues: its update is published.
        assert!(book.on_alarm(&p(), &alarm(AlarmEvent::Update, 10, 25), 6));
    }
}
