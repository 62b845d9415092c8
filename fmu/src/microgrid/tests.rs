//! Every rule of the `dcmg/1` format has a failing example here; each error must name the element
//! and the field and show the offending value.

use super::*;
use serde_json::{json, Value};

fn base() -> Value {
    json!({
        "schema": "dcmg/1",
        "name": "t",
        "v_nominal": 48.0, "v_min": 45.6, "v_max": 50.4,
        "dgs": [
            {"id": "DG1", "p_rated": 800.0, "r_t": 0.05, "l_t": 0.01, "c_t": 0.0022,
             "load": {"r": 5.0, "i": 3.0, "p": 0.0}},
            {"id": "DG2", "p_rated": 700.0, "r_t": 0.05, "l_t": 0.01, "c_t": 0.0022,
             "load": {"r": null, "i": 3.0, "p": 0.0}},
            {"id": "DG3", "p_rated": 700.0, "r_t": 0.05, "l_t": 0.01, "c_t": 0.0022,
             "load": {"r": 5.0, "i": 0.0, "p": 10.0}}
        ],
        "lines": [
            {"id": "L1", "from": "DG1", "to": "DG3", "r": 0.02, "l": 0.01},
            {"id": "L2", "from": "DG2", "to": "DG3", "r": 0.02, "l": 0.01}
        ]
    })
}

fn parse(v: Value) -> Result<Microgrid, MicrogridError> {
    Microgrid::from_json_str(&v.to_string(), "t.json")
}

fn error_of(v: Value) -> String {
    parse(v).expect_err("must be rejected").to_string()
}

#[test]
fn base_is_valid_and_incidence_follows_the_convention() {
    let m = parse(base()).unwrap();
    let b = m.incidence();
    assert_eq!(b.shape(), (3, 2));
    assert_eq!(b[(0, 0)], 1.0);
    assert_eq!(b[(2, 0)], -1.0);
    assert_eq!(b[(1, 1)], 1.0);
    assert_eq!(b[(2, 1)], -1.0);
    assert_eq!(b[(1, 0)], 0.0);
    // every column sums to zero: a line leaves one DG and enters another
    for l in 0..2 {
        assert_eq!(b.column(l).sum(), 0.0);
    }
    let rated = m.i_rated();
    assert!((rated[0] - 800.0 / 48.0).abs() < 1e-15);
    assert_eq!(m.load_conductance()[1], 0.0);
    assert_eq!(m.load_conductance()[0], 0.2);
    let lap = m.line_laplacian();
    assert!((lap[(2, 2)] - 100.0).abs() < 1e-12);
    assert!(lap.row_sum().iter().all(|s| s.abs() < 1e-12));
    assert_eq!(m.physical_neighbours(), vec![(0, 2), (1, 2)]);
}

#[test]
fn shipped_examples_parse() {
    for name in ["paper-4dg", "paper-4dg-varied", "paper-10dg"] {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../examples")
            .join(format!("{name}.json"));
        let m = Microgrid::from_path(&path).unwrap();
        assert_eq!(m.name, name);
    }
}

#[test]
fn round_trips_through_json() {
    let m = parse(base()).unwrap();
    let again = Microgrid::from_json_str(&m.to_json_pretty(), "again").unwrap();
    assert_eq!(m, again);
}

fn with(path: &[&str], value: Value) -> Value {
    let mut v = base();
    let mut cursor = &mut v;
    for key in &path[..path.len() - 1] {
        cursor = match key.parse::<usize>() {
            Ok(i) => &mut cursor[i],
            Err(_) => &mut cursor[*key],
        };
    }
    let last = path[path.len() - 1];
    cursor[last] = value;
    v
}

#[test]
fn each_positive_dg_field_is_checked() {
    for field in ["p_rated", "r_t", "l_t", "c_t"] {
        for (bad, shown) in [(json!(0.0), "0"), (json!(-0.002), "-0.002")] {
            let e = error_of(with(&["dgs", "2", field], bad));
            assert_eq!(
                e,
                format!("t.json: DG3.{field} must be > 0, got {shown}"),
                "{field}"
            );
        }
    }
}

