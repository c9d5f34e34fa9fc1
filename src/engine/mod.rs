//! Generation: sampling and the batched decode step that the CLI and the server share.

pub mod sampling;
pub mod stepper;
