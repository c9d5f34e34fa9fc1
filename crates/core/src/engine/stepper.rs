//! One decode step for a batch of sequences of any tasks and lengths.
//!
//! Sequences that have not run yet are prefilled in the same forward call in which the others
//! decode one token, so a sequence can join at any step and leave as soon as it finishes. Only
//! the tokens legal for a sequence's task and phase are scored: motion phases compute logits
//! for their ~129 vocabulary rows, text phases take the full head and drop the rest.

use std::collections::HashMap;

use candle_core::Tensor;

use super::clause_plan::ClausePlan;
use super::goal_plan::GoalPlan;
use super::sampling::{Sampler, SamplingParams};
use crate::model::gpt2::{Gpt2, GptError, HeadRows, KvCache, Outputs, SequenceStep};
use crate::model::template::{Gait, Phase, Task, Template};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FinishReason {
    /// The model emitted the task's end token.
    EndToken,
    /// The answer reached its length limit.
    Length,
}

/// How long an answer may be, in tokens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AnswerLength {
    /// Content tokens (motion codes or text) before the end token becomes legal.
    pub min: usize,
    /// All answer tokens (gait and end token included).
    pub max: usize,
}

/// One sample being generated.
#[derive(Debug)]
pub struct Sequence {
    pub task: Task,
    pub forced_gait: Option<Gait>,
    prompt: Vec<u32>,
    /// Answer tokens so far (the end token included once emitted).
    pub generated: Vec<u32>,
    cache: KvCache,
    sampler: Sampler,
    length: AnswerLength,
    pub finish: Option<FinishReason>,
    /// Goal samples reached in receding horizon (see [`super::goal_plan`]).
    pub plan: Option<GoalPlan>,
    /// Texts answered clause by clause (see [`super::clause_plan`]).
    clauses: Option<ClausePlan>,
}

/// Where a sequence stood before a step, to undo a step that failed part-way.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    cached: usize,
    generated: usize,
    sampler: Sampler,
    finish: Option<FinishReason>,
}

