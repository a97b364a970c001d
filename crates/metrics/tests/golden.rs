//! Golden cases written by `tools/motmetrics_crosscheck.py --bless` from
//! py-motmetrics 1.4: every count and rate must agree to 1e-9.

use std::collections::BTreeMap;
use std::path::Path;

use metrics::{evaluate, read_tracks, EvalConfig, Summary};
use serde_json::Value;

fn flat(s: &Summary) -> BTreeMap<String, f64> {
    let mut m = BTreeMap::new();
    if let Value::Object(o) = serde_json::to_value(&s.counts).unwrap() {
        for (k, v) in o {
            m.insert(k, v.as_f64().unwrap());
        }
    }
    for (k, v) in [
        ("precision", s.precision),
        ("recall", s.recall),
        ("f1", s.f1),
        ("mota", s.mota),
        ("motp", s.motp),
        ("idf1", s.idf1),
        ("idp", s.idp),
        ("idr", s.idr),
    ] {
        m.insert(k.to_string(), v);
    }
    m
}

fn check_value(path: &str, exp: &Value, got: f64, errs: &mut Vec<String>) {
    let ok = match exp {
        Value::String(s) if s == "nan" => got.is_nan(),
        Value::String(s) if s == "inf" => got == f64::INFINITY,
        Value::String(s) if s == "-inf" => got == f64::NEG_INFINITY,
        Value::Number(n) => (n.as_f64().unwrap() - got).abs() <= 1e-9,
        _ => false,
    };
    if !ok {
        errs.push(format!("{path}: expected {exp}, got {got}"));
    }
}

fn check_summary(path: &str, exp: &Value, got: &Summary, errs: &mut Vec<String>) {
    let got = flat(got);
    let exp = exp.as_object().unwrap();
    for (k, v) in exp {
        match got.get(k) {
            Some(g) => check_value(&format!("{path}.{k}"), v, *g, errs),
            None => errs.push(format!("{path}.{k}: missing")),
        }
    }
    assert!(
        exp.len() >= 25,
        "{path}: golden file compares only {} fields",
        exp.len()
    );
}

fn check_map(path: &str, exp: &Value, got: &BTreeMap<String, Summary>, errs: &mut Vec<String>) {
    let exp = exp.as_object().unwrap();
    let ek: Vec<&String> = exp.keys().collect();
    let gk: Vec<&String> = got.keys().collect();
    if ek != gk {
        errs.push(format!("{path}: keys {gk:?}, expected {ek:?}"));
        return;
    }
    for (k, v) in exp {
        check_summary(&format!("{path}.{k}"), v, &got[k], errs);
    }
}

#[test]
fn agrees_with_py_motmetrics_on_golden_cases() -> anyhow::Result<()> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let mut dirs: Vec<_> = std::fs::read_dir(&root)?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    dirs.sort();
    assert!(
        dirs.len() >= 6,
        "expected golden cases under {}",
        root.display()
    );
    let mut errs = Vec::new();
    for dir in &dirs {
        let golden: Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json"))?)?;
        let cfg: EvalConfig = serde_json::from_value(golden["config"].clone())?;
        let gt = read_tracks(&dir.join("gt.csv"))?;
        let pred = read_tracks(&dir.join("pred.csv"))?;
        let rep = evaluate(&gt, &pred, &cfg)?;
        let exp = &golden["expected"];
        let name = dir.file_name().unwrap().to_string_lossy().to_string();
        check_summary(
            &format!("{name}.overall"),
            &exp["overall"],
            &rep.overall,
            &mut errs,
        );
        check_map(
            &format!("{name}.per_class"),
            &exp["per_class"],
            &rep.per_class,
            &mut errs,
        );
        check_map(
            &format!("{name}.per_sequence"),
            &exp["per_sequence"],
            &rep.per_sequence,
            &mut errs,
        );
        check_value(
            &format!("{name}.averaged_mota"),
            &exp["averaged_mota"],
            rep.averaged_mota,
            &mut errs,
        );
    }
    assert!(
        errs.is_empty(),
        "{} differences:\n{}",
        errs.len(),
        errs.join("\n")
    );
    Ok(())
}
