//! The MotionGlot model: GPT-2 over an extended vocabulary and the motion VQ-VAEs.

pub mod gpt2;
pub mod template;
pub mod tokenizer;
pub mod vocabulary;
