//! MotionGlot inference: the model (GPT-2 + per-embodiment VQ-VAEs), motion conversions and the
//! generation engine.

pub mod api;
pub mod cli;
pub mod data;
pub mod engine;
pub mod eval;
pub mod model;
pub mod motion;
pub mod train;

#[cfg(test)]
pub(crate) mod test_support;
