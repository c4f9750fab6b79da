//! Round trips of every message, the schema check, and the message tables of
//! docs/messages.md (the wire specification the README links to) against the types.

use std::collections::{BTreeMap, BTreeSet};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::*;
use crate::numeric::ident::IdentPath;

#[derive(Debug, PartialEq, Serialize, Deserialize)]
struct M {
    #[serde(default)]
    schema: Schema,
    x: u8,
}

#[test]
fn schema_is_written_and_checked() {
    let text = serde_json::to_string(&M {
        schema: Schema,
        x: 3,
    })
    .unwrap();
    assert_eq!(text, r#"{"schema":1,"x":3}"#);
    let back: M = serde_json::from_str(&text).unwrap();
    assert_eq!(back.x, 3);
    // Absent: the current version.
    assert!(serde_json::from_str::<M>(r#"{"x":3}"#).is_ok());
    let err = serde_json::from_str::<M>(r#"{"schema":2,"x":3}"#).unwrap_err();
    assert!(err.to_string().contains("schema version 2"), "{err}");
    assert!(serde_json::from_str::<M>(r#"{"schema":"1","x":3}"#).is_err());
}

fn deltas() -> BTreeMap<String, f64> {
    BTreeMap::from([("a_row1".to_string(), 0.25), ("b2".to_string(), 0.0)])
}

fn thresholds() -> Thresholds {
    Thresholds {
        false_alarm: 1e-3,
        consistency: 1e-6,
        residue: 2e-3,
        windows: 2000,
        measurement_std: 0.01,
        process_std: 0.0,
        block_rows: 4,
        columns: 100,
        path: IdentPath::Tracked,
    }
}

/// An Estimate with every field set (1×1 matrices, K = 2).
fn estimate() -> Estimate {
    let h = |v: f64| nalgebra::DMatrix::from_element(1, 1, v);
    let mut markov = MatrixList::default();
    markov.set_from(&[h(0.0), h(1.0), h(-0.5)]);
    let mut residue = MatrixList::default();
    residue.set_from(&[h(1e-3), h(-2e-3)]);
    Estimate {
        schema: Schema,
        k: 41,
        state: Some(HealthState::Faulty),
        consistency: Some(3.5e-9),
        n: Some(2),
        path: Some(IdentPath::Tracked),
        markov: Some(markov),
        residue: Some(residue),
        residue_norm: Some(2.2e-3),
        delta_ann: Some(0.2001),
        delta_model: Some(0.19999999999999998),
        delta_model_stderr: Some(1e-7),
        direction: Some("a_row1".into()),
        margin: Some(12.5),
        runner_up: Some("b2".into()),
        isolated: Some("a_row1".into()),
        evidence_windows: Some(12),
        direction_accumulated: Some("a_row1".into()),
        margin_accumulated: Some(40.0),
        delta_accumulated: Some(0.2),
        delta_accumulated_stderr: Some(4e-8),
        score: Some(31.5),
        alarm_id: Some(30),
        error: Some("not identified".into()),
        reset: Some(WindowReset::Overload),
        diagnoser: Some("d1".into()),
    }
}

fn journal_entry() -> JournalEntry {
    JournalEntry {
        seq: 40,
        plant: "p1".into(),
        time_ms: 1_766_000_000_000,
        published: true,
        alarm: alarm(),
    }
}

fn suppression() -> Suppression {
    Suppression {
        plant: "p1".into(),
        kind: SuppressionKind::Shelved,
        by: "ann".into(),
        since_ms: 1_766_000_000_000,
        until_ms: Some(1_766_000_600_000),
        note: Some("valve swap".into()),
    }
}

fn alarm_record() -> AlarmRecord {
    AlarmRecord {
        plant: "p1".into(),
        id: 30,
        state: AlarmState::Acknowledged,
        raised_ms: 1_766_000_000_000,
        cleared_ms: None,
        acknowledged_by: Some("ann".into()),
        acknowledged_ms: Some(1_766_000_001_000),
        published: true,
        last: alarm(),
    }
}

fn alarm_counts() -> AlarmCounts {
    AlarmCounts {
        unacknowledged: 1,
        acknowledged: 2,
        cleared_unacknowledged: 3,
        shelved: 1,
        out_of_service: 0,
        unpublished: 4,
        refused_commands: 1,
        dropped: 0,
    }
}

fn journal() -> JournalStatus {
    JournalStatus {
        path: "/var/lib/markov-fdi/journal.sqlite".into(),
        synchronous: "normal".into(),
        ok: false,
        written: 12,
        failures: 1,
        entries: Some(40),
        last_error: Some("database or disk is full".into()),
    }
}

fn fleet() -> FleetStatus {
    FleetStatus {
        shared: true,
        weight: 1.0,
        members: vec![
            FleetMember {
                id: "d".into(),
                weight: 1.0,
            },
            FleetMember {
                id: "e".into(),
                weight: 2.0,
            },
        ],
        not_owned: 40,
        released_plants: 1,
    }
}

fn counters() -> PlantCounters {
    PlantCounters {
        schema: Schema,
        counts: Counts {
            messages: 10,
            received: 12,
            processed: 11,
            identified: 9,
            alarms: 2,
            gaps: 1,
            replayed: 22,
            history_fills: 1,
            history_malformed: 1,
            replay_rejected: 2,
            unsent: 3,
            rejected: BTreeMap::from([("malformed".to_string(), 1)]),
            rate_hz: 99.5,
        },
        last_k: Some(11),
        window_fill: 12,
        window_len: 23,
        state: Some(HealthState::Faulty),
        active_alarm: Some(alarm()),
        suppression: Some(suppression()),
    }
}

/// An update of alarm 30 with every field set.
fn alarm() -> Alarm {
    let mut a = Alarm::of_estimate(
        AlarmEvent::Update,
        Some(30),
        Some(HealthState::Transient),
        &estimate(),
        Some(14.2),
    );
    a.rule = Some(DetectionRule::Sequential);
    a.note = Some("the fault ended while this alarm's diagnoser was away".into());
    a
}

/// One fully populated value of every message, by its type name.
fn examples() -> Vec<(&'static str, serde_json::Value)> {
    let v = |x: &dyn erased::Ser| x.value();
    let est = estimate();
    vec![
        (
            "IoSample",
            v(&IoSample {
                schema: Schema,
                k: 5,
                t: 0.05,
                u: vec![0.5],
                y: vec![-1.25],
            }),
        ),
        (
            "Truth",
            v(&Truth {
                schema: Schema,
                k: 5,
                deltas: deltas(),
            }),
        ),
        (
            "FaultCommand",
            v(&FaultCommand {
                schema: Schema,
                direction: Some("a_row1".into()),
                delta: Some(DeltaValue::Number(0.3)),
                duration_samples: Some(100),
                clear: true,
            }),
        ),
        (
            "FaultAck",
            v(&FaultAck {
                schema: Schema,
                ok: true,
                plant: "p1".into(),
                applied: deltas(),
                from_k: 60,
                until_k: Some(160),
                warning: Some("the plant is now unstable".into()),
            }),
        ),
        ("ErrorReply", v(&ErrorReply::new("unknown direction 'x'"))),
        ("Estimate", v(&est)),
        ("Alarm", v(&alarm())),
        (
            "PlantStatus",
            v(&PlantStatus {
                schema: Schema,
                role: "plant".into(),
                plant: "p1".into(),
                k: 500,
                published: 500,
                rate_hz: 250.0,
                deltas: deltas(),
                commands_applied: 1,
                commands_rejected: 2,
                diverged_at_k: Some(480),
            }),
        ),
        ("PlantCounters", v(&counters())),
        ("FleetStatus", v(&fleet())),
        ("JournalStatus", v(&journal())),
        ("JournalEntry", v(&journal_entry())),
        (
            "AlarmCommand",
            v(&AlarmCommand {
                id: Some(30),
                for_s: Some(600),
                note: Some("on it".into()),
                ..AlarmCommand::new(AlarmAction::Ack)
            }),
        ),
        (
            "AlarmCommandReply",
            v(&AlarmCommandReply {
                schema: Schema,
                ok: true,
                plant: "p1".into(),
                action: AlarmAction::Ack,
                by: "ann".into(),
                time_ms: 1_766_000_001_000,
                diagnoser: "d".into(),
                acknowledged: vec![30],
                suppression: Some(suppression()),
                alarms: vec![alarm_record()],
            }),
        ),
        ("Suppression", v(&suppression())),
        ("AlarmRecord", v(&alarm_record())),
        ("AlarmCounts", v(&alarm_counts())),
        (
            "OperatorAction",
            v(&OperatorAction {
                plant: "p1".into(),
                action: AlarmAction::Shelve,
                by: "ann".into(),
                time_ms: 1_766_000_000_000,
                ids: vec![],
                until_ms: Some(1_766_000_600_000),
                note: None,
            }),
        ),
        (
            "AlarmList",
            v(&AlarmList {
                schema: Schema,
                alarms: vec![alarm_record()],
                recent: vec![],
                suppressed: vec![suppression()],
                commands: true,
            }),
        ),
        (
            "AlarmHistory",
            v(&AlarmHistory {
                schema: Schema,
                diagnoser: "d".into(),
                plant: "p1".into(),
                entries: vec![journal_entry()],
                next: Some(41),
            }),
        ),
        (
            "DiagnoserStatus",
            v(&DiagnoserStatus {
                schema: Schema,
                role: "diagnoser".into(),
                id: "d".into(),
                workers: 2,
                uptime_s: 1.5,
                cpu_s: Some(0.5),
                rss_bytes: Some(1 << 24),
                push_s: 0.1,
                unroutable: 0,
                max_plants: 10_000,
                refused_plants: 3,
                evicted_plants: 1,
                evicted_samples: 0,
                fleet: fleet(),
                journal: Some(journal()),
                alarms: alarm_counts(),
                totals: Totals::of([&counters()]),
                plants: Some(BTreeMap::from([("p1".to_string(), counters())])),
                model: ModelInfo {
                    created_by: "markov-fdi 0.1.0".into(),
                    directions: vec!["a_row1".into()],
                    thresholds: thresholds(),
                },
            }),
        ),
    ]
}

/// Serialise as JSON without naming the type (for the table of examples).
mod erased {
    pub trait Ser {
        fn value(&self) -> serde_json::Value;
    }
    impl<T: serde::Serialize> Ser for T {
        fn value(&self) -> serde_json::Value {
            serde_json::to_value(self).unwrap()
        }
    }
}

fn round_trip<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(x: &T) {
    let text = serde_json::to_string(x).unwrap();
    let back: T = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    assert_eq!(&back, x, "{text}");
}

#[test]
fn every_message_survives_a_round_trip() {
    let est = estimate();
    round_trip(&est);
    round_trip(&Estimate::default());
    round_trip(&Alarm::of_change(None, &est));
    round_trip(&counters());
    round_trip(&FaultCommand::set("a_row1", -0.5).for_samples(3));
    round_trip(&FaultCommand::clear_all());
    round_trip(&ErrorReply::new("no"));
    round_trip(&thresholds());
    // Typed round trips of the rest, through the examples' JSON.
    for (name, value) in examples() {
        // A part of a message (not sent alone) carries no schema of its own.
        let parts = [
            "FleetStatus",
            "JournalStatus",
            "JournalEntry",
            "Suppression",
            "AlarmRecord",
            "AlarmCounts",
            "OperatorAction",
        ];
        if !parts.contains(&name) {
            assert_eq!(value["schema"], SCHEMA_VERSION, "{name} carries the schema");
        }
        let text = value.to_string();
        let again = match name {
            "IoSample" => serde_json::to_value(serde_json::from_str::<IoSample>(&text).unwrap()),
            "Truth" => serde_json::to_value(serde_json::from_str::<Truth>(&text).unwrap()),
            "FaultCommand" => {
                serde_json::to_value(serde_json::from_str::<FaultCommand>(&text).unwrap())
            }
            "FaultAck" => serde_json::to_value(serde_json::from_str::<FaultAck>(&text).unwrap()),
            "ErrorReply" => {
                serde_json::to_value(serde_json::from_str::<ErrorReply>(&text).unwrap())
            }
            "Estimate" => serde_json::to_value(serde_json::from_str::<Estimate>(&text).unwrap()),
            "Alarm" => serde_json::to_value(serde_json::from_str::<Alarm>(&text).unwrap()),
            "PlantStatus" => {
                serde_json::to_value(serde_json::from_str::<PlantStatus>(&text).unwrap())
            }
            "PlantCounters" => {
                serde_json::to_value(serde_json::from_str::<PlantCounters>(&text).unwrap())
            }
            "DiagnoserStatus" => {
                serde_json::to_value(serde_json::from_str::<DiagnoserStatus>(&text).unwrap())
            }
            "FleetStatus" => {
                serde_json::to_value(serde_json::from_str::<FleetStatus>(&text).unwrap())
            }
            "JournalStatus" => {
                serde_json::to_value(serde_json::from_str::<JournalStatus>(&text).unwrap())
            }
            "JournalEntry" => {
                serde_json::to_value(serde_json::from_str::<JournalEntry>(&text).unwrap())
            }
            "AlarmHistory" => {
                serde_json::to_value(serde_json::from_str::<AlarmHistory>(&text).unwrap())
            }
            "AlarmCommand" => {
                serde_json::to_value(serde_json::from_str::<AlarmCommand>(&text).unwrap())
            }
            "AlarmCommandReply" => {
                serde_json::to_value(serde_json::from_str::<AlarmCommandReply>(&text).unwrap())
            }
            "Suppression" => {
                serde_json::to_value(serde_json::from_str::<Suppression>(&text).unwrap())
            }
            "AlarmRecord" => {
                serde_json::to_value(serde_json::from_str::<AlarmRecord>(&text).unwrap())
            }
            "AlarmCounts" => {
                serde_json::to_value(serde_json::from_str::<AlarmCounts>(&text).unwrap())
            }
            "OperatorAction" => {
                serde_json::to_value(serde_json::from_str::<OperatorAction>(&text).unwrap())
            }
            "AlarmList" => serde_json::to_value(serde_json::from_str::<AlarmList>(&text).unwrap()),
            other => panic!("no reader for {other}"),
        }
        .unwrap();
        assert_eq!(again, value, "{name}");
    }
}

#[test]
fn readers_refuse_other_versions_unknown_fields_and_ragged_matrices() {
    let other = r#"{"schema":2,"k":1,"t":0,"u":[1],"y":[1]}"#;
    let err = serde_json::from_str::<IoSample>(other).unwrap_err();
    assert!(err.to_string().contains("schema version 2"), "{err}");
    let typo = r#"{"k":1,"t":0,"u":[1],"y":[1],"z":0}"#;
    assert!(serde_json::from_str::<IoSample>(typo).is_err());
    let mut v = serde_json::to_value(estimate()).unwrap();
    v["markov"] = serde_json::json!([[[1.0]], [[1.0, 2.0]]]);
    let err = serde_json::from_value::<Estimate>(v).unwrap_err();
    assert!(err.to_string().contains("matrix 1"), "{err}");
    let mut v = serde_json::to_value(estimate()).unwrap();
    v["stat"] = 1.into();
    assert!(serde_json::from_value::<Estimate>(v).is_err());
}

#[test]
fn matrix_lists_read_back_entry_for_entry() {
    let e = estimate();
    let text = serde_json::to_string(&e).unwrap();
    assert!(
        text.contains(r#""markov":[[[0.0]],[[1.0]],[[-0.5]]]"#),
        "{text}"
    );
    let back: Estimate = serde_json::from_str(&text).unwrap();
    let m = back.markov.unwrap();
    assert_eq!((m.len(), m.get(2, 0, 0)), (3, -0.5));
}

/// The field names of the docs/messages.md table under the heading "#### `Name`".
fn readme_fields(readme: &str, name: &str) -> Option<BTreeSet<String>> {
    let heading = format!("#### `{name}`");
    let start = readme.lines().position(|l| l.trim() == heading)?;
    let fields = readme
        .lines()
        .skip(start + 1)
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .filter_map(|l| {
            let cell = l.split('|').nth(1)?.trim();
            let name = cell.strip_prefix('`')?.strip_suffix('`')?;
            Some(name.to_string())
        })
        .collect();
    Some(fields)
}

#[test]
fn the_readme_tables_match_the_types() {
    // The name stays from when the tables were in README.md; they are in docs/ now.
    let readme = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/messages.md"));
    for (name, value) in examples() {
        let fields: BTreeSet<String> = value
            .as_object()
            .unwrap_or_else(|| panic!("{name} is an object"))
            .keys()
            .cloned()
            .collect();
        let documented = readme_fields(readme, name)
            .unwrap_or_else(|| panic!("docs/messages.md has no table under #### `{name}`"));
        assert_eq!(
            documented, fields,
            "docs/messages.md table of {name} (left) against the type's fields (right)"
        );
    }
}
