//! `motionglot eval`: measures a bundle on held-out synthetic data with the paper's kind of
//! metrics (spec/model.md §7), every task run through the serving engine in batches.
//!
//! What each task measures (details in the submodules):
//!
//! - **text → robot**: one sample per prompt (the sample's first caption; motions are sampled
//!   with [`EvalOptions::sampling`], by default the service's top-k 50).
//!   Direction adherence ([`robot_checks`]: on the reference's step spans, and with free
//!   timing; where the command names a distance or an angle, within a third of it);
//!   back-translation BLEU@1/@4 and ROUGE-L: the
//!   generated motion captioned by the bundle itself (robot captioning, greedy) against all of
//!   the prompt's captions; Diversity of the [`robot_checks::robot_features`] summaries,
//!   standardised by the real prompts' trajectories, for generated and real motions; MMod
//!   over `mmod_samples` samples of each of the first `mmod_prompts` prompts.
//! - **sentiment → gait**: the gait token of those samples against the program's gait
//!   (sentiment words select gallop): accuracy, gallop precision and recall.
//! - **goal reaching**: `goal_cells` distinct cells drawn (seeded) from the split's goal pairs,
//!   half of them test-only cells where the split has them, `goal_samples` samples each;
//!   success = the integrated path ends inside the cell (the bundle's goal grid), overall and
//!   for held-out and seen cells apart; Diversity and per-cell MMod of the robot summaries.
//! - **text → human** and **Q&A**: one sample per prompt (caption or question); the action
//!   classifier ([`classifier`], trained on the train split only) scores whether it performs
//!   the prompt's action(s) (top-m set rule for compositions); FID, Diversity and MMod on its
//!   penultimate features, against the prompts' real motions.
//! - **human / robot captioning**: the real motion of each prompt, encoded by the bundle's
//!   VQ-VAE, captioned greedily; corpus BLEU@1/@4 and mean ROUGE-L against its captions
//!   ([`metrics`]).
//!
//! - **human VQ-VAE**: every motion encoded and decoded; mean joint position error per
//!   joint, and how high waving wrists get above the shoulder, real against reconstructed.
//!
//! Failed samples (malformed answers, decoder errors) count as misses in every rate and as
//! empty captions in the translation scores; the distance metrics use the samples that exist.

pub mod classifier;
pub mod data;
pub mod metrics;
pub mod report;
pub mod robot_checks;
pub mod runner;
mod tasks;

use std::sync::Arc;
use std::time::Instant;

use crate::data::{ActionKind, DataError, Split};
use motionglot_core::engine::batcher::Engine;
use motionglot_core::engine::request::MAX_SAMPLES;
use motionglot_core::engine::sampling::{sample_seed, SamplingParams};
use motionglot_core::model::bundle::ModelBundle;
use motionglot_core::model::template::Task;

use classifier::{ClassifierConfig, ClassifierError};
pub use data::EvalData;
use metrics::diversity;
use report::{ClassifierReport, EvalReport, Settings};
use runner::{run_jobs, Job, Outcome};

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("evaluation data: {0}")]
    Data(#[from] DataError),
    #[error(transparent)]
    Classifier(#[from] ClassifierError),
    #[error("{0}")]
    Invalid(String),
}

#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// Seeds sampling, the goal-cell draw and the Diversity pairs.
    pub seed: u64,
    /// Most prompts per task (text-to-robot, text-to-human, Q&A, both captioning tasks).
    pub limit: Option<usize>,
    pub goal_cells: usize,
    pub goal_samples: usize,
    pub mmod_prompts: usize,
    pub mmod_samples: usize,
    pub diversity_pairs: usize,
    /// Sequences decoded together.
    pub batch: usize,
    /// How motions are sampled (captions are always greedy).
    pub sampling: SamplingParams,
    /// Candidates per text-to-robot and text-to-human sample, the best kept as the service
    /// keeps them (1: no ranking).
    pub best_of: usize,
    pub classifier: ClassifierConfig,
    /// Progress lines on stderr.
    pub progress: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            limit: None,
            goal_cells: 50,
            goal_samples: 40,
            mmod_prompts: 20,
            mmod_samples: 20,
            diversity_pairs: 300,
            batch: 64,
            sampling: SamplingParams::default(),
            best_of: 1,
            classifier: ClassifierConfig::default(),
            progress: false,
        }
    }
}

