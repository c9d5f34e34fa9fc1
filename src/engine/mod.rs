//! Generation: sampling, the batched decode step and request handling shared by the CLI and
//! the server.

pub mod generate;
pub mod sampling;
pub mod stepper;
