//! Tracking alone (graph building, voxel encoding, message passing,
//! assembly) on 25-frame sequences with 5 objects, oracle detections with
//! the default corruption. Reports time per sequence; frames/s = 25 / time.
//!
//! Uses the shipped default model when present (`models/default/tracker`),
//! else a freshly initialised network of the default size (same cost).

#![allow(missing_docs)] // criterion_group! generates undocumented items.

use std::hint::black_box;
use std::path::Path;

use candle_core::{DType, Device};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use graph_tracker::oracle::{fixture_voxels, oracle_detections, OracleConfig};
use graph_tracker::synth::random_sequence;
use graph_tracker::{GraphTracker, ModelFile, Tracker, TrackerKind};

fn graph_tracker() -> GraphTracker {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/default/tracker");
    match GraphTracker::load(&dir, &Device::Cpu) {
        Ok(g) => g,
        Err(_) => match GraphTracker::init(ModelFile::default(), 0, DType::F32, &Device::Cpu) {
            Ok((g, _)) => g,
            Err(e) => panic!("building the tracker: {e}"),
        },
    }
}

fn tracking(c: &mut Criterion) {
    let seqs: Vec<_> = (0..4)
        .map(|k| random_sequence(5, 25, 0.05, 77 + k))
        .collect();
    let inputs: Vec<_> = seqs
        .iter()
        .map(|s| {
            (
                s.name.clone(),
                oracle_detections(s, &fixture_voxels(s), &OracleConfig::default(), 1),
            )
        })
        .collect();
    let mut g = c.benchmark_group("track_25_frames_5_objects");
    g.throughput(Throughput::Elements(25));
    g.sample_size(10);
    let mut trackers: Vec<(String, Tracker)> =
        vec![("graph".into(), Tracker::Graph(Box::new(graph_tracker())))];
    let ng = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models/default/tracker/ablations/no-geometry");
    if let Ok(t) = GraphTracker::load(&ng, &Device::Cpu) {
        trackers.push(("graph-no-geometry".into(), Tracker::Graph(Box::new(t))));
    }
    for k in [TrackerKind::L2, TrackerKind::F2f, TrackerKind::Kalman] {
        if let Ok(t) = Tracker::baseline(k) {
            trackers.push((k.name().into(), t));
        }
    }
    for (name, t) in &trackers {
        g.bench_with_input(BenchmarkId::from_parameter(name), &inputs, |b, inp| {
            let mut k = 0;
            b.iter(|| {
                let (n, f) = &inp[k % inp.len()];
                k += 1;
                black_box(t.track(n, f).map(|v| v.len()).unwrap_or(0))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, tracking);
criterion_main!(benches);
