//! Shared setup of the trainers' unit tests.

use tempfile::TempDir;

/// Temporary folders for a trainer's test: a tiny dataset (`scenes`
/// scenes of 2 frames), a freshly initialised `tiny` detector, and an
/// empty output folder.
pub(crate) struct TinySetup {
    /// The dataset root.
    pub data: TempDir,
    /// The detector's model folder.
    pub init: TempDir,
    /// The output folder.
    pub out: TempDir,
}

impl TinySetup {
    pub(crate) fn new(scenes: usize) -> anyhow::Result<Self> {
        let data = tempfile::tempdir()?;
        motfront::fixture::write_tiny_dataset(data.path(), scenes, 2)?;
        let init = tempfile::tempdir()?;
        detector::Detector::new(detector::Config::tiny(), 0, &candle_core::Device::Cpu)?
            .save(init.path())?;
        Ok(Self {
            data,
            init,
            out: tempfile::tempdir()?,
        })
    }
}

/// A folder's path as a command-line argument.
pub(crate) fn arg(dir: &TempDir) -> String {
    dir.path().to_str().unwrap_or_default().to_string()
}
