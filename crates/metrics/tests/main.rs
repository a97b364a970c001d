//! Integration tests of the `metrics` crate.

#![allow(clippy::unwrap_used)]

mod dataset;
mod golden;
mod props;
