//! `--device`: where the detector's training and evaluation run.
//!
//! `cpu` (the default) always works. `cuda` or `cuda:N` needs a binary built
//! with the `cuda` cargo feature (`cargo build --release -p mot --features
//! cuda`, which needs the CUDA toolkit); without it the flag is an error that
//! says so, before any work starts.

use anyhow::Context;
use candle_core::Device;
use clap::Args;

/// The `--device` flag.
#[derive(Args, Debug, Clone)]
pub struct DeviceArgs {
    /// Device for the network: `cpu`, or `cuda` / `cuda:N` (GPU N; needs a
    /// binary built with `--features cuda`).
    #[arg(long, default_value = "cpu")]
    pub device: String,
}

impl DeviceArgs {
    /// The candle device the flag names.
    pub fn open(&self) -> anyhow::Result<Device> {
        open_device(&self.device)
    }
}

/// `cpu`, `cuda` (GPU 0) or `cuda:N` as a candle device.
pub fn open_device(spec: &str) -> anyhow::Result<Device> {
    let ordinal = match spec.trim() {
        "cpu" => return Ok(Device::Cpu),
        "cuda" => 0,
        s => match s.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(n)) => n,
            _ => anyhow::bail!("--device {spec:?}: expected cpu, cuda or cuda:N"),
        },
    };
    if !cfg!(feature = "cuda") {
        anyhow::bail!(
            "--device {spec}: this mot was built without CUDA support; rebuild it with \
             `cargo build --release -p mot --features cuda` (needs the CUDA toolkit), or use \
             --device cpu"
        );
    }
    Device::new_cuda(ordinal).with_context(|| format!("--device {spec}: opening GPU {ordinal}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_device_and_explains_a_missing_cuda_build() {
        assert!(open_device("cpu").is_ok_and(|d| d.is_cpu()));
        for bad in ["gpu", "cuda:", "cuda:x", ""] {
            let e = open_device(bad).expect_err(bad).to_string();
            assert!(e.contains("expected cpu, cuda or cuda:N"), "{e}");
        }
        if !cfg!(feature = "cuda") {
            for spec in ["cuda", "cuda:1"] {
                let e = open_device(spec).expect_err(spec).to_string();
                assert!(e.contains("--features cuda") && e.contains(spec), "{e}");
            }
        }
    }
}