#[test]
fn load_fields_are_checked() {
    assert_eq!(
        error_of(with(&["dgs", "0", "load", "r"], json!(0.0))),
        "t.json: DG1.load.r must be > 0, got 0"
    );
    assert_eq!(
        error_of(with(&["dgs", "0", "load", "i"], json!(-1.0))),
        "t.json: DG1.load.i must be >= 0, got -1"
    );
    assert_eq!(
        error_of(with(&["dgs", "1", "load", "p"], json!(-5.0))),
        "t.json: DG2.load.p must be >= 0, got -5"
    );
}

#[test]
fn line_fields_are_checked() {
    assert_eq!(
        error_of(with(&["lines", "1", "r"], json!(-0.1))),
        "t.json: L2.r must be > 0, got -0.1"
    );
    assert_eq!(
        error_of(with(&["lines", "1", "l"], json!(0.0))),
        "t.json: L2.l must be > 0, got 0"
    );
    assert_eq!(
        error_of(with(&["lines", "0", "from"], json!("DG9"))),
        "t.json: L1.from must name an existing DG, got \"DG9\""
    );
    assert_eq!(
        error_of(with(&["lines", "0", "to"], json!("nowhere"))),
        "t.json: L1.to must name an existing DG, got \"nowhere\""
    );
    assert_eq!(
        error_of(with(&["lines", "0", "to"], json!("DG1"))),
        "t.json: L1.to must differ from `from` (\"DG1\"), got \"DG1\""
    );
}

#[test]
fn voltage_band_is_checked() {
    assert_eq!(
        error_of(with(&["v_nominal"], json!(-48.0))),
        "t.json: microgrid.v_nominal must be > 0, got -48"
    );
    assert_eq!(
        error_of(with(&["v_min"], json!(0.0))),
        "t.json: microgrid.v_min must be > 0, got 0"
    );
    assert_eq!(
        error_of(with(&["v_min"], json!(49.0))),
        "t.json: microgrid.v_min must be <= v_nominal (48), got 49"
    );
    assert_eq!(
        error_of(with(&["v_max"], json!(47.0))),
        "t.json: microgrid.v_max must be >= v_nominal (48), got 47"
    );
}

#[test]
fn counts_are_checked() {
    let mut v = base();
    v["dgs"] = json!([v["dgs"][0].clone()]);
    v["lines"] = json!([]);
    assert_eq!(
        error_of(v),
        "t.json: microgrid.dgs must list at least 2 DGs, got 1"
    );
    assert_eq!(
        error_of(with(&["lines"], json!([]))),
        "t.json: microgrid.lines must list at least 1 line, got 0"
    );
}

#[test]
fn ids_are_unique_across_dgs_and_lines() {
    assert_eq!(
        error_of(with(&["dgs", "1", "id"], json!("DG1"))),
        "t.json: DG1.id must be unique (already used by a DG), got \"DG1\""
    );
    assert_eq!(
        error_of(with(&["lines", "1", "id"], json!("DG2"))),
        "t.json: DG2.id must be unique (already used by a DG), got \"DG2\""
    );
    assert!(error_of(with(&["dgs", "1", "id"], json!(""))).contains("id must be a non-empty name"));
    assert!(
        error_of(with(&["dgs", "1", "id"], json!("a\nb"))).contains("without control characters")
    );
}

#[test]
fn schema_and_name_are_checked() {
    assert_eq!(
        error_of(with(&["schema"], json!("dcmg/2"))),
        "t.json: microgrid.schema must be \"dcmg/1\", got \"dcmg/2\""
    );
    assert_eq!(
        error_of(with(&["name"], json!(" "))),
        "t.json: microgrid.name must not be empty, got \" \""
    );
}

#[test]
fn disconnected_grid_is_rejected() {
    let mut v = base();
    v["lines"] = json!([{"id": "L1", "from": "DG1", "to": "DG3", "r": 0.02, "l": 0.01}]);
    assert_eq!(
        error_of(v),
        "t.json: the physical graph is not connected: DG2 are not reachable from DG1"
    );
}