impl EvalOptions {
    pub fn validate(&self) -> Result<(), EvalError> {
        let invalid = |m: &str| Err(EvalError::Invalid(m.to_owned()));
        if self.goal_samples == 0 && self.goal_cells > 0 {
            return invalid("goal samples must be at least 1");
        }
        if self.mmod_samples == 1 {
            return invalid("MMod needs at least 2 samples per prompt (or 0 to skip it)");
        }
        if self.batch == 0 {
            return invalid("batch must be at least 1");
        }
        if self.best_of == 0 || self.best_of > MAX_SAMPLES.min(self.batch) {
            return Err(EvalError::Invalid(format!(
                "best_of must be between 1 and {} (the batch and a request's sample limit)",
                MAX_SAMPLES.min(self.batch)
            )));
        }
        if let Err(e) = self.sampling.validate() {
            return Err(EvalError::Invalid(format!("sampling: {e}")));
        }
        if self.classifier.epochs == 0 {
            return invalid("the classifier needs at least one epoch");
        }
        // Bounds keep a typo from asking for days of decoding.
        if self.goal_samples > 10_000 || self.mmod_samples > 10_000 || self.goal_cells > 100_000 {
            return invalid("goal samples, goal cells or MMod samples out of range");
        }
        Ok(())
    }
}

/// Seeds of the evaluation's phases, so that each draws its own streams.
#[derive(Clone, Copy)]
enum Phase {
    Robot = 1,
    RobotMmod,
    BackTranslation,
    GoalCells,
    Goal,
    Human,
    HumanMmod,
    Answer,
    AnswerMmod,
    CaptionHuman,
    CaptionRobot,
    Diversity,
}

fn phase_seed(seed: u64, phase: Phase, index: usize) -> u64 {
    sample_seed(sample_seed(seed, phase as usize), index)
}

fn describe_sampling(p: &SamplingParams) -> String {
    if p.greedy {
        return "greedy".to_owned();
    }
    let top_k = p.top_k.map_or("off".to_owned(), |k| k.to_string());
    let defaults = if *p == SamplingParams::default() {
        " (the service's defaults)"
    } else {
        ""
    };
    format!(
        "top-k {top_k}, top-p {}, temperature {}{defaults}",
        p.top_p, p.temperature
    )
}

/// What every task evaluator works with: the bundle, the engine that runs its jobs, the
/// options, and the clock of the progress notes.
struct Context<'a> {
    bundle: &'a ModelBundle,
    engine: Engine,
    options: &'a EvalOptions,
    fps: f32,
    started: Instant,
}

impl Context<'_> {
    fn run(&self, jobs: &[Job], label: &str) -> Vec<Vec<Outcome>> {
        run_jobs(&self.engine, jobs, label, self.options.progress)
    }

    fn note(&self, message: &str) {
        if self.options.progress {
            let elapsed = self.started.elapsed().as_secs_f32();
            eprintln!("eval: [{elapsed:6.1} s] {message}");
        }
    }

    fn diversity(&self, features: &[Vec<f64>], salt: usize) -> Option<f64> {
        diversity(
            features,
            self.options.diversity_pairs,
            phase_seed(self.options.seed, Phase::Diversity, salt),
        )
    }
}

