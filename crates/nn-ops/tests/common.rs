//! Shared helpers: seeded tensors and finite-difference gradient checks.

use anyhow::Result;
use candle_core::{Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A seeded f64 tensor with entries uniform in [-1, 1).
pub fn rand_t(shape: &[usize], seed: u64, dev: &Device) -> Result<Tensor> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n: usize = shape.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    Ok(Tensor::from_vec(v, shape, dev)?)
}

/// Max |a − b| over all elements.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f64> {
    assert_eq!(a.dims(), b.dims(), "shape mismatch");
    Ok(
        (a.to_dtype(candle_core::DType::F64)? - b.to_dtype(candle_core::DType::F64)?)?
            .abs()?
            .flatten_all()?
            .max(0)?
            .to_scalar::<f64>()?,
    )
}

/// Central finite-difference check of `f` (a scalar-valued function of the
/// `inputs`) against autodiff, for every input and every element (or the
/// first `max_elems` of a random-looking stride through them).
pub fn grad_check(
    inputs: &[Tensor],
    f: &dyn Fn(&[Tensor]) -> candle_core::Result<Tensor>,
    max_elems: usize,
) -> Result<()> {
    const EPS: f64 = 1e-6;
    let vars: Vec<Var> = inputs
        .iter()
        .map(Var::from_tensor)
        .collect::<candle_core::Result<_>>()?;
    let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let loss = f(&ts)?;
    let grads = loss.backward()?;
    for (ii, x) in inputs.iter().enumerate() {
        let g = grads
            .get(&ts[ii])
            .ok_or_else(|| anyhow::anyhow!("no gradient for input {ii}"))?
            .flatten_all()?
            .to_vec1::<f64>()?;
        let base = x.flatten_all()?.to_vec1::<f64>()?;
        let n = base.len();
        let step = if n <= max_elems { 1 } else { n / max_elems };
        let mut i = 0;
        while i < n {
            let eval = |delta: f64| -> Result<f64> {
                let mut v = base.clone();
                v[i] += delta;
                let xi = Tensor::from_vec(v, x.shape(), x.device())?;
                let mut args = inputs.to_vec();
                args[ii] = xi;
                Ok(f(&args)?.to_scalar::<f64>()?)
            };
            let fd = (eval(EPS)? - eval(-EPS)?) / (2.0 * EPS);
            assert!(
                (fd - g[i]).abs() <= 1e-6 + 1e-4 * fd.abs(),
                "input {ii} d/dx{i}: fd {fd}, autodiff {}",
                g[i]
            );
            i += step;
        }
    }
    Ok(())
}

/// `sum(y · r)` for a fixed seeded `r` of `y`'s shape: a scalar whose
/// gradient is `r`, so every output element gets a distinct weight.
pub fn project(y: &Tensor, seed: u64) -> candle_core::Result<Tensor> {
    let r = rand_t(y.dims(), seed, y.device()).map_err(candle_core::Error::wrap)?;
    (y * r)?.sum_all()
}
