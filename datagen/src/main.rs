//! The `motfront-gen` command line.

fn main() {}
