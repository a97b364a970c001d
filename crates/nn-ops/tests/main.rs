//! Public behaviour of nn-ops: every op against a naive f64 loop and a
//! central finite-difference gradient check.

mod boxes;
mod common;
mod conv;
mod eval;
mod norm;
mod roi;