/// Evaluates `bundle` on `data` (see the module documentation).
pub fn evaluate(
    bundle: &Arc<ModelBundle>,
    data: &EvalData,
    options: &EvalOptions,
) -> Result<EvalReport, EvalError> {
    options.validate()?;
    let started = Instant::now();
    let cx = Context {
        bundle,
        engine: runner::engine(bundle.clone(), options.batch),
        options,
        fps: bundle.config.motion.fps,
        started,
    };
    cx.note("training the action classifier on the train split");
    let classifier = tasks::train_classifier(data, &options.classifier)?;
    let (text_to_robot, gait) = tasks::text_to_robot(&cx, data);
    let goal = tasks::goal_reaching(&cx, data);
    let human_prompts = tasks::text_to_human_prompts(data, options.limit);
    let text_to_human = tasks::human_task(&cx, &classifier, &human_prompts, Task::Human)?;
    let answer_prompts = tasks::question_prompts(data, options.limit);
    let qa = tasks::human_task(&cx, &classifier, &answer_prompts, Task::Answer)?;
    let caption_human = tasks::caption_task(
        &cx,
        Task::CaptionHuman,
        tasks::human_caption_items(data, options.limit),
    );
    let caption_robot = tasks::caption_task(
        &cx,
        Task::CaptionRobot,
        tasks::robot_caption_items(data, options.limit),
    );
    let human_vqvae = tasks::human_vq(&cx, data);
    let settings = Settings {
        bundle: bundle.config.name.clone(),
        bundle_dir: bundle.dir.display().to_string(),
        split: data.split.name().to_owned(),
        data: data.source.clone(),
        seed: options.seed,
        limit: options.limit,
        goal_cells: goal.cells,
        goal_samples: options.goal_samples,
        mmod_prompts: options.mmod_prompts,
        mmod_samples: options.mmod_samples,
        diversity_pairs: options.diversity_pairs,
        batch: options.batch,
        synonyms: bundle.synonyms.len(),
        known_words: bundle.synonyms.known_word_count(),
        split_clauses: bundle.config.motion.split_clauses,
        sampling: format!(
            "motions: {}{}; captions: greedy",
            describe_sampling(&options.sampling),
            match options.best_of {
                1 => String::new(),
                n => format!(", best of {n} (text to robot and text to human)"),
            }
        ),
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok(EvalReport {
        settings,
        classifier: ClassifierReport {
            train_examples: classifier.train_examples,
            train_accuracy: Some(100.0 * classifier.train_accuracy),
            input_dim: classifier::FEATURE_DIM,
            feature_dim: options.classifier.embedding.max(1),
            classes: ActionKind::ALL.iter().map(|k| k.label()).collect(),
        },
        text_to_robot,
        gait,
        goal,
        text_to_human,
        qa,
        caption_human,
        caption_robot,
        human_vqvae,
    })
}

/// The split an evaluation may run on: held-out test or in-distribution validation data.
pub fn parse_split(name: &str) -> Result<Split, EvalError> {
    match name {
        "test" => Ok(Split::Test),
        "val" => Ok(Split::Val),
        other => Err(EvalError::Invalid(format!(
            "--split must be test or val (evaluation never runs on training data), got {other:?}"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::DatasetSize;
    use motionglot_core::model::presets::{random_bundle, Preset};

    #[test]
    fn a_tiny_random_bundle_gets_a_complete_report() {
        let dir = tempfile::tempdir().unwrap();
        let bundle = Arc::new(
            random_bundle(Preset::Tiny, 0)
                .unwrap()
                .write(&dir.path().join("tiny"))
                .unwrap(),
        );
        let data = EvalData::generate(3, DatasetSize::Tiny, Split::Test, 16).unwrap();
        let options = EvalOptions {
            limit: Some(4),
            goal_cells: 2,
            goal_samples: 3,
            mmod_prompts: 2,
            mmod_samples: 4,
            classifier: ClassifierConfig {
                epochs: 30,
                ..ClassifierConfig::default()
            },
            ..EvalOptions::default()
        };
        let report = evaluate(&bundle, &data, &options).unwrap();
        assert_eq!(report.text_to_robot.prompts, 4);
        assert_eq!(report.text_to_robot.real_direction_adherence, Some(100.0));
        assert_eq!(
            report.text_to_robot.real_direction_adherence_free_timing,
            Some(100.0)
        );
        let r = &report.text_to_robot;
        assert_eq!(
            r.seen_phrasing.prompts + r.novel_phrasing.prompts,
            r.prompts
        );
        assert!(r.round_trip_direction_adherence.is_some());
        let prompts_by_length: usize = r.by_program_length.iter().map(|l| l.prompts).sum();
        assert_eq!(prompts_by_length, r.prompts);
        assert!(r
            .by_step
            .iter()
            .all(|s| s.steps > 0 && s.direction >= s.passed));
        assert!(report.markdown().contains("## Text → robot: steps"));
        assert_eq!(report.text_to_robot.mmod_prompts, 2);
        assert_eq!(report.goal.samples, report.goal.cells * 3);
        assert!(report.goal.cells >= 1);
        assert_eq!(report.text_to_human.prompts, 4);
        assert_eq!(report.qa.prompts, 4);
        assert_eq!(report.caption_human.samples, 4);
        assert_eq!(report.caption_robot.samples, 4);
        assert!(report.text_to_robot.direction_adherence.is_some());
        assert!(report.text_to_human.real_accuracy.is_some());
        for human in [&report.text_to_human, &report.qa] {
            // Every prompt names at least one action, a composition two.
            let named: usize = human.by_action.iter().map(|a| a.prompts).sum();
            assert!(named >= human.prompts && named <= 2 * human.prompts);
            assert!(human
                .by_action
                .iter()
                .all(|a| (a.prompts > 0) == a.real_accuracy.is_some()));
        }
        assert!(report.markdown().contains("## Human motions: actions"));
        assert!(report.caption_robot.bleu4.is_some());
        let json = serde_json::to_value(&report).unwrap();
        for section in [
            "settings",
            "classifier",
            "text_to_robot",
            "gait",
            "goal",
            "text_to_human",
            "qa",
            "caption_human",
            "caption_robot",
        ] {
            assert!(json[section].is_object(), "{section}");
        }
        let markdown = report.markdown();
        assert!(markdown.contains("| Goal reaching | Success % ↑ |"));
        // Reproducible for a seed.
        let again = evaluate(&bundle, &data, &options).unwrap();
        assert_eq!(
            serde_json::to_value(&again.text_to_robot).unwrap(),
            json["text_to_robot"]
        );
    }

    #[test]
    fn options_and_splits_are_validated() {
        assert!(parse_split("train").is_err());
        assert_eq!(parse_split("val").unwrap(), Split::Val);
        let bad = EvalOptions {
            mmod_samples: 1,
            ..EvalOptions::default()
        };
        assert!(bad.validate().is_err());
        assert!(EvalOptions::default().validate().is_ok());
    }
}
