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
        let ranking = Ranking {
            rerank: self,
            candidates,
            best_of,
        };
        choose_together(bundle, stepper, &[ranking]).remove(0)
    }

    /// The caption prompt of every candidate's motion; None for a candidate without codes.
    fn caption_prompts(
        &self,
        bundle: &ModelBundle,
        candidates: &[Sequence],
    ) -> Result<Vec<Option<Vec<u32>>>, TemplateError> {
        let template = &bundle.template;
        let range = template.content_range(self.task);
        candidates
            .iter()
            .map(|s| {
                let codes: Vec<u32> = s.answer().iter().filter_map(|&id| range.code(id)).collect();
                if codes.is_empty() {
                    return Ok(None);
                }
                let input = match self.caption {
                    Task::CaptionHuman => TaskInput::HumanCodes(codes),
                    _ => TaskInput::RobotCodes(codes),
                };
                template
                    .prompt(&bundle.text, self.caption, &input, None)
                    .map(Some)
            })
            .collect()
    }
}

/// One request's candidates, to be ranked with others.
pub struct Ranking<'a> {
    pub rerank: &'a Rerank,
    pub candidates: &'a [Sequence],
    pub best_of: usize,
}

/// A ranking's caption prompts, once written.
struct Written<'a> {
    ranking: &'a Ranking<'a>,
    prompts: Vec<Option<Vec<u32>>>,
}

/// [`Rerank::choose`] for several requests at once: the captions of all of them that read the
/// same embodiment are scored in one forward call, as requests that finish in the same step
/// share it. A request whose caption prompts cannot be written fails alone; if a shared call
/// fails, each of its requests is scored on its own, so that only the one at fault fails.
pub fn choose_together(
    bundle: &ModelBundle,
    stepper: &mut Stepper<'_>,
    rankings: &[Ranking<'_>],
) -> Vec<Result<Vec<usize>, GenerateError>> {
    let mut chosen = Vec::with_capacity(rankings.len());
    let mut written = Vec::with_capacity(rankings.len());
    for ranking in rankings {
        match ranking.rerank.caption_prompts(bundle, ranking.candidates) {
            Ok(prompts) => {
                written.push(Some(Written { ranking, prompts }));
                chosen.push(Ok(Vec::new()));
            }
            Err(e) => {
                written.push(None);
                chosen.push(Err(e.into()));
            }
        }
    }
    // `Rerank::new` reads every candidate back with one of these two.
    for caption in [Task::CaptionRobot, Task::CaptionHuman] {
        let members: Vec<(usize, &Written<'_>)> = written
            .iter()
            .enumerate()
            .filter_map(|(i, w)| Some((i, w.as_ref()?)))
            .filter(|(_, w)| w.ranking.rerank.caption == caption)
            .collect();
        if members.is_empty() {
            continue;
        }
        let shared: Vec<&Written<'_>> = members.iter().map(|(_, w)| *w).collect();
        match scores(stepper, caption, &shared) {
            Ok(all) => {
                let mut all = all.into_iter();
                for (i, w) in &members {
                    let own: Vec<f32> = all.by_ref().take(w.prompts.len()).collect();
                    chosen[*i] = Ok(best_of_each_group(&own, w.ranking.best_of));
                }
            }
            Err(e) if members.len() == 1 => chosen[members[0].0] = Err(e),
            Err(_) => {
                for (i, w) in &members {
                    chosen[*i] = scores(stepper, caption, &[*w])
                        .map(|own| best_of_each_group(&own, w.ranking.best_of));
                }
            }
        }
    }
    chosen
}

/// log P(text | candidate's codes) of every candidate of `written`, in order, in one forward
/// call; a candidate without codes scores minus infinity.
fn scores(
    stepper: &mut Stepper<'_>,
    caption: Task,
    written: &[&Written<'_>],
) -> Result<Vec<f32>, GenerateError> {
    let pairs: Vec<(Vec<u32>, Vec<u32>)> = written
        .iter()
        .flat_map(|w| {
            w.prompts
                .iter()
                .flatten()
                .map(|p| (p.clone(), w.ranking.rerank.text.clone()))
        })
        .collect();
    let mut scored = stepper.answer_log_likelihoods(caption, &pairs)?.into_iter();
    Ok(written
        .iter()
        .flat_map(|w| &w.prompts)
        .map(|p| match p {
            Some(_) => scored.next().unwrap_or(f32::NEG_INFINITY),
            None => f32::NEG_INFINITY,
        })
        .collect())
}

/// The index of the highest score of every `best_of` consecutive ones; ascending.
fn best_of_each_group(scores: &[f32], best_of: usize) -> Vec<usize> {
    scores
        .chunks(best_of)
        .enumerate()
        .map(|(group, chunk)| group * best_of + argmax(chunk))
        .collect()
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

    /// A request's finished candidates and its ranking.
    fn candidates<T>(bundle: &ModelBundle, request: TaskRequest<T>) -> (Rerank, Vec<Sequence>) {
        let checked = request.check(bundle).unwrap();
        let (mut sequences, _) = checked.sequences(bundle).unwrap();
        let mut stepper = Stepper::new(&bundle.gpt, &bundle.template);
        while sequences.iter().any(|s| !s.is_finished()) {
            let mut batch: Vec<&mut Sequence> = sequences.iter_mut().collect();
            stepper.step(&mut batch).unwrap();
        }
        (checked.rerank.unwrap(), sequences)
    }

    #[test]
    fn requests_ranked_together_keep_what_each_keeps_alone() {
        let (_dir, bundle) = crate::test_support::random_tiny_bundle(6);
        let params = |seed, samples, best_of| GenerationParams {
            samples,
            best_of,
            max_new_tokens: Some(12),
            ..GenerationParams::seeded(seed)
        };
        let requests = [
            candidates(
                &bundle,
                TaskRequest::robot("turn left", None, params(1, 2, 3)),
            ),
            candidates(
                &bundle,
                TaskRequest::human("a person jumps", params(2, 1, 4)),
            ),
            candidates(
                &bundle,
                TaskRequest::robot("walk back", None, params(3, 1, 5)),
            ),
        ];
        let rankings: Vec<Ranking<'_>> = requests
            .iter()
            .zip([3, 4, 5])
            .map(|((rerank, candidates), best_of)| Ranking {
                rerank,
                candidates,
                best_of,
            })
            .collect();
        let mut stepper = Stepper::new(&bundle.gpt, &bundle.template);
        let together: Vec<Vec<usize>> = choose_together(&bundle, &mut stepper, &rankings)
            .into_iter()
            .map(Result::unwrap)
            .collect();
        for (i, ranking) in rankings.iter().enumerate() {
            let alone = ranking
                .rerank
                .choose(&bundle, &mut stepper, ranking.candidates, ranking.best_of)
                .unwrap();
            assert_eq!(together[i], alone, "request {i}");
            assert_eq!(alone.len(), ranking.candidates.len() / ranking.best_of);
        }
    }
}