#[test]
fn unknown_and_missing_fields_name_the_element() {
    let e = error_of(with(&["dgs", "1", "colour"], json!("red")));
    assert!(e.starts_with("t.json: DG2: unknown field `colour`"), "{e}");
    let mut v = base();
    v["dgs"][2].as_object_mut().unwrap().remove("c_t");
    assert_eq!(error_of(v), "t.json: DG3: missing field `c_t`");
    let e = error_of(with(&["extra"], json!(1)));
    assert!(
        e.starts_with("t.json: microgrid: unknown field `extra`"),
        "{e}"
    );
    let e = error_of(with(&["lines", "0", "r"], json!("0.02")));
    assert!(e.starts_with("t.json: L1: invalid type: string"), "{e}");
    let mut v = base();
    v["dgs"][0].as_object_mut().unwrap().remove("id");
    assert_eq!(error_of(v), "t.json: dgs[0]: missing field `id`");
}

#[test]
fn malformed_json_is_one_line() {
    let e = Microgrid::from_json_str("{\"schema\": \"dcmg/1\",", "t.json")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("t.json: malformed JSON: EOF while parsing"),
        "{e}"
    );
    assert!(!e.contains('\n'));
    let e = Microgrid::from_json_str("[1, 2]", "t.json")
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("t.json: microgrid: invalid type"), "{e}");
}

#[test]
fn missing_file_is_reported() {
    let e = Microgrid::from_path(std::path::Path::new("/nonexistent/x.json"))
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("/nonexistent/x.json: cannot read:"), "{e}");
}

mod fuzz {
    //! The parser and validator never panic, whatever the bytes or the numbers.
    use super::*;
    use proptest::prelude::*;

    fn mutate(mut v: Value, path: Vec<usize>, replacement: Value) -> Value {
        fn walk(v: &mut Value, path: &[usize], replacement: Value) {
            let Some((&first, rest)) = path.split_first() else {
                *v = replacement;
                return;
            };
            match v {
                Value::Object(map) if !map.is_empty() => {
                    let key = map.keys().nth(first % map.len()).cloned().unwrap();
                    walk(map.get_mut(&key).unwrap(), rest, replacement)
                }
                Value::Array(items) if !items.is_empty() => {
                    let n = items.len();
                    walk(&mut items[first % n], rest, replacement)
                }
                _ => *v = replacement,
            }
        }
        walk(&mut v, &path, replacement);
        v
    }

    fn any_value() -> impl Strategy<Value = Value> {
        prop_oneof![
            Just(Value::Null),
            any::<bool>().prop_map(Value::from),
            any::<f64>()
                .prop_map(|x| serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)),
            (-1e300f64..1e300).prop_map(Value::from),
            any::<i64>().prop_map(Value::from),
            "[a-zA-Z0-9 ._\n\t-]{0,6}".prop_map(Value::from),
            Just(json!([])),
            Just(json!({})),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn mutated_documents_never_panic(path in proptest::collection::vec(0usize..16, 0..5), replacement in any_value()) {
            let text = mutate(base(), path, replacement).to_string();
            if let Err(e) = Microgrid::from_json_str(&text, "fuzz.json") {
                let message = e.to_string();
                prop_assert!(message.starts_with("fuzz.json"), "{}", message);
                prop_assert!(!message.contains('\n'), "{}", message);
            }
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
            let text = String::from_utf8_lossy(&bytes);
            prop_assert!(Microgrid::from_json_str(&text, "bytes.json").is_err() || text.contains("dcmg/1"));
        }

        #[test]
        fn truncations_never_panic(cut in 0usize..2000) {
            let text = base().to_string();
            let cut = cut.min(text.len());
            let _ = Microgrid::from_json_str(&text[..cut], "cut.json");
        }
    }
}

