//! End-to-end tests of the mot toolchain, on tiny generated datasets.

mod eval_detector;
mod import;
mod inspect;
mod overlay;
mod track;
mod train_centre;
