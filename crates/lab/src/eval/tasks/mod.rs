//! The task evaluators that [`evaluate`](super::evaluate) runs, one module per task family,
//! and the rate helpers they share.

mod caption;
mod goal;
mod human;
mod human_vq;
mod robot;

pub(super) use caption::{caption_task, human_caption_items, robot_caption_items};
pub(super) use goal::goal_reaching;
pub(super) use human::{human_task, question_prompts, text_to_human_prompts, train_classifier};
pub(super) use human_vq::human_vq;
pub(super) use robot::text_to_robot;

use candle_core::Tensor;
use motionglot_core::model::bundle::MotionTokenizer;
use motionglot_core::motion::robot::{velocities_from_flat, BodyVelocity};

use super::Context;

/// Real robot velocities after a round trip through the bundle's robot VQ-VAE (encode,
/// decode): what the tokenizer alone does to a motion, `None` where it cannot take it.
fn through_robot_tokenizer(
    robot: &MotionTokenizer,
    velocities: &[BodyVelocity],
) -> Option<Vec<BodyVelocity>> {
    let flat: Vec<f32> = velocities.iter().flat_map(|v| v.to_array()).collect();
    let features = Tensor::from_vec(flat, (velocities.len(), 3), robot.vqvae.device()).ok()?;
    let codes = robot.encode(&features).ok()?;
    let decoded = robot.decode(&codes).ok()?.flatten_all().ok()?;
    velocities_from_flat(&decoded.to_vec1::<f32>().ok()?).ok()
}

/// Whether a text built from `templates` uses one of the split's test-only phrasings.
fn uses_held_out_phrasing(templates: &[String], held_out: &[&str]) -> bool {
    templates.iter().any(|t| held_out.contains(&t.as_str()))
}

/// `hits` out of `total` in percent; `None` when there is nothing to count.
fn percent(hits: usize, total: usize) -> Option<f64> {
    (total > 0).then(|| 100.0 * hits as f64 / total as f64)
}

/// A score in [0, 1] as a percentage.
fn scaled(value: Option<f64>) -> Option<f64> {
    value.map(|v| 100.0 * v)
}

/// How many prompts get MMod samples: none when fewer than two samples are asked for.
fn mmod_prompt_count(cx: &Context, prompts: usize) -> usize {
    if cx.options.mmod_samples < 2 {
        0
    } else {
        cx.options.mmod_prompts.min(prompts)
    }
}
