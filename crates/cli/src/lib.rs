//! The work of the `dualbracket` command as a library, for the command line and the Python
//! package alike: the `depth` command ([`depth::run_depth`], [`depth::save_depth`]), the
//! contracted output files ([`outputs`]), and the metrics against a simulated stack's ground
//! truth ([`eval::evaluate`]).
//!
//! The algorithms are in `dualbracket-core` (no file I/O), the stacks and image files in
//! `dualbracket-io`, the simulator in `dualbracket-sim`.

pub mod damaged;
pub mod depth;
pub mod eval;
pub mod outputs;
pub mod visuals;