impl Sequence {
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            cached: self.cache.len(),
            generated: self.generated.len(),
            sampler: self.sampler.clone(),
            finish: self.finish,
        }
    }

    /// Undoes everything since `checkpoint`: the cache, the tokens and the sampler's state.
    pub fn restore(&mut self, checkpoint: Checkpoint) {
        self.cache.rewind(checkpoint.cached);
        self.generated.truncate(checkpoint.generated);
        self.sampler = checkpoint.sampler;
        self.finish = checkpoint.finish;
    }

    pub fn new(
        model: &Gpt2,
        task: Task,
        forced_gait: Option<Gait>,
        prompt: Vec<u32>,
        sampling: SamplingParams,
        seed: u64,
        length: AnswerLength,
    ) -> Self {
        Self {
            task,
            forced_gait,
            prompt,
            generated: Vec::new(),
            cache: model.new_cache(),
            sampler: Sampler::new(sampling, seed),
            length,
            finish: None,
            plan: None,
            clauses: None,
        }
    }

    pub fn with_plan(mut self, plan: Option<GoalPlan>) -> Self {
        self.plan = plan;
        self
    }

    pub fn with_clauses(mut self, clauses: Option<ClausePlan>) -> Self {
        self.clauses = clauses;
        self
    }

    /// After a token was recorded: where it chose the gait on the whole text, or ended a
    /// clause with more to come, restarts from the next clause's prompt (an ended clause's end
    /// token is dropped, and the answer goes on). Returns whether the token stays in the answer.
    fn follow_clauses(&mut self, end_token: u32) -> bool {
        let Some(plan) = self.clauses.as_mut() else {
            return true;
        };
        let ended_clause = self.finish == Some(FinishReason::EndToken)
            && self.generated.last() == Some(&end_token)
            && plan.has_next();
        if ended_clause {
            self.generated.pop();
            self.finish = None;
        } else if !plan.choosing_gait(&self.generated) {
            return true;
        }
        if let Some(prompt) = plan.next_prompt(&self.generated) {
            self.restart(prompt);
        }
        !ended_clause
    }

    /// Starts the model over from `prompt`; the answer so far stays (the next step prefills
    /// the new prompt, then continues the answer from there). The positions the old and new
    /// prompts share from the start keep their keys and values (attention is causal: they saw
    /// the same tokens), so only the rest is prefilled; the new prompt's last token always is,
    /// as its output draws the next token.
    pub fn restart(&mut self, prompt: Vec<u32>) {
        let shared = self
            .prompt
            .iter()
            .zip(&prompt)
            .take_while(|(old, new)| old == new)
            .count();
        self.cache
            .rewind(shared.min(prompt.len().saturating_sub(1)));
        self.prompt = prompt;
    }

    /// Whether the answer is long enough to end (its minimum length reached).
    pub fn may_end(&self) -> bool {
        self.generated.len() >= self.length.min
    }

    /// Ends the answer here, as if the model had emitted `end_token`.
    pub fn end_now(&mut self, end_token: u32) {
        self.generated.push(end_token);
        self.finish = Some(FinishReason::EndToken);
    }

    /// The decoding phase, holding the end token back until the minimum length.
    fn phase(&self, template: &Template) -> Phase {
        let gait_first = self.task == Task::Robot && self.forced_gait.is_none();
        let phase = template.phase(self.task, !gait_first, &self.generated);
        let content = self.generated.len() - usize::from(gait_first && !self.generated.is_empty());
        let clause_is_empty = self
            .clauses
            .as_ref()
            .is_some_and(|c| c.clause_start == self.generated.len());
        if phase == Phase::Rest && (content < self.length.min || clause_is_empty) {
            Phase::First
        } else {
            phase
        }
    }

    pub fn is_finished(&self) -> bool {
        self.finish.is_some()
    }

    pub fn prompt_len(&self) -> usize {
        self.prompt.len()
    }

    /// The answer without its end token.
    pub fn answer(&self) -> &[u32] {
        match self.finish {
            Some(FinishReason::EndToken) => &self.generated[..self.generated.len() - 1],
            _ => &self.generated,
        }
    }

    /// The model input of this sequence's next step: the prompt (what the cache does not hold
    /// of it) first, then the last sample.
    fn next_step(&mut self) -> SequenceStep<'_> {
        let cached = self.cache.len();
        let tokens = if cached < self.prompt.len() {
            &self.prompt[cached..]
        } else {
            &self.generated[self.generated.len() - 1..]
        };
        SequenceStep {
            cache: &mut self.cache,
            tokens,
        }
    }
}

/// Where a phase's logits come from.
#[derive(Debug, Clone)]
enum LogitSource {
    Rows(HeadRows),
    /// Most of the vocabulary is legal: the full head, then these columns.
    FullThenSelect {
        ids: Vec<u32>,
        columns: Tensor,
    },
}

/// Scores and samples the next token of many sequences at once; caches the per-phase heads.
pub struct Stepper<'a> {
    model: &'a Gpt2,
    template: &'a Template,
    sources: HashMap<(Task, Phase), LogitSource>,
}

impl<'a> Stepper<'a> {
    pub fn new(model: &'a Gpt2, template: &'a Template) -> Self {
        Self {
            model,
            template,
            sources: HashMap::new(),
        }
    }

    /// Advances every unfinished sequence by one token. Returns the index (into `batch`) and
    /// new token of each sequence that advanced.
    pub fn step(&mut self, batch: &mut [&mut Sequence]) -> Result<Vec<(usize, u32)>, GptError> {
        let active: Vec<usize> = (0..batch.len())
            .filter(|&i| !batch[i].is_finished())
            .collect();
        if active.is_empty() {
            return Ok(Vec::new());
        }
        let hidden = self.forward(batch)?;
        let mut groups: HashMap<(Task, Phase), Vec<usize>> = HashMap::new();
        for (row, &i) in active.iter().enumerate() {
            let seq = &batch[i];
            let phase = seq.phase(self.template);
            groups.entry((seq.task, phase)).or_default().push(row);
        }
        let mut advanced = Vec::with_capacity(active.len());
        for (key, rows) in groups {
            let (ids, logits) = self.group_logits(key, &hidden, &rows)?;
            for (r, &row) in rows.iter().enumerate() {
                let i = active[row];
                let choice = batch[i].sampler.sample(&logits[r]);
                let id = ids[choice];
                self.record(batch[i], id);
                advanced.push((i, id));
            }
        }
        // Only once every token of the step is in, as a clause restart cannot be rolled back.
        advanced.retain(|&(i, _)| batch[i].follow_clauses(self.template.end_token(batch[i].task)));
        advanced.sort_unstable();
        Ok(advanced)
    }

