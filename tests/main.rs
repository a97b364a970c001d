//! End-to-end tests of the mot toolchain, on tiny generated datasets.

mod eval_detector;
mod import;
mod inspect;
mod track;
mod train_centre;
