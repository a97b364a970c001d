//! Times the graph tracker's voxel encoder layers (conv3d, kernel 4,
//! stride 2, padding 1: 1→4 at 32³, 4→8 at 16³, 8→16 at 8³) on a batch of
//! grids, with `conv3d` (im2col + gemm) and `conv3d_direct`. Prints µs per
//! grid for each layer (median of 9 runs).
//!
//! `cargo run --release -p nn-ops --example encoder_layers -- [BATCH]`

use candle_core::{DType, Device, Tensor};

fn main() -> candle_core::Result<()> {
    let batch: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(8);
    let dev = Device::Cpu;
    let mut x = Tensor::rand(0f32, 1f32, (batch, 1, 32, 32, 32), &dev)?
        .ge(0.7)?
        .to_dtype(DType::F32)?;
    for (cin, cout) in [(1usize, 4usize), (4, 8), (8, 16)] {
        let w = Tensor::rand(-0.1f32, 0.1f32, (cout, cin, 4, 4, 4), &dev)?;
        let mut times = Vec::new();
        let mut y = None;
        for _ in 0..9 {
            let t = std::time::Instant::now();
            y = Some(nn_ops::conv3d(&x, &w, None, 1, 2, 1)?);
            times.push(t.elapsed().as_secs_f64() * 1e6 / batch as f64);
        }
        times.sort_by(f64::total_cmp);
        let mut direct = Vec::new();
        for _ in 0..9 {
            let t = std::time::Instant::now();
            nn_ops::conv3d_direct(&x, &w, None, 1, 2)?;
            direct.push(t.elapsed().as_secs_f64() * 1e6 / batch as f64);
        }
        direct.sort_by(f64::total_cmp);
        println!(
            "conv3d {cin}->{cout} on {:?}: im2col {:.1} µs per grid, direct {:.1} µs per grid",
            x.dims(),
            times[4],
            direct[4]
        );
        if let Some(y) = y {
            x = y;
        }
    }
    Ok(())
}