#[test]
fn converter_limits_are_checked_and_default_as_format_md_says() {
    let m = parse(base()).unwrap();
    assert_eq!(m.v_in(0), 120.0);
    assert!((m.i_max(1) - 1.5 * 700.0 / 48.0).abs() < 1e-12);
    let m = parse(with(&["dgs", "1", "i_max"], json!(20.0))).unwrap();
    assert_eq!(m.i_max(1), 20.0);
    assert_eq!(
        error_of(with(&["dgs", "0", "v_in"], json!(50.0))),
        "t.json: DG1.v_in must be finite and > v_max (50.4), got 50"
    );
    assert_eq!(
        error_of(with(&["dgs", "2", "i_max"], json!(0.0))),
        "t.json: DG3.i_max must be > 0, got 0"
    );
    assert!(error_of(with(&["dgs", "2", "i_max"], json!("10"))).contains("DG3"));
}

#[test]
fn the_default_envelope_runs_from_no_load_to_rated_loading() {
    let m = parse(base()).unwrap();
    // DG1: Y_L = 0.2 S is below I_rated / v_min = 800/48/45.6 ≈ 0.3655 S, which bounds y
    let rated_y = 800.0 / 48.0 / 45.6;
    assert_eq!(m.load_envelope(0).y, [0.0, rated_y]);
    assert_eq!(m.load_envelope(0).p, [0.0, 800.0]);
    // DG3 has a 10 W constant-power load: the default p range starts at 0, ends at p_rated
    assert_eq!(m.load_envelope(2).p, [0.0, 700.0]);
    let b = m.conductance_box();
    assert!(b.default);
    assert!((b.g_lo[0] - (0.0 - 800.0 / (45.6 * 45.6))).abs() < 1e-15);
    assert!((b.g_hi[0] - rated_y).abs() < 1e-15);
}

#[test]
fn a_file_envelope_is_used_and_checked() {
    let env = json!({"y": [0.1, 0.3], "p": [0.0, 50.0]});
    let m = parse(with(&["dgs", "0", "envelope"], env)).unwrap();
    assert_eq!(m.load_envelope(0).y, [0.1, 0.3]);
    let b = m.conductance_box();
    assert!(!b.default);
    assert!((b.g_lo[0] - (0.1 - 50.0 / (45.6 * 45.6))).abs() < 1e-15);
    assert!((b.g_hi[0] - 0.3).abs() < 1e-15);
    for (env, message) in [
        (
            json!({"y": [0.3, 0.1], "p": [0.0, 1.0]}),
            "t.json: DG1.envelope.y must have lo <= hi, got [0.3, 0.1]",
        ),
        (
            json!({"y": [-0.1, 0.3], "p": [0.0, 1.0]}),
            "t.json: DG1.envelope.y[0] must be finite and >= 0, got -0.1",
        ),
        (
            json!({"y": [0.0, 0.3], "p": [0.0, -1.0]}),
            "t.json: DG1.envelope.p[1] must be finite and >= 0, got -1",
        ),
        (
            json!({"y": [0.25, 0.3], "p": [0.0, 1.0]}),
            "t.json: DG1.envelope.y must contain the nominal load (0.2), got [0.25, 0.3]",
        ),
    ] {
        assert_eq!(error_of(with(&["dgs", "0", "envelope"], env)), message);
    }
    assert!(error_of(with(&["dgs", "0", "envelope"], json!({"y": [0, 1]}))).contains("DG1"));
    assert!(error_of(with(
        &["dgs", "0", "envelope"],
        json!({"y": [0, 1], "p": [0, 1], "q": 1})
    ))
    .contains("unknown field"));
}

/// `base()` with a `communication` block.
fn with_communication(block: Value) -> Value {
    let mut v = base();
    v["communication"] = block;
    v
}

