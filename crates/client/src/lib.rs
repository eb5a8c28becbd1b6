//! The client side of a running set, for the command line, the benchmarks and the tests:
//! finding a run and asking its supervisor ([`run`]), and making and starting a set
//! ([`set`]), and watching its live view ([`view`]).

pub mod run;
pub mod set;
pub mod view;
