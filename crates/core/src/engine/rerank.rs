//! Best of N: a text-to-motion request may draw several candidates per sample and keep the one
//! whose motion the model, reading it back with the captioning task of its embodiment, finds
//! most likely to be described by the request's own text: log P(text | motion codes), as
//! noisy-channel rerankers score translations. Sampling a motion only asks the text-to-motion
//! direction; the caption direction checks the whole motion against the whole text, which is
//! where a sample that turned the wrong way or left out a step loses.

use super::generate::GenerateError;
use super::sampling::argmax;
use super::stepper::{Sequence, Stepper};
use crate::model::bundle::ModelBundle;
use crate::model::template::{Task, TaskInput, TemplateError};

/// How a request's candidates are ranked: the task that wrote them, the captioning task that
/// reads their motions back and the text (as the model read it, synonyms applied) they are
/// scored against.
#[derive(Debug, Clone)]
pub struct Rerank {
    task: Task,
    caption: Task,
    text: Vec<u32>,
}

impl Rerank {
    /// For the candidates of a text-to-robot or text-to-human request.
    pub(crate) fn new(bundle: &ModelBundle, task: Task, text: &str) -> Result<Self, GenerateError> {
        let caption = match task {
            Task::Robot => Task::CaptionRobot,
            Task::Human => Task::CaptionHuman,
            other => {
                return Err(GenerateError::Invalid(format!(
                    "best_of cannot rank the answers of {other}"
                )))
            }
        };
        let text = bundle.text.encode(text).map_err(TemplateError::from)?;
        Ok(Self {
            task,
            caption,
            text,
        })
    }

    /// Of every `best_of` consecutive candidates (one sample's), the index of the one that
    /// scores highest, the first of equals; ascending. A candidate without motion codes
    /// scores lowest.
    pub fn choose(
        &self,
        bundle: &ModelBundle,
        stepper: &mut Stepper<'_>,
        candidates: &[Sequence],
        best_of: usize,
    ) -> Result<Vec<usize>, GenerateError> {
        let scores = self.scores(bundle, stepper, candidates)?;
        Ok(scores
            .chunks(best_of)
            .enumerate()
            .map(|(group, chunk)| group * best_of + argmax(chunk))
            .collect())
    }

    /// log P(text | candidate's codes) of every candidate, in one forward call.
    fn scores(
        &self,
        bundle: &ModelBundle,
        stepper: &mut Stepper<'_>,
        candidates: &[Sequence],
    ) -> Result<Vec<f32>, GenerateError> {
        let template = &bundle.template;
        let range = template.content_range(self.task);
        let prompts: Vec<Option<Vec<u32>>> = candidates
            .iter()
            .map(|s| {
                let codes: Vec<u32> = s.answer().iter().filter_map(|&id| range.code(id)).collect();
                // A caption prompt needs codes: a candidate without is ranked last.
                if codes.is_empty() {
                    return Ok(None);
                }
                let input = match self.caption {
                    Task::CaptionHuman => TaskInput::HumanCodes(codes),
                    _ => TaskInput::RobotCodes(codes),
                };
                Ok(Some(template.prompt(
                    &bundle.text,
                    self.caption,
                    &input,
                    None,
                )?))
            })
            .collect::<Result<_, TemplateError>>()?;
        let pairs: Vec<(Vec<u32>, Vec<u32>)> = prompts
            .iter()
            .flatten()
            .map(|p| (p.clone(), self.text.clone()))
            .collect();
        let mut scored = stepper
            .answer_log_likelihoods(self.caption, &pairs)?
            .into_iter();
        Ok(prompts
            .iter()
            .map(|p| match p {
                Some(_) => scored.next().unwrap_or(f32::NEG_INFINITY),
                None => f32::NEG_INFINITY,
            })
            .collect())
    }
}

/// The items at the `kept` indices (ascending), in order.
pub fn keep<T>(items: Vec<T>, kept: &[usize]) -> Vec<T> {
    items
        .into_iter()
        .enumerate()
        .filter(|(i, _)| kept.binary_search(i).is_ok())
        .map(|(_, item)| item)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::generate::generate;
    use crate::engine::request::{GenerationParams, TaskRequest};

    #[test]
    fn each_sample_is_its_best_scoring_candidate() {
        let (_dir, bundle) = crate::test_support::random_tiny_bundle(5);
        let text = "turn left and walk forward";
        let params = |samples, best_of| GenerationParams {
            samples,
            best_of,
            max_new_tokens: Some(16),
            ..GenerationParams::seeded(3)
        };
        let plain = generate(&bundle, TaskRequest::robot(text, None, params(6, 1)), false).unwrap();
        let ranked =
            generate(&bundle, TaskRequest::robot(text, None, params(2, 3)), false).unwrap();
        let mut stepper = Stepper::new(&bundle.gpt, &bundle.template);
        let text_ids = bundle.text.encode(text).unwrap();
        let pairs: Vec<(Vec<u32>, Vec<u32>)> = plain
            .samples
            .iter()
            .map(|s| {
                let prompt = bundle
                    .template
                    .prompt(
                        &bundle.text,
                        Task::CaptionRobot,
                        &TaskInput::RobotCodes(s.tokens.clone()),
                        None,
                    )
                    .unwrap();
                (prompt, text_ids.clone())
            })
            .collect();
        let scores = stepper
            .answer_log_likelihoods(Task::CaptionRobot, &pairs)
            .unwrap();
        for (i, sample) in ranked.samples.iter().enumerate() {
            let group = &scores[3 * i..3 * i + 3];
            let best = (0..3).fold(0, |top, j| if group[j] > group[top] { j } else { top });
            assert_eq!(
                sample.tokens,
                plain.samples[3 * i + best].tokens,
                "sample {i}"
            );
        }
        assert_eq!(ranked.stats.generated_tokens, plain.stats.generated_tokens);
    }
}