#[test]
fn the_communication_block_is_read_with_its_defaults_and_round_trips() {
    // absent: the defaults of FORMAT.md
    let m = parse(base()).unwrap();
    assert_eq!(m.communication, None);
    let c = m.communication();
    assert_eq!(c.candidates, None);
    assert_eq!(c.resilience, Resilience::N1);
    assert_eq!((c.delay_s, c.settle_s), (0.01, 1.0));
    assert!(!m.to_json_pretty().contains("communication"));
    // partial: the others default
    let m = parse(with_communication(json!({"resilience": "none"}))).unwrap();
    let c = m.communication();
    assert_eq!(c.resilience, Resilience::None);
    assert_eq!((c.delay_s, c.settle_s, c.candidates), (0.01, 1.0, None));
    // complete
    let block = json!({"candidates": [["DG1", "DG2", 2.5], ["DG3", "DG1", 1.0]],
                       "resilience": "n-1", "delay_s": 0.02, "settle_s": 0.5});
    let m = parse(with_communication(block.clone())).unwrap();
    let c = m.communication();
    assert_eq!(
        c.candidates.as_deref(),
        Some(
            &[
                Candidate {
                    a: "DG1".into(),
                    b: "DG2".into(),
                    cost: 2.5
                },
                Candidate {
                    a: "DG3".into(),
                    b: "DG1".into(),
                    cost: 1.0
                }
            ][..]
        )
    );
    assert_eq!((c.delay_s, c.settle_s), (0.02, 0.5));
    // written back as read, and read back equal (also as a design's embedded microgrid)
    let written: Value = serde_json::from_str(&m.to_json_pretty()).unwrap();
    assert_eq!(written["communication"], block);
    assert_eq!(
        Microgrid::from_json_str(&m.to_json_pretty(), "again").unwrap(),
        m
    );
    let direct: Microgrid = serde_json::from_value(written).unwrap();
    assert_eq!(direct, m);
}

#[test]
fn every_rule_of_the_communication_block_is_refused_by_name() {
    let cases: [(Value, &str); 15] = [
        (json!([1]), "t.json: communication: must be an object, got [1]"),
        (
            json!({"delay": 0.01}),
            "t.json: communication.delay is not a field of the block (candidates, resilience, delay_s, settle_s), got 0.01",
        ),
        (
            json!({"candidates": [["DG1", "DG2", 1.0], ["DG2", "DG1", 2.0]]}),
            "t.json: communication.candidates[1] must not list a pair again (candidates[0], in either order), got [\"DG2\", \"DG1\", 2]",
        ),
        (
            json!({"candidates": [["DG1", "DG3", 1.0], ["DG1", "DG3", 1.0]]}),
            "t.json: communication.candidates[1] must not list a pair again (candidates[0], in either order), got [\"DG1\", \"DG3\", 1]",
        ),
        (
            json!({"candidates": [["DG1", "DG9", 1.0]]}),
            "t.json: communication.candidates[0] must name two DGs of the microgrid, got [\"DG1\", \"DG9\", 1]",
        ),
        (
            json!({"candidates": [["DG1", "L1", 1.0]]}),
            "t.json: communication.candidates[0] must name two DGs of the microgrid, got [\"DG1\", \"L1\", 1]",
        ),
        (
            json!({"candidates": [["DG1", "DG2", 1.0], ["DG2", "DG2", 1.0]]}),
            "t.json: communication.candidates[1] must join two different DGs, got [\"DG2\", \"DG2\", 1]",
        ),
        (
            json!({"candidates": [["DG1", "DG2", 0.0]]}),
            "t.json: communication.candidates[0] must have a cost that is finite and > 0, got [\"DG1\", \"DG2\", 0]",
        ),
        (
            json!({"candidates": [["DG1", "DG2", -1.5]]}),
            "t.json: communication.candidates[0] must have a cost that is finite and > 0, got [\"DG1\", \"DG2\", -1.5]",
        ),
        (
            json!({"candidates": [["DG1", "DG2"]]}),
            "t.json: communication.candidates[0] must be [a, b, cost] (two DG ids and a number), got [\"DG1\",\"DG2\"]",
        ),
        (
            json!({"candidates": []}),
            "t.json: communication.candidates must list at least one pair (omit it for the default candidates), got []",
        ),
        (
            json!({"delay_s": -0.001}),
            "t.json: communication.delay_s must be finite and >= 0, got -0.001",
        ),
        (
            json!({"settle_s": 0.0}),
            "t.json: communication.settle_s must be finite and > 0, got 0",
        ),
        (
            json!({"settle_s": "1 s"}),
            "t.json: communication.settle_s must be a number, got \"1 s\"",
        ),
        (
            json!({"resilience": "n-2"}),
            "t.json: communication.resilience must be \"n-1\" or \"none\", got \"n-2\"",
        ),
    ];
    for (block, want) in cases {
        assert_eq!(error_of(with_communication(block)), want);
    }
    // JSON has no NaN or infinity: a microgrid built in code is held to the same rules by
    // validate()
    let mut m = parse(base()).unwrap();
    m.communication = Some(Communication {
        candidates: Some(vec![Candidate {
            a: "DG1".into(),
            b: "DG2".into(),
            cost: f64::NAN,
        }]),
        ..Communication::default()
    });
    let e = m.validate("code").unwrap_err().to_string();
    assert!(
        e.starts_with("code: communication.candidates[0] must have a cost"),
        "{e}"
    );
}

