//! One request run to completion in one batch on the caller's thread (tests and tools that
//! need no serving engine), and the errors of generation.

use super::batcher::{Report, RequestStats};
use super::goal_plan;
use super::output::{decode_finished, FinishOptions, TaskOutput};
use super::request::TaskRequest;
use super::rerank::keep;
use super::stepper::{Sequence, Stepper};
use crate::model::bundle::ModelBundle;
use crate::model::gpt2::GptError;
use crate::model::template::TemplateError;
use crate::model::vqvae::VqVaeError;
use crate::motion::human::HumanMotionError;
use crate::motion::robot::RobotMotionError;

use super::sampling::SamplingError;

#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Template(#[from] TemplateError),
    #[error(transparent)]
    Sampling(#[from] SamplingError),
    #[error("model: {0}")]
    Model(#[from] GptError),
    #[error("motion tokenizer: {0}")]
    VqVae(#[from] VqVaeError),
    #[error("human motion: {0}")]
    Human(#[from] HumanMotionError),
    #[error("robot motion: {0}")]
    Robot(#[from] RobotMotionError),
    #[error("the model's answer is malformed: {0}")]
    Output(#[from] crate::model::template::OutputError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Runs a request to completion, all its samples in one batch.
pub fn generate<T: TaskOutput>(
    bundle: &ModelBundle,
    request: TaskRequest<T>,
    include_features: bool,
) -> Result<Report<T>, GenerateError> {
    let started = std::time::Instant::now();
    let checked = request.check(bundle)?;
    let (mut sequences, input_codes) = checked.sequences(bundle)?;
    let mut stepper = Stepper::new(&bundle.gpt, &bundle.template);
    while sequences.iter().any(|s| !s.is_finished()) {
        let mut batch: Vec<&mut Sequence> = sequences.iter_mut().collect();
        stepper.step(&mut batch)?;
        batch.retain(|s| goal_plan::is_due(s));
        goal_plan::look(bundle, &mut batch)?;
    }
    let prompt_tokens = sequences.iter().map(Sequence::prompt_len).sum();
    let generated_tokens = sequences.iter().map(|s| s.generated.len()).sum();
    if let Some(rerank) = &checked.rerank {
        let kept = rerank.choose(bundle, &mut stepper, &sequences, checked.params.best_of)?;
        sequences = keep(sequences, &kept);
    }
    let options = FinishOptions {
        include_features,
        goal_cell: checked.goal_cell,
    };
    let finished: Vec<&Sequence> = sequences.iter().collect();
    let samples = decode_finished(bundle, &finished, &[])
        .into_iter()
        .map(|d| T::build(bundle, d?, &options))
        .collect::<Result<Vec<T>, GenerateError>>()?;
    let elapsed = started.elapsed().as_secs_f64() * 1e3;
    Ok(Report {
        samples,
        stats: RequestStats {
            prompt_tokens,
            prompt_truncated: checked.prompt_truncated,
            replaced_words: checked.replaced_words.clone(),
            best_of: checked.params.best_of,
            clauses: checked.clauses.clone(),
            generated_tokens,
            queue_ms: 0.0,
            inference_ms: elapsed,
            total_ms: elapsed,
        },
        input_codes,
    })
}
