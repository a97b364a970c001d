//! Public behaviour of the `pose` crate.

mod common;
mod degenerate;
mod diff;
mod fixture;
mod recovery;
mod robust;
mod upright;