#[test]
fn default_candidates_follow_format_md_and_the_file_overrides_them() {
    // DG1 – DG3 – DG2 in a line
    let m = parse(base()).unwrap();
    let hard = m.default_candidates(Graph::Hard, 3.0).unwrap();
    assert_eq!(hard.pairs(), vec![(0, 2), (1, 2)]);
    assert!(hard.links().iter().all(|l| l.cost == 1.0));
    let soft = m.default_candidates(Graph::Soft, 3.0).unwrap();
    assert_eq!(soft.pairs(), vec![(0, 1), (0, 2), (1, 2)]);
    let costs: Vec<f64> = soft.links().iter().map(|l| l.cost).collect();
    assert_eq!(costs, vec![3.0, 1.0, 1.0]);
    assert_eq!(soft.total_cost(), 5.0);
    assert_eq!(m.candidates(Graph::Hard, 3.0).unwrap(), hard);
    // the file's candidates, in its order and with its costs, whatever the rule
    let m = parse(with_communication(
        json!({"candidates": [["DG3", "DG2", 2.0], ["DG1", "DG2", 0.5]]}),
    ))
    .unwrap();
    let c = m.candidates(Graph::Hard, 3.0).unwrap();
    assert_eq!(c.pairs(), vec![(1, 2), (0, 1)]);
    assert_eq!(c.links()[0].cost, 2.0);
    assert_eq!(c, m.candidates(Graph::Soft, 9.0).unwrap());
}

#[test]
fn the_network_type_answers_what_the_designer_asks() {
    let g = CommGraph::new(4, [(0, 1, 1.0), (2, 1, 2.0), (3, 2, 1.0)]).unwrap();
    assert_eq!(g.pairs(), vec![(0, 1), (1, 2), (2, 3)]);
    assert_eq!(g.position(2, 1), Some(1));
    assert!(g.contains(3, 2) && !g.contains(0, 3));
    assert!(g.is_connected());
    assert_eq!(g.neighbours(2), vec![1, 3]);
    let cut = g.without(1);
    assert!(!cut.is_connected());
    assert_eq!(cut.components(), vec![0, 0, 1, 1]);
    assert_eq!(g.subgraph(&[2, 0]).pairs(), vec![(2, 3), (0, 1)]);
    let a = g.adjacency();
    assert_eq!(a, a.transpose());
    assert_eq!(a.sum(), 6.0);
    let l = g.laplacian(&[1.0, 2.0, 3.0]);
    assert!(l.row_sum().iter().all(|s| *s == 0.0));
    assert_eq!((l[(1, 1)], l[(1, 2)]), (3.0, -2.0));
    for (links, want) in [
        (vec![(0, 0, 1.0)], GraphError::SelfLoop { k: 0, i: 0 }),
        (
            vec![(0, 4, 1.0)],
            GraphError::OutOfRange { k: 0, i: 4, n: 4 },
        ),
        (
            vec![(0, 1, 1.0), (1, 0, 1.0)],
            GraphError::Duplicate {
                k: 1,
                i: 0,
                j: 1,
                first: 0,
            },
        ),
        (vec![(0, 1, 0.0)], GraphError::BadCost { k: 0, cost: 0.0 }),
    ] {
        assert_eq!(CommGraph::new(4, links).unwrap_err(), want);
    }
}
