//! MotionGlot's lab: synthetic datasets, training of the VQ-VAEs and the GPT, evaluation with the
//! paper's metrics.

pub mod data;
pub mod eval;
pub mod train;
