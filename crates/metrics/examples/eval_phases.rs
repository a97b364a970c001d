//! Times the phases of an evaluation: `cargo run --release -p metrics
//! --example eval_phases -- GT.csv PRED.csv [REPEAT]`.

use std::path::Path;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(gt), Some(pred)) = (args.get(1), args.get(2)) else {
        return Err("usage: eval_phases GT.csv PRED.csv [REPEAT]".into());
    };
    let repeat: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let cfg = metrics::EvalConfig::default();
    for _ in 0..repeat {
        let t0 = Instant::now();
        let g = metrics::read_tracks(Path::new(gt))?;
        let t1 = Instant::now();
        let p = metrics::read_tracks(Path::new(pred))?;
        let t2 = Instant::now();
        let r = metrics::evaluate(&g, &p, &cfg)?;
        let t3 = Instant::now();
        let js = r.to_json();
        let t4 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        println!(
            "read gt {:.1} ms, read pred {:.1} ms, evaluate {:.1} ms, json {:.1} ms ({} bytes), total {:.1} ms",
            ms(t0, t1),
            ms(t1, t2),
            ms(t2, t3),
            ms(t3, t4),
            js.len(),
            ms(t0, t4)
        );
    }
    Ok(())
}
