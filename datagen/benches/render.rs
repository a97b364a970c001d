//! End-to-end generation throughput at 320×240 with every output written,
//! and where the time goes. A bench binary that prints its figures:
//!
//! ```text
//! cargo bench -p motfront-gen --bench render
//! MOTFRONT_BENCH_SCENES=20 cargo bench -p motfront-gen --bench render
//! ```
//!
//! Stages are summed over worker threads (thread-seconds); the wall-clock
//! figure is the one that counts.

use std::time::Instant;

use motfront_gen::assets::AssetLibrary;
use motfront_gen::config::GenConfig;
use motfront_gen::dataset::{generate, GenerateOptions};
use motfront_gen::render::{RenderConfig, Renderer};
use motfront_gen::sample::sample_scene;

fn env(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// CPU seconds (user + system) of this process so far, from
/// `/proc/self/stat` (Linux; 0 elsewhere). Unlike wall-clock time it does
/// not grow when other processes share the cores.
fn cpu_seconds() -> f64 {
    let Ok(s) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // Fields after the parenthesised command name; utime and stime are the
    // 14th and 15th fields overall, in clock ticks (100 Hz on Linux).
    let rest = s.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

fn main() -> anyhow::Result<()> {
    // `cargo bench` passes `--bench`; ignore arguments.
    let scenes = env("MOTFRONT_BENCH_SCENES", 8);
    let threads = env("MOTFRONT_BENCH_THREADS", 0);
    let cfg = GenConfig::default();
    let assets = AssetLibrary::procedural();
    let k = cfg.intrinsics;
    println!(
        "motfront-gen render bench: {scenes} scenes x {} frames at {}x{}, {} threads",
        cfg.num_frames,
        k.width,
        k.height,
        if threads == 0 {
            "2 per core".to_string()
        } else {
            threads.to_string()
        }
    );

    // 1. End to end: sample, render, encode, write (into a temp folder).
    let tmp = tempfile::tempdir()?;
    let opts = GenerateOptions {
        quiet: true,
        threads: Some(threads),
        ..GenerateOptions::new(tmp.path().join("ds"), scenes, 1)
    };
    let cpu0 = cpu_seconds();
    let s = generate(&cfg, &assets, &opts)?;
    let cpu = cpu_seconds() - cpu0;
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    let t = s.timings;
    let total = (t.sample + t.raster + t.voxelize + t.encode + t.write).as_secs_f64();
    let pct = |d: std::time::Duration| 100.0 * d.as_secs_f64() / total.max(1e-9);
    println!(
        "end to end: {} frames in {:.2} s = {:.1} frames/s ({:.2} scenes/s)",
        s.frames,
        s.elapsed.as_secs_f64(),
        s.frames_per_second(),
        s.generated as f64 / s.elapsed.as_secs_f64()
    );
    println!(
        "CPU time: {:.2} ms/frame (user + system), i.e. {:.1} frames/s on {cores} otherwise idle cores",
        1e3 * cpu / s.frames as f64,
        cores as f64 * s.frames as f64 / cpu.max(1e-9)
    );
    println!(
        "thread time per frame: sample {:.2} ms ({:.0}%), raster {:.2} ms ({:.0}%), voxelize {:.2} ms ({:.0}%), encode {:.2} ms ({:.0}%), write {:.2} ms ({:.0}%)",
        1e3 * t.sample.as_secs_f64() / s.frames as f64,
        pct(t.sample),
        1e3 * t.raster.as_secs_f64() / s.frames as f64,
        pct(t.raster),
        1e3 * t.voxelize.as_secs_f64() / s.frames as f64,
        pct(t.voxelize),
        1e3 * t.encode.as_secs_f64() / s.frames as f64,
        pct(t.encode),
        1e3 * t.write.as_secs_f64() / s.frames as f64,
        pct(t.write)
    );

    // 2. Render only, one thread, default config and with 2x2 supersampling.
    let spec = sample_scene(&cfg, &assets, 1, 0)?;
    let tris: usize = spec
        .assets
        .iter()
        .map(|a| a.mesh.indices.len())
        .sum::<usize>()
        + spec.room.mesh.indices.len();
    for (name, rc) in [
        ("default", RenderConfig::default()),
        (
            "supersample 2",
            RenderConfig {
                supersample: 2,
                ..Default::default()
            },
        ),
        (
            "no shadows",
            RenderConfig {
                shadows: false,
                ..Default::default()
            },
        ),
    ] {
        let r = Renderer::new(&spec, &rc)?;
        let mut scratch = r.scratch();
        let (t0, c0) = (Instant::now(), cpu_seconds());
        let mut n = 0;
        for f in 0..spec.sequence.frames.len() {
            std::hint::black_box(r.render_frame(f, &mut scratch)?);
            n += 1;
        }
        let (dt, dc) = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
        println!(
            "render only ({name}, 1 thread, {tris} triangles): {:.2} ms/frame wall, {:.2} ms/frame CPU",
            1e3 * dt / n as f64,
            1e3 * dc / n as f64
        );
    }

    // 3. Encoding only, one thread, per image type.
    let r = Renderer::new(&spec, &RenderConfig::default())?;
    let fr = r.render_frame(0, &mut r.scratch())?;
    let im = &fr.images;
    let p = std::path::Path::new("bench");
    let reps = 20;
    let time = |f: &dyn Fn() -> motfront::Result<Vec<u8>>| -> anyhow::Result<(f64, usize)> {
        let t0 = Instant::now();
        let mut len = 0;
        for _ in 0..reps {
            len = f()?.len();
        }
        Ok((1e3 * t0.elapsed().as_secs_f64() / reps as f64, len))
    };
    let (w, h) = (im.width, im.height);
    for (name, (ms, len)) in [
        (
            "rgb png",
            time(&|| motfront::io::encode_rgb8(p, w, h, &im.rgb))?,
        ),
        (
            "depth exr",
            time(&|| motfront::io::encode_depth_exr(p, w, h, &im.depth))?,
        ),
        (
            "instance png",
            time(&|| motfront::io::encode_gray16(p, w, h, &im.instance))?,
        ),
        (
            "nocs png",
            time(&|| motfront::io::encode_rgb16(p, w, h, &im.nocs))?,
        ),
    ] {
        println!("encode {name}: {ms:.2} ms, {len} bytes");
    }
    Ok(())
}
