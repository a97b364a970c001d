//! `mot train centre-refiner` end to end: a refiner fitted for the shipped
//! detector on two fresh scenes, saved with the rest of its model.

use std::process::ExitCode;

use anyhow::Context;
use candle_core::Device;
use clap::Parser;
use detector::Detector;
use motfront::Class;

#[test]
fn a_refiner_is_fitted_and_saved_with_the_model() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let root = dir.path().join("data");
    crate::track::generate(&root, 6161)?;
    let out = dir.path().join("model");
    let args = [
        "mot",
        "train",
        "centre-refiner",
        "--data",
        root.to_str().unwrap_or_default(),
        "--out",
        out.to_str().unwrap_or_default(),
        "--splits",
        "train,test",
        "--frame-stride",
        "6",
        "--max-frames",
        "6",
        "--val-frames",
        "2",
        "--trees",
        "5",
        "--min-leaf",
        "1",
        "--min-samples",
        "1",
        "--quiet",
    ];
    assert_eq!(
        mot::run(mot::Cli::try_parse_from(args)?)?,
        ExitCode::SUCCESS
    );
    let det = Detector::load(&out, &Device::Cpu)?;
    let r = det
        .centre_refiner()
        .context("the saved model has no centre refiner")?;
    assert!(Class::ALL.iter().any(|c| r.covers(*c)));
    // The rescorer, left out while collecting (as tracking does), is
    // saved with the model.
    let shipped = Detector::load_default(&Device::Cpu)?;
    assert!(shipped.rescorer().is_some());
    assert_eq!(det.rescorer(), shipped.rescorer());
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(
        out.join("centre_refiner_report.json"),
    )?)?;
    assert!(report["train"]["n"].as_u64().unwrap_or(0) > 0, "{report}");
    assert_eq!(report["detector_proposals"], 100);
    // Too few samples for any class: an error, and nothing is saved
    // (before, an empty refiner was, with exit code 0).
    let out2 = dir.path().join("model2");
    let mut few = args.to_vec();
    let o2 = out2.to_str().unwrap_or_default();
    let at = |flag: &str| few.iter().position(|a| *a == flag).map_or(0, |i| i + 1);
    let (o, m) = (at("--out"), at("--min-samples"));
    few[o] = o2;
    few[m] = "1000000";
    let e = mot::run(mot::Cli::try_parse_from(&few)?).unwrap_err();
    assert!(
        format!("{e:#}").contains("no class has --min-samples 1000000"),
        "{e:#}"
    );
    assert!(!out2.join(detector::WEIGHTS_FILE).exists());
    // The first model's folder is not replaced without --overwrite.
    let e = mot::run(mot::Cli::try_parse_from(args)?).unwrap_err();
    assert!(format!("{e:#}").contains("--overwrite"), "{e:#}");
    Ok(())
}
