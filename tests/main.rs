//! End-to-end tests of the mot toolchain, on tiny generated datasets.

mod inspect;
mod track;
