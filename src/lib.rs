//! MotionGlot inference: the model (GPT-2 + per-embodiment VQ-VAEs), motion conversions and the
//! serving engine.

pub mod engine;
pub mod model;

#[cfg(test)]
pub(crate) mod test_support;