    /// Teacher-forced log-likelihood of each `(prompt, answer)` pair under `task`'s constrained
    /// decoding: per answer token and the end token after it, its log-probability among the
    /// tokens legal in its phase, summed (answers as the model writes them when nothing is
    /// forced: a text-to-robot answer opens with its gait token). A token its phase does not
    /// allow is skipped, so only scores of the same answer compare (as when ranking prompts
    /// against one text); a pair with an empty prompt or longer than the model's context
    /// scores minus infinity.
    pub fn answer_log_likelihoods(
        &mut self,
        task: Task,
        pairs: &[(Vec<u32>, Vec<u32>)],
    ) -> Result<Vec<f32>, GptError> {
        let fits = |(prompt, answer): &(Vec<u32>, Vec<u32>)| {
            !prompt.is_empty() && prompt.len() + answer.len() < self.model.config().n_positions
        };
        let sequences: Vec<Vec<u32>> = pairs
            .iter()
            .filter(|p| fits(p))
            .map(|(prompt, answer)| {
                let mut ids = prompt.clone();
                ids.extend(answer);
                ids.push(self.template.end_token(task));
                ids
            })
            .collect();
        let mut caches: Vec<KvCache> = sequences.iter().map(|_| self.model.new_cache()).collect();
        let mut steps: Vec<SequenceStep> = caches
            .iter_mut()
            .zip(&sequences)
            .map(|(cache, tokens)| SequenceStep { cache, tokens })
            .collect();
        let hidden = if steps.is_empty() {
            None
        } else {
            Some(self.model.forward(&mut steps, Outputs::AllPositions)?)
        };
        let mut groups: HashMap<(Task, Phase), Predictions> = HashMap::new();
        let mut row_start = 0;
        for (pair, ids) in pairs
            .iter()
            .enumerate()
            .filter(|(_, p)| fits(p))
            .zip(&sequences)
        {
            let prompt_len = pair.1 .0.len();
            for (k, &target) in ids[prompt_len..].iter().enumerate() {
                let phase = self
                    .template
                    .phase(task, false, &ids[prompt_len..prompt_len + k]);
                let group = groups.entry((task, phase)).or_default();
                group.rows.push(row_start + prompt_len - 1 + k);
                group.targets.push((pair.0, target));
            }
            row_start += ids.len();
        }
        let mut scores: Vec<f32> = pairs
            .iter()
            .map(|p| if fits(p) { 0.0 } else { f32::NEG_INFINITY })
            .collect();
        let Some(hidden) = hidden else {
            return Ok(scores);
        };
        // In slices of rows, so that a full-vocabulary phase (a GPT-2 text head of 50k ids)
        // holds a bounded block of logits, not one per scored token of every candidate.
        const ROWS_PER_CALL: usize = 256;
        for (key, group) in groups {
            let slices = group.rows.chunks(ROWS_PER_CALL);
            for (rows, targets) in slices.zip(group.targets.chunks(ROWS_PER_CALL)) {
                let (ids, logits) = self.group_logits(key, &hidden, rows)?;
                for (row, &(pair, target)) in logits.iter().zip(targets) {
                    if let Ok(column) = ids.binary_search(&target) {
                        scores[pair] += log_softmax_at(row, column);
                    }
                }
            }
        }
        Ok(scores)
    }

    fn forward(&self, batch: &mut [&mut Sequence]) -> Result<Tensor, GptError> {
        let mut steps: Vec<SequenceStep> = batch
            .iter_mut()
            .filter(|s| !s.is_finished())
            .map(|s| s.next_step())
            .collect();
        self.model.forward(&mut steps, Outputs::LastPerSequence)
    }

