//! The MotionGlot model: GPT-2 over an extended vocabulary and the motion VQ-VAEs, bundled with
//! their tokenizer and configuration.

pub mod bundle;
pub mod gpt2;
pub mod import;
pub mod presets;
pub mod synonyms;
pub mod template;
pub mod tokenizer;
pub mod vocabulary;
pub mod vqvae;
