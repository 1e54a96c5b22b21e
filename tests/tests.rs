//! Integration tests of the `swarmloc` binary.

mod util;

mod bad_input;
mod launch;
mod run;
mod score;