    fn group_logits(
        &mut self,
        key: (Task, Phase),
        hidden: &Tensor,
        rows: &[usize],
    ) -> Result<(Vec<u32>, Vec<Vec<f32>>), GptError> {
        let index = Tensor::new(
            rows.iter().map(|&r| r as u32).collect::<Vec<_>>(),
            hidden.device(),
        )?;
        let hidden = hidden.index_select(&index, 0)?;
        let model = self.model;
        let (ids, logits) = match self.source(key)? {
            LogitSource::Rows(head) => (head.ids().to_vec(), head.logits(&hidden)?),
            LogitSource::FullThenSelect { ids, columns } => {
                let full = model.logits(&hidden)?;
                (ids.clone(), full.index_select(columns, 1)?)
            }
        };
        Ok((ids, logits.to_vec2::<f32>()?))
    }

    fn source(&mut self, key: (Task, Phase)) -> Result<&LogitSource, GptError> {
        if !self.sources.contains_key(&key) {
            let ids = self.template.legal_ids(key.0, key.1);
            let source = if ids.len() * 2 > self.model.config().vocab_size {
                let columns = Tensor::new(ids.as_slice(), self.model.device())?;
                LogitSource::FullThenSelect { ids, columns }
            } else {
                LogitSource::Rows(self.model.head_rows(&ids)?)
            };
            self.sources.insert(key, source);
        }
        Ok(&self.sources[&key])
    }

    fn record(&self, seq: &mut Sequence, id: u32) {
        seq.generated.push(id);
        if id == self.template.end_token(seq.task) {
            seq.finish = Some(FinishReason::EndToken);
        } else if seq.generated.len() >= seq.length.max
            || seq.cache.len() + 1 >= self.model.config().n_positions
        {
            seq.finish = Some(FinishReason::Length);
        }
    }
}

/// Hidden rows of one phase that predict answer tokens, and the (pair, token) each predicts.
#[derive(Default)]
struct Predictions {
    rows: Vec<usize>,
    targets: Vec<(usize, u32)>,
}

