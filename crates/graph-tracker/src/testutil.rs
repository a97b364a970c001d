//! Test helpers shared by the unit tests.
pub use crate::synth::crossing_sequence;
