//! Times `detector::data::check_frames`, the read of every frame a
//! training run will use before its first step (docs/detector.md).
//!
//! `cargo run --release -p detector --example check_frames -- DATA_ROOT [SPLIT] [STRIDE]`

use std::path::PathBuf;

use detector::data::{check_frames, split_dirs, FrameReads};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let Some(root) = args.get(1) else {
        anyhow::bail!("usage: check_frames DATA_ROOT [SPLIT] [STRIDE]");
    };
    let split = args.get(2).map_or("train", String::as_str);
    let stride: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let dirs = split_dirs(&PathBuf::from(root), split)?;
    for (name, reads) in [
        ("annotated", FrameReads::Annotated),
        ("rgbd", FrameReads::Rgbd),
    ] {
        let t = std::time::Instant::now();
        let n = check_frames(&dirs, stride, None, reads)?;
        let s = t.elapsed().as_secs_f64();
        println!(
            "{name}: {} scenes, {n} frames in {s:.2} s ({:.2} ms a frame)",
            dirs.len(),
            1e3 * s / n.max(1) as f64
        );
    }
    Ok(())
}