/// `ln softmax(row)[column]`, computed stably.
fn log_softmax_at(row: &[f32], column: usize) -> f32 {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = row.iter().map(|&x| (x - max).exp()).sum();
    row[column] - max - sum.ln()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::presets::{random_bundle, Preset};
    use crate::model::template::{OutputKind, TaskPrefixes};
    use crate::model::vocabulary::VocabLayout;

    /// Runs sequences to completion in one batch.
    fn run_to_completion(
        stepper: &mut Stepper<'_>,
        sequences: &mut [Sequence],
    ) -> Result<(), GptError> {
        let mut batch: Vec<&mut Sequence> = sequences.iter_mut().collect();
        while batch.iter().any(|s| !s.is_finished()) {
            stepper.step(&mut batch)?;
        }
        Ok(())
    }

    /// A random GPT over the published vocabulary: these properties need no trained weights.
    fn tiny_model() -> Gpt2 {
        let parts = random_bundle(Preset::Tiny, 0).unwrap();
        let vb = candle_nn::VarBuilder::from_tensors(
            parts.gpt,
            candle_core::DType::F32,
            &candle_core::Device::Cpu,
        );
        Gpt2::load(vb, &parts.config.gpt).unwrap()
    }

    fn template() -> Template {
        Template::new(VocabLayout::published(), TaskPrefixes::default())
    }

    fn sequence(model: &Gpt2, task: Task, seed: u64) -> Sequence {
        let prompt = vec![27, 18223, 11114, 2651, 51681, template().start_token(task)];
        Sequence::new(
            model,
            task,
            None,
            prompt,
            SamplingParams::default(),
            seed,
            AnswerLength { min: 0, max: 12 },
        )
    }

    #[test]
    fn the_end_token_waits_for_the_minimum_length() {
        let model = tiny_model();
        let t = template();
        let mut stepper = Stepper::new(&model, &t);
        let prompt = vec![27, 18223, 51681, t.start_token(Task::Goal)];
        let length = AnswerLength { min: 20, max: 21 };
        let mut seqs: Vec<Sequence> = (0..4)
            .map(|seed| {
                Sequence::new(
                    &model,
                    Task::Goal,
                    None,
                    prompt.clone(),
                    SamplingParams::default(),
                    seed,
                    length,
                )
            })
            .collect();
        run_to_completion(&mut stepper, &mut seqs).unwrap();
        for seq in &seqs {
            assert!(seq.answer().len() >= 20, "{:?}", seq.answer());
        }
    }

    #[test]
    fn answers_contain_only_legal_tokens() {
        let model = tiny_model();
        let t = template();
        let mut stepper = Stepper::new(&model, &t);
        let mut seqs: Vec<Sequence> = Task::ALL
            .iter()
            .map(|&task| sequence(&model, task, 1))
            .collect();
        run_to_completion(&mut stepper, &mut seqs).unwrap();
        for seq in &seqs {
            assert!(seq.is_finished());
            let layout = &t.layout;
            let answer = seq.answer();
            let body = if seq.task == Task::Robot {
                assert!(t.gait_of(answer[0]).is_some(), "{:?}", answer);
                &answer[1..]
            } else {
                answer
            };
            assert!(!body.is_empty());
            let range = match seq.task.output() {
                OutputKind::RobotMotion => &layout.robot_motion,
                OutputKind::HumanMotion => &layout.human_motion,
                OutputKind::Text => &layout.text,
            };
            assert!(
                body.iter().all(|&id| range.contains(id)),
                "{}: {:?}",
                seq.task,
                body
            );
        }
    }

    #[test]
    fn a_sample_does_not_depend_on_its_batch() {
        let model = tiny_model();
        let t = template();
        let mut stepper = Stepper::new(&model, &t);
        let mut alone = vec![sequence(&model, Task::Goal, 42)];
        run_to_completion(&mut stepper, &mut alone).unwrap();
        let mut mixed: Vec<Sequence> = [Task::Human, Task::Goal, Task::CaptionRobot, Task::Goal]
            .iter()
            .enumerate()
            .map(|(i, &task)| sequence(&model, task, if i == 1 { 42 } else { i as u64 }))
            .collect();
        run_to_completion(&mut stepper, &mut mixed).unwrap();
        assert_eq!(alone[0].generated, mixed[1].generated);
    }

    #[test]
    fn a_chain_of_clauses_is_answered_from_each_clauses_own_prompt() {
        let model = tiny_model();
        let t = template();
        let mut stepper = Stepper::new(&model, &t);
        let end = t.end_token(Task::Robot);
        let start = t.start_token(Task::Robot);
        let whole = vec![27, 18223, 11114, 2651, 51681, start];
        let (first, second) = (vec![27, 18223, start], vec![27, 2651, 51681, start]);
        let greedy = SamplingParams {
            greedy: true,
            ..SamplingParams::default()
        };
        let length = AnswerLength { min: 0, max: 12 };
        let plan = ClausePlan::new(vec![first.clone(), second.clone()], true);
        let mut seq = Sequence::new(&model, Task::Robot, None, whole, greedy, 0, length)
            .with_clauses(Some(plan));
        // The gait is chosen on the whole text, then the first clause takes over.
        stepper.step(&mut [&mut seq]).unwrap();
        let gait = seq.generated[0];
        assert!(t.gait_of(gait).is_some());
        assert_eq!(seq.prompt, [first, vec![gait]].concat());
        // The positions the whole text shares with the first clause stay cached.
        assert_eq!(seq.cache.len(), 2);
        for _ in 0..3 {
            stepper.step(&mut [&mut seq]).unwrap();
        }
        assert_eq!(seq.generated.len(), 4, "{:?}", seq.generated);
        // The model ends the first clause: the end token is dropped, the second clause begins
        // and may not end before it has content.
        stepper.record(&mut seq, end);
        assert!(!seq.follow_clauses(end));
        assert!(!seq.is_finished());
        assert_eq!(seq.generated.len(), 4);
        assert_eq!(seq.prompt, [second.clone(), vec![gait]].concat());
        assert_eq!(seq.cache.len(), 1);
        assert_eq!(seq.phase(&t), Phase::First);
        for _ in 0..4 {
            stepper.step(&mut [&mut seq]).unwrap();
        }
        // The second clause continues as its prompt alone, with the gait forced, would.
        let forced = t.gait_of(gait);
        let prompt = [second, vec![gait]].concat();
        let mut alone = Sequence::new(&model, Task::Robot, forced, prompt, greedy, 0, length);
        for _ in 0..4 {
            stepper.step(&mut [&mut alone]).unwrap();
        }
        assert_eq!(seq.generated[4..], alone.generated[..]);
        // The last clause's end token ends the answer.
        stepper.record(&mut seq, end);
        assert!(seq.follow_clauses(end));
        assert_eq!(seq.finish, Some(FinishReason::EndToken));
        assert_eq!(seq.answer().len(), 8);
    }

    #[test]
    fn a_restart_keeps_the_answer_and_continues_it_from_the_new_prompt() {
        let model = tiny_model();
        let t = template();
        let mut stepper = Stepper::new(&model, &t);
        let mut seq = sequence(&model, Task::Goal, 7);
        seq.length = AnswerLength { min: 12, max: 12 };
        for _ in 0..3 {
            stepper.step(&mut [&mut seq]).unwrap();
        }
        let before = seq.generated.clone();
        let prompt = vec![27, 18223, 51681, t.start_token(Task::Goal)];
        seq.restart(prompt.clone());
        assert_eq!(seq.generated, before);
        stepper.step(&mut [&mut seq]).unwrap();
        assert_eq!(seq.generated[..3], before[..]);
        assert_eq!(seq.generated.len(), 4);
        // The cache holds the new prompt only (its last position's output drew the 4th code).
        assert_eq!(seq.cache.len(), prompt.len());
        // Restarted on the same prompt, only its last token is fed again.
        seq.restart(prompt.clone());
        assert_eq!(seq.cache.len(), prompt.len() - 1);
        assert_eq!(seq.next_step().tokens, &prompt[prompt.len() - 1..]);
        seq.end_now(t.end_token(Task::Goal));
        assert_eq!(seq.finish, Some(FinishReason::EndToken));
        assert_eq!(seq.answer().len(), 4);
    }

    #[test]
    fn answer_log_likelihoods_are_the_constrained_log_probabilities_of_each_pair_alone() {
        let model = tiny_model();
        let t = template();
        let mut stepper = Stepper::new(&model, &t);
        let codes = |c: &[u32]| -> Vec<u32> {
            let start = t.layout.robot_motion.start;
            let mut ids = vec![27, 18223];
            ids.extend(c.iter().map(|&c| start + c));
            ids.extend([51681, t.start_token(Task::CaptionRobot)]);
            ids
        };
        let text = vec![464, 3290, 6100, 2651];
        let pairs = vec![
            (codes(&[3, 9, 9, 40]), text.clone()),
            (codes(&[100, 2]), text.clone()),
            (codes(&vec![5; model.config().n_positions]), text.clone()),
        ];
        let scores = stepper
            .answer_log_likelihoods(Task::CaptionRobot, &pairs)
            .unwrap();
        assert_eq!(scores[2], f32::NEG_INFINITY, "longer than the context");
        for (pair, &score) in pairs.iter().zip(&scores).take(2) {
            let alone = stepper
                .answer_log_likelihoods(Task::CaptionRobot, std::slice::from_ref(pair))
                .unwrap();
            assert!((alone[0] - score).abs() < 1e-3, "{} vs {score}", alone[0]);
            // By hand: full logits, softmax over each phase's legal tokens.
            let mut ids = pair.0.clone();
            ids.extend(&pair.1);
            ids.push(t.end_token(Task::CaptionRobot));
            let mut cache = model.new_cache();
            let mut batch = [SequenceStep {
                cache: &mut cache,
                tokens: &ids,
            }];
            let hidden = model.forward(&mut batch, Outputs::AllPositions).unwrap();
            let logits = model.logits(&hidden).unwrap().to_vec2::<f32>().unwrap();
            let mut expected = 0.0f64;
            for k in 0..=pair.1.len() {
                let row = &logits[pair.0.len() - 1 + k];
                let phase = t.phase(Task::CaptionRobot, false, &pair.1[..k]);
                let legal = t.legal_ids(Task::CaptionRobot, phase);
                let sum: f64 = legal
                    .iter()
                    .map(|&i| f64::from(row[i as usize]).exp())
                    .sum();
                expected += f64::from(row[ids[pair.0.len() + k] as usize]) - sum.ln();
            }
            assert!(
                (f64::from(score) - expected).abs() < 1e-2,
                "{score} vs {expected}"
            );
        }
        assert_ne!(scores[0], scores[1], "the motion changes the score");
    }
}
