//! Generation: requests and their checks, sampling, the batched decode step, best-of-N ranking,
//! typed per-task results, streaming decode, and the serving engine (bounded admission + a model thread that
//! runs continuous batching).

pub mod batcher;
pub mod clause_plan;
pub mod fault;
pub mod generate;
pub mod goal_plan;
pub mod output;
pub mod request;
pub mod rerank;
pub mod sampling;
pub mod stepper;
pub mod stream;
mod worker;
