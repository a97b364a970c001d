//! Sampling throughput: complete 25-frame scenes per second (room,
//! placement with the rapier3d settle, Algorithm 1 object and camera motion
//! with every parry3d collision check and interest score), without
//! rendering.
//!
//! `cargo bench -p motfront-gen --bench sampling -- --warm-up-time 1 --measurement-time 3`

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use motfront_gen::assets::AssetLibrary;
use motfront_gen::config::GenConfig;
use motfront_gen::sample::sample_scene_detailed;
use rayon::prelude::*;

const BATCH: u64 = 16;

fn bench(c: &mut Criterion) {
    let cfg = GenConfig::default();
    let lib = AssetLibrary::procedural();
    let mut g = c.benchmark_group("sampling");
    g.sample_size(10);
    g.throughput(Throughput::Elements(BATCH));
    let mut next = 0u64;
    g.bench_function("scenes_single_thread", |b| {
        b.iter(|| {
            for _ in 0..BATCH {
                sample_scene_detailed(&cfg, &lib, 1, next).expect("scene");
                next += 1;
            }
        })
    });
    let mut next = 0u64;
    g.bench_function("scenes_all_threads", |b| {
        b.iter(|| {
            let base = next;
            next += BATCH;
            (base..base + BATCH).into_par_iter().for_each(|i| {
                sample_scene_detailed(&cfg, &lib, 1, i).expect("scene");
            });
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
