//! Generation: sampling, the batched decode step, request handling shared by the CLI and the
//! server, and the serving engine (queue + continuous batching on a model thread).

pub mod batcher;
pub mod generate;
pub mod sampling;
pub mod stepper;
pub mod stream;
