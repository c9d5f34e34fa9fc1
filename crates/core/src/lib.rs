//! MotionGlot without a network: the model (GPT-2 + per-embodiment VQ-VAEs), motion conversions
//! and the generation engine (continuous batching on a model thread).

pub mod engine;
pub mod model;
pub mod motion;

#[cfg(test)]
pub(crate) mod test_support;
