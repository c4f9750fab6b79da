use super::mlp::{MinMax, MlpParts};
use super::*;

fn tiny() -> Mlp {
    let p = MlpParts {
        input_scaling: MinMax {
            min: vec![0.0, 1.0],
            max: vec![2.0, 1.0],
        },
        target_scaling: MinMax {
            min: vec![-3.0],
            max: vec![5.0],
        },
        hidden_weights: vec![vec![0.5, -1.0], vec![0.25, 2.0], vec![-0.7, 0.1]],
        hidden_biases: vec![0.1, -0.2, 0.3],
        output_weights: vec![vec![1.0, -0.5, 0.25]],
        output_biases: vec![0.05],
    };
    Mlp::try_from(p).unwrap()
}

#[test]
fn scaler_maps_to_unit_interval_and_constant_to_zero() {
    let s = MinMax::fit(&[vec![1.0, 4.0], vec![3.0, 4.0], vec![2.0, 4.0]]);
    // Exact: the endpoints and midpoint are representable and the arithmetic is exact.
    assert_eq!(
        (s.forward(0, 1.0), s.forward(0, 3.0), s.forward(0, 2.0)),
        (-1.0, 1.0, 0.0)
    );
    assert_eq!(s.forward(1, 4.0), 0.0);
    assert_eq!(s.forward(1, 9.0), 0.0);
    assert_eq!(s.reverse(0, s.forward(0, 2.5)), 2.5);
    assert_eq!(s.reverse(1, 0.3), 4.0);
}

#[test]
fn predict_matches_hand_computation() {
    let m = tiny();
    let x = [1.5, 7.0];
    // Scaled input: (0.5, 0) (feature 1 is constant).
    let a: Vec<f64> = [(0.5, 0.1), (0.25, -0.2), (-0.7, 0.3)]
        .iter()
        .map(|(w, b): &(f64, f64)| (w * 0.5 + b).tanh())
        .collect();
    let y = 0.05 + a[0] - 0.5 * a[1] + 0.25 * a[2];
    let want = -3.0 + 0.5 * (y + 1.0) * 8.0;
    // Same operations in another order: a few ulps.
    assert!((m.predict(&x)[0] - want).abs() < 1e-14);
}

#[test]
fn serde_round_trip_keeps_predictions() {
    let m = tiny();
    let json = serde_json::to_string(&m).unwrap();
    let back: Mlp = serde_json::from_str(&json).unwrap();
    assert_eq!(back, m);
    for x in [[0.0, 1.0], [1.3, -2.0], [5.0, 0.5]] {
        // serde_json writes floats in shortest round-trip form, so the model is exact.
        assert_eq!(back.predict(&x), m.predict(&x));
    }
}

#[test]
fn bad_models_are_rejected_with_reasons() {
    let good = serde_json::to_value(tiny()).unwrap();
    let cases: [(&str, serde_json::Value, &str); 5] = [
        (
            "hidden_weights",
            serde_json::json!([[0.5, -1.0], [0.25, 2.0]]),
            "hidden_weights has 2 rows, expected 3",
        ),
        (
            "output_weights",
            serde_json::json!([[1.0, -0.5]]),
            "output_weights row 0 has 2 entries, expected 3",
        ),
        (
            "output_biases",
            serde_json::json!([0.0, 1.0]),
            "output_biases has 2 entries, expected 1",
        ),
        (
            "hidden_biases",
            serde_json::json!(vec![0.0; 65]),
            "1..=64 neurons",
        ),
        (
            "target_scaling",
            serde_json::json!({"min": [1.0], "max": [0.0]}),
            "min <= max",
        ),
    ];
    for (field, value, needle) in cases {
        let mut v = good.clone();
        v[field] = value;
        let err = serde_json::from_value::<Mlp>(v.clone())
            .unwrap_err()
            .to_string();
        assert!(err.contains(needle), "{field}: {err}");
        let parts: MlpParts = serde_json::from_value(v).unwrap();
        assert!(matches!(Mlp::try_from(parts), Err(NnError::BadModel(m)) if m.contains(needle)));
    }
    let mut parts: MlpParts = serde_json::from_value(good.clone()).unwrap();
    parts.hidden_biases[1] = f64::NAN;
    let err = Mlp::try_from(parts).unwrap_err();
    assert!(
        matches!(&err, NnError::BadModel(m) if m.contains("not finite")),
        "{err}"
    );
    let mut v = good;
    v["extra"] = serde_json::json!(1);
    assert!(serde_json::from_value::<Mlp>(v).is_err());
}

#[test]
fn bad_configs_are_rejected() {
    let d = TrainConfig::default();
    assert_eq!(d.validate(), Ok(()));
    let cases = [
        (
            TrainConfig {
                hidden: 0,
                ..d.clone()
            },
            "hidden = 0",
        ),
        (
            TrainConfig {
                hidden: 65,
                ..d.clone()
            },
            "hidden = 65",
        ),
        (
            TrainConfig {
                max_epochs: 0,
                ..d.clone()
            },
            "max_epochs",
        ),
        (
            TrainConfig {
                validation_fraction: 1.0,
                ..d.clone()
            },
            "validation_fraction",
        ),
        (
            TrainConfig {
                validation_fraction: -0.1,
                ..d.clone()
            },
            "validation_fraction",
        ),
        (
            TrainConfig {
                mu_inc: 1.0,
                ..d.clone()
            },
            "mu_inc",
        ),
        (
            TrainConfig {
                goal: f64::NAN,
                ..d.clone()
            },
            "goal",
        ),
        (
            TrainConfig {
                max_fail: 0,
                ..d.clone()
            },
            "max_fail",
        ),
    ];
    for (c, needle) in cases {
        let err = c.validate().unwrap_err();
        assert!(
            matches!(&err, NnError::Config(m) if m.contains(needle)),
            "{err}"
        );
    }
    let parsed: TrainConfig = serde_json::from_str(r#"{"hidden": 4}"#).unwrap();
    assert_eq!(parsed, TrainConfig { hidden: 4, ..d });
    assert!(serde_json::from_str::<TrainConfig>(r#"{"hiden": 4}"#).is_err());
}
