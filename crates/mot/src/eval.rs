//! `mot eval`: CLEAR-MOT, IDF1 and per-class tables for a tracks CSV.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};

/// Arguments of `mot eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Ground truth: a tracks CSV file, or a generated dataset root (or one
    /// scene folder) whose annotations are used.
    #[arg(long)]
    pub gt: PathBuf,
    /// Predictions: a tracks CSV file.
    #[arg(long)]
    pub pred: PathBuf,
    /// Match gate: maximum centre distance in metres [default: 0.4].
    #[arg(long)]
    pub threshold: Option<f64>,
    /// Allow only same-class matches in the overall and per-sequence tables.
    #[arg(long)]
    pub class_aware: bool,
    /// The paper's reference protocol: squared-distance gate of 0.4 m²,
    /// precision and recall averaged per sequence, F1 from the averages.
    #[arg(long)]
    pub paper_protocol: bool,
    /// With a dataset as ground truth: only the scenes of this split
    /// (train, val or test).
    #[arg(long)]
    pub split: Option<String>,
    /// Also write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

impl Args {
    /// The evaluation settings; all flag validation happens here.
    pub fn to_config(&self) -> anyhow::Result<metrics::EvalConfig> {
        let mut cfg = if self.paper_protocol {
            metrics::EvalConfig::paper()
        } else {
            metrics::EvalConfig::default()
        };
        if let Some(t) = self.threshold {
            if self.paper_protocol {
                bail!("--threshold cannot be combined with --paper-protocol (its gate is a squared distance of 0.4 m²)");
            }
            if !(t.is_finite() && t >= 0.0) {
                bail!("--threshold {t}: expected a finite, non-negative distance in metres");
            }
            cfg.threshold = t;
        }
        cfg.class_aware = self.class_aware;
        Ok(cfg)
    }
}

/// Reads ground truth from a tracks CSV file or a dataset folder.
pub fn read_gt(path: &Path, split: Option<&str>) -> anyhow::Result<Vec<metrics::TrackRecord>> {
    if path.is_dir() {
        metrics::gt_from_dataset(path, split)
            .with_context(|| format!("reading ground truth from dataset {}", path.display()))
    } else {
        if split.is_some() {
            bail!(
                "--split needs a dataset folder as --gt, not the file {}",
                path.display()
            );
        }
        Ok(metrics::read_tracks(path)?)
    }
}

/// Evaluates, prints the tables and writes the JSON report.
pub fn run(a: &Args) -> anyhow::Result<ExitCode> {
    let cfg = a.to_config()?;
    let gt = read_gt(&a.gt, a.split.as_deref())?;
    let pred = metrics::read_tracks(&a.pred)?;
    let report = metrics::evaluate(&gt, &pred, &cfg)?;
    print!("{report}");
    if let Some(p) = &a.json {
        let mut s = report.to_json();
        s.push('\n');
        motfront::io::write_atomic(p, s.as_bytes())?;
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    struct TempDir(std::path::PathBuf);
    impl TempDir {
        fn new(name: &str) -> Self {
            let p = std::env::temp_dir().join(format!("mot-eval-{}-{name}", std::process::id()));
            let _ = std::fs::remove_dir_all(&p);
            std::fs::create_dir_all(&p).unwrap();
            Self(p)
        }
    }
    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn run(args: &[&str]) -> anyhow::Result<std::process::ExitCode> {
        crate::run(crate::Cli::try_parse_from(args)?)
    }

    #[test]
    fn eval_csv_and_dataset_and_json() -> anyhow::Result<()> {
        let t = TempDir::new("e2e");
        let d = t.0.join("data");
        motfront::fixture::write_tiny_dataset(&d, 2, 3)?;
        let gt = t.0.join("gt.csv");
        let (ds, gs) = (d.to_str().unwrap(), gt.to_str().unwrap());
        run(&["mot", "export-gt", ds, "--out", gs])?;
        let text = std::fs::read_to_string(&gt)?;
        assert!(
            text.starts_with("sequence,frame,id,class,x,y,z,qw,qx,qy,qz,sx,sy,sz\n"),
            "{text}"
        );
        // Ground truth against itself, from the CSV and from the dataset.
        let js = t.0.join("r.json");
        for g in [gs, ds] {
            run(&[
                "mot",
                "eval",
                "--gt",
                g,
                "--pred",
                gs,
                "--json",
                js.to_str().unwrap(),
            ])?;
            let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&js)?)?;
            assert_eq!(v["overall"]["mota"], 1.0);
            assert_eq!(v["overall"]["misses"], 0);
            assert!(v["per_class"].as_object().is_some_and(|m| !m.is_empty()));
            assert!(v["per_sequence"].as_object().is_some_and(|m| m.len() == 2));
        }
        // The test split only: the other scene's rows are false positives.
        run(&[
            "mot",
            "eval",
            "--gt",
            ds,
            "--split",
            "test",
            "--pred",
            gs,
            "--json",
            js.to_str().unwrap(),
        ])?;
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&js)?)?;
        assert!(v["overall"]["false_positives"].as_u64().unwrap() > 0);
        Ok(())
    }

    #[test]
    fn flags_and_bad_input_are_rejected_with_precise_messages() -> anyhow::Result<()> {
        let t = TempDir::new("bad");
        let good = t.0.join("good.csv");
        std::fs::write(&good, "sequence,frame,id,class,x,y,z\ns,0,1,chair,0,0,0\n")?;
        let bad = t.0.join("bad.csv");
        std::fs::write(
            &bad,
            "sequence,frame,id,class,x,y,z\ns,0,1,chair,0,0,0\ns,0,2,chair,0,x,0\n",
        )?;
        let (g, b) = (good.to_str().unwrap(), bad.to_str().unwrap());
        let e = run(&["mot", "eval", "--gt", g, "--pred", b])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bad.csv:3: column 6 (y): `x` is not a number"),
            "{e}"
        );
        let e = run(&[
            "mot",
            "eval",
            "--gt",
            g,
            "--pred",
            g,
            "--paper-protocol",
            "--threshold",
            "1",
        ])
        .unwrap_err();
        assert!(e.to_string().contains("--paper-protocol"), "{e}");
        let e = run(&["mot", "eval", "--gt", g, "--pred", g, "--threshold", "nan"]).unwrap_err();
        assert!(e.to_string().contains("--threshold"), "{e}");
        assert!(run(&["mot", "eval", "--gt", g, "--pred", g, "--split", "test"]).is_err());
        Ok(())
    }
}
