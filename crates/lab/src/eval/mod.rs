//! `motionglot eval`: measures a bundle on held-out synthetic data with the paper's kind of
//! metrics (spec/model.md §7), every task run through the serving engine in batches.
//!
//! What each task measures (details in the submodules):
//!
//! - **text → robot**: one sample per prompt (the sample's first caption; motions are sampled
//!   with [`EvalOptions::sampling`], by default the service's top-k 50).
//!   Direction adherence ([`robot_checks`]: on the reference's step spans, and with free
//!   timing); back-translation BLEU@1/@4 and ROUGE-L: the
//!   generated motion captioned by the bundle itself (robot captioning, greedy) against all of
//!   the prompt's captions; Diversity of the [`robot_checks::robot_features`] summaries,
//!   standardised by the real prompts' trajectories, for generated and real motions; MMod
//!   over `mmod_samples` samples of each of the first `mmod_prompts` prompts.
//! - **sentiment → gait**: the gait token of those samples against the program's gait
//!   (sentiment words select gallop): accuracy, gallop precision and recall.
//! - **goal reaching**: `goal_cells` distinct cells drawn (seeded) from the split's goal pairs,
//!   `goal_samples` samples each; success = the integrated path ends inside the cell (the
//!   bundle's goal grid); Diversity and per-cell MMod of the robot summaries.
//! - **text → human** and **Q&A**: one sample per prompt (caption or question); the action
//!   classifier ([`classifier`], trained on the train split only) scores whether it performs
//!   the prompt's action(s) (top-m set rule for compositions); FID, Diversity and MMod on its
//!   penultimate features, against the prompts' real motions.
//! - **human / robot captioning**: the real motion of each prompt, encoded by the bundle's
//!   VQ-VAE, captioned greedily; corpus BLEU@1/@4 and mean ROUGE-L against its captions
//!   ([`metrics`]).
//!
//! Failed samples (malformed answers, decoder errors) count as misses in every rate and as
//! empty captions in the translation scores; the distance metrics use the samples that exist.

pub mod classifier;
pub mod data;
pub mod metrics;
pub mod report;
pub mod robot_checks;
pub mod runner;

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::Instant;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::data::{ActionKind, DataError, Split};
use motionglot_core::engine::batcher::Engine;
use motionglot_core::engine::request::MotionInput;
use motionglot_core::engine::sampling::{sample_seed, SamplingParams};
use motionglot_core::model::bundle::ModelBundle;
use motionglot_core::model::template::{Gait, Task};
use motionglot_core::motion::human::{recover_from_ric, Pose};

use classifier::{
    class_index, joint_features, set_match, ActionClassifier, ClassifierConfig, ClassifierError,
    Example,
};
use data::spread_indices;
pub use data::EvalData;
use metrics::{corpus_bleu, corpus_rouge_l, diversity, fid, mmod, tokenize, Standardizer};
use report::{
    AccuracyGroup, AdherenceGroup, CaptionReport, ClassifierReport, EvalReport, GaitReport,
    GoalReport, HumanReport, Settings, TextToRobotReport,
};
use robot_checks::{check_program, follows_in_some_timing, robot_features};
use runner::{run_jobs, Job, Outcome, Prompt, Sample};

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

/// Whether a text built from `templates` uses one of the split's test-only phrasings.
fn uses_held_out_phrasing(templates: &[String], held_out: &[&str]) -> bool {
    templates.iter().any(|t| held_out.contains(&t.as_str()))
}

fn percent(hits: usize, total: usize) -> Option<f64> {
    (total > 0).then(|| 100.0 * hits as f64 / total as f64)
}

fn scaled(value: Option<f64>) -> Option<f64> {
    value.map(|v| 100.0 * v)
}

fn gait_of(gait: crate::data::Gait) -> Gait {
    match gait {
        crate::data::Gait::Trot => Gait::Trot,
        crate::data::Gait::Gallop => Gait::Gallop,
    }
}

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
    let classifier = train_classifier(data, &options.classifier)?;
    let (text_to_robot, gait) = text_to_robot(&cx, data);
    let goal = goal_reaching(&cx, data);
    let human_held_out = crate::data::human_text::held_out_templates();
    let human_prompts: Vec<HumanPrompt> = spread_indices(data.human.len(), options.limit)
        .into_iter()
        .map(|i| {
            let s = &data.human[i];
            let caption = s.captions.first();
            HumanPrompt {
                text: caption.map(|c| c.text.clone()).unwrap_or_default(),
                novel_phrasing: caption
                    .is_some_and(|c| uses_held_out_phrasing(&c.templates, &human_held_out)),
                labels: s.actions.iter().map(|a| class_index(a.kind())).collect(),
                features: &s.features,
            }
        })
        .collect();
    let text_to_human = human_task(&cx, &classifier, &human_prompts, Task::Human)?;
    let question_held_out = crate::data::questions::held_out_templates();
    let answer_prompts: Vec<HumanPrompt> = spread_indices(data.questions.len(), options.limit)
        .into_iter()
        .map(|i| {
            let s = &data.questions[i];
            HumanPrompt {
                text: s.question.clone(),
                novel_phrasing: uses_held_out_phrasing(&s.templates, &question_held_out),
                labels: vec![class_index(s.action.kind())],
                features: &s.features,
            }
        })
        .collect();
    let qa = human_task(&cx, &classifier, &answer_prompts, Task::Answer)?;
    let caption_human = caption_task(
        &cx,
        Task::CaptionHuman,
        spread_indices(data.human.len(), options.limit)
            .into_iter()
            .map(|i| {
                let s = &data.human[i];
                (
                    MotionInput::HumanFeatures(s.features.clone()),
                    s.captions.iter().map(|c| c.text.clone()).collect(),
                )
            })
            .collect(),
    );
    let caption_robot = caption_task(
        &cx,
        Task::CaptionRobot,
        spread_indices(data.robot.len(), options.limit)
            .into_iter()
            .map(|i| {
                let s = &data.robot[i];
                (
                    MotionInput::RobotVelocities(s.velocities.clone()),
                    s.captions.iter().map(|c| c.text.clone()).collect(),
                )
            })
            .collect(),
    );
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
        sampling: format!(
            "motions: {}; captions: greedy",
            describe_sampling(&options.sampling)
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
    })
}

fn human_joint_features(features: &[f32], fps: f32) -> Option<Vec<f32>> {
    let joints = recover_from_ric(features).ok()?;
    (!joints.is_empty()).then(|| joint_features(&joints, fps))
}

fn train_classifier(
    data: &EvalData,
    config: &ClassifierConfig,
) -> Result<ActionClassifier, EvalError> {
    let fps = motionglot_core::motion::human::FPS;
    let mut examples = Vec::new();
    for s in &data.train_human {
        if let Some(features) = human_joint_features(&s.features, fps) {
            let labels = s.actions.iter().map(|a| class_index(a.kind())).collect();
            examples.push(Example { features, labels });
        }
    }
    for s in &data.train_questions {
        if let Some(features) = human_joint_features(&s.features, fps) {
            let labels = vec![class_index(s.action.kind())];
            examples.push(Example { features, labels });
        }
    }
    if examples.is_empty() {
        return Err(EvalError::Invalid(
            "no train-split human motions to train the action classifier on (see --data and \
             --classifier-samples)"
                .into(),
        ));
    }
    Ok(ActionClassifier::train(&examples, config)?)
}

#[derive(Debug, Clone, Copy, Default)]
struct PhrasingGroup {
    prompts: usize,
    follows: usize,
    follows_free: usize,
}

impl PhrasingGroup {
    fn report(&self) -> AdherenceGroup {
        AdherenceGroup {
            prompts: self.prompts,
            direction_adherence: percent(self.follows, self.prompts),
            direction_adherence_free_timing: percent(self.follows_free, self.prompts),
        }
    }
}

fn mmod_prompt_count(cx: &Context, prompts: usize) -> usize {
    if cx.options.mmod_samples < 2 {
        0
    } else {
        cx.options.mmod_prompts.min(prompts)
    }
}

fn text_to_robot(cx: &Context, data: &EvalData) -> (TextToRobotReport, GaitReport) {
    let prompts: Vec<_> = spread_indices(data.robot.len(), cx.options.limit)
        .into_iter()
        .map(|i| &data.robot[i])
        .collect();
    cx.note(&format!("text to robot: {} prompts", prompts.len()));
    let job = |i: usize, text: &str, samples: usize, phase: Phase| Job {
        task: Task::Robot,
        input: Prompt::Text(text.to_owned()),
        samples,
        seed: phase_seed(cx.options.seed, phase, i),
        sampling: cx.options.sampling,
    };
    let text = |s: &crate::data::RobotSample| {
        s.captions
            .first()
            .map(|c| c.text.clone())
            .unwrap_or_default()
    };
    let jobs: Vec<Job> = prompts
        .iter()
        .enumerate()
        .map(|(i, s)| job(i, &text(s), 1, Phase::Robot))
        .collect();
    let outcomes: Vec<Outcome> = cx
        .run(&jobs, "text to robot")
        .into_iter()
        .map(|mut o| o.pop().unwrap_or_else(|| Err("no sample".into())))
        .collect();
    let novel_templates = crate::data::robot_text::held_out_templates();
    let novel_phrasing = |s: &crate::data::RobotSample| {
        s.captions
            .first()
            .is_some_and(|c| uses_held_out_phrasing(&c.templates, &novel_templates))
    };
    let mut failed = 0;
    let (mut follows, mut real_follows) = (0, 0);
    let (mut follows_free, mut real_follows_free) = (0, 0);
    // [seen phrasings, novel phrasings]: prompts, span-aligned hits, free-timing hits.
    let mut by_phrasing = [PhrasingGroup::default(); 2];
    let frames_per_token = cx.bundle.config.motion.frames_per_token;
    let (mut gait_hits, mut gallop_answers, mut gallop_hits, mut gallop_prompts) = (0, 0, 0, 0);
    let mut generated_features = Vec::new();
    let mut real_features = Vec::new();
    let mut back_jobs = Vec::new();
    let mut back_owner = Vec::new();
    for (i, (prompt, outcome)) in prompts.iter().zip(&outcomes).enumerate() {
        if check_program(
            &prompt.program,
            &prompt.spans,
            prompt.frames,
            &prompt.velocities,
            cx.fps,
        )
        .follows
        {
            real_follows += 1;
        }
        real_follows_free += usize::from(follows_in_some_timing(
            &prompt.program,
            &prompt.velocities,
            cx.fps,
            frames_per_token,
        ));
        real_features.push(robot_features(&prompt.velocities, cx.fps));
        let group = &mut by_phrasing[usize::from(novel_phrasing(prompt))];
        group.prompts += 1;
        let wanted = gait_of(prompt.program.gait);
        gallop_prompts += usize::from(wanted == Gait::Gallop);
        let Ok(Sample::Robot(sample)) = outcome else {
            failed += 1;
            continue;
        };
        let velocities = sample.velocities.clone();
        let check = check_program(
            &prompt.program,
            &prompt.spans,
            prompt.frames,
            &velocities,
            cx.fps,
        );
        let free = follows_in_some_timing(&prompt.program, &velocities, cx.fps, frames_per_token);
        follows += usize::from(check.follows);
        follows_free += usize::from(free);
        group.follows += usize::from(check.follows);
        group.follows_free += usize::from(free);
        gait_hits += usize::from(sample.gait == Some(wanted));
        if sample.gait == Some(Gait::Gallop) {
            gallop_answers += 1;
            gallop_hits += usize::from(wanted == Gait::Gallop);
        }
        generated_features.push(robot_features(&velocities, cx.fps));
        if !sample.tokens.is_empty() {
            back_jobs.push(Job {
                task: Task::CaptionRobot,
                input: Prompt::Motion(MotionInput::RobotCodes(sample.tokens.clone())),
                samples: 1,
                seed: phase_seed(cx.options.seed, Phase::BackTranslation, i),
                sampling: SamplingParams::greedy(),
            });
            back_owner.push(i);
        }
    }
    cx.note(&format!("back-translation: {} captions", back_jobs.len()));
    let mut back_text = vec![String::new(); prompts.len()];
    for (owner, mut out) in back_owner
        .into_iter()
        .zip(cx.run(&back_jobs, "back-translation"))
    {
        if let Some(Ok(Sample::Caption(c))) = out.pop() {
            back_text[owner] = c.text;
        }
    }
    let candidates: Vec<Vec<String>> = back_text.iter().map(|t| tokenize(t)).collect();
    let references: Vec<Vec<Vec<String>>> = prompts
        .iter()
        .map(|p| p.captions.iter().map(|c| tokenize(&c.text)).collect())
        .collect();
    let bleu = corpus_bleu(&candidates, &references);
    let scaler = Standardizer::fit(&real_features);
    let standardise = |f: &[Vec<f64>]| -> Vec<Vec<f64>> {
        scaler
            .as_ref()
            .map(|s| f.iter().map(|v| s.apply(v)).collect())
            .unwrap_or_default()
    };
    let diversity = cx.diversity(&standardise(&generated_features), 1);
    let real_diversity = cx.diversity(&standardise(&real_features), 2);
    let mmod_prompts = mmod_prompt_count(cx, prompts.len());
    cx.note(&format!(
        "text to robot MMod: {mmod_prompts} prompts x {}",
        cx.options.mmod_samples
    ));
    let mmod_jobs: Vec<Job> = prompts[..mmod_prompts]
        .iter()
        .enumerate()
        .map(|(i, s)| job(i, &text(s), cx.options.mmod_samples, Phase::RobotMmod))
        .collect();
    let groups: Vec<Vec<Vec<f64>>> = cx
        .run(&mmod_jobs, "text to robot MMod")
        .into_iter()
        .map(|outs| {
            let features: Vec<Vec<f64>> = outs
                .iter()
                .filter_map(|o| match o {
                    Ok(Sample::Robot(s)) => Some(robot_features(&s.velocities, cx.fps)),
                    _ => None,
                })
                .collect();
            standardise(&features)
        })
        .collect();
    let n = prompts.len();
    let report = TextToRobotReport {
        prompts: n,
        samples: n,
        failed,
        direction_adherence: percent(follows, n),
        real_direction_adherence: percent(real_follows, n),
        direction_adherence_free_timing: percent(follows_free, n),
        seen_phrasing: by_phrasing[0].report(),
        novel_phrasing: by_phrasing[1].report(),
        real_direction_adherence_free_timing: percent(real_follows_free, n),
        back_translation_bleu1: scaled(bleu.map(|b| b.at(1))),
        back_translation_bleu4: scaled(bleu.map(|b| b.at(4))),
        back_translation_rouge_l: scaled(corpus_rouge_l(&candidates, &references)),
        diversity,
        real_diversity,
        diversity_ratio: match (diversity, real_diversity) {
            (Some(d), Some(r)) if r > 0.0 => Some(d / r),
            _ => None,
        },
        mmod: mmod(&groups),
        mmod_prompts,
        mmod_samples: cx.options.mmod_samples,
    };
    let gait = GaitReport {
        samples: n,
        gallop_prompts,
        accuracy: percent(gait_hits, n),
        gallop_precision: percent(gallop_hits, gallop_answers),
        gallop_recall: percent(gallop_hits, gallop_prompts),
    };
    (report, gait)
}

fn goal_reaching(cx: &Context, data: &EvalData) -> GoalReport {
    let grid = &cx.bundle.config.goal_grid;
    // Cells are re-derived from the end poses with the bundle's grid.
    let goals: Vec<(u32, &crate::data::GoalSample)> = data
        .goals
        .iter()
        .filter_map(|g| grid.cell_of(g.end.x, g.end.y).map(|c| (c, g)))
        .collect();
    let distinct: BTreeSet<u32> = goals.iter().map(|(c, _)| *c).collect();
    let mut cells: Vec<u32> = distinct.into_iter().collect();
    let mut rng = ChaCha8Rng::seed_from_u64(phase_seed(cx.options.seed, Phase::GoalCells, 0));
    cells.shuffle(&mut rng);
    cells.truncate(cx.options.goal_cells);
    let per_cell = if cells.is_empty() {
        0
    } else {
        cx.options.goal_samples
    };
    cx.note(&format!(
        "goal reaching: {} cells x {per_cell}",
        cells.len()
    ));
    let jobs: Vec<Job> = cells
        .iter()
        .enumerate()
        .map(|(i, &cell)| Job {
            task: Task::Goal,
            input: Prompt::GoalCell(cell),
            samples: per_cell,
            seed: phase_seed(cx.options.seed, Phase::Goal, i),
            sampling: cx.options.sampling,
        })
        .collect();
    let results = cx.run(&jobs, "goal reaching");
    let chosen: BTreeSet<u32> = cells.iter().copied().collect();
    let real: Vec<Vec<f64>> = goals
        .iter()
        .filter(|(c, _)| chosen.contains(c))
        .map(|(_, g)| robot_features(&g.velocities, cx.fps))
        .collect();
    let scaler = Standardizer::fit(&real);
    let standardise = |f: &[f64]| scaler.as_ref().map_or_else(|| f.to_vec(), |s| s.apply(f));
    let (mut reached, mut failed, mut total) = (0, 0, 0);
    let mut distances = Vec::new();
    let mut all = Vec::new();
    let mut groups = Vec::new();
    for (&cell, outs) in cells.iter().zip(&results) {
        let centre = grid.cell_center(cell).ok();
        let mut group = Vec::new();
        for out in outs {
            total += 1;
            let Ok(Sample::Robot(s)) = out else {
                failed += 1;
                continue;
            };
            reached += usize::from(s.goal.as_ref().is_some_and(|g| g.reached));
            if let Some((x, y)) = centre {
                let d = f64::from(s.end_pose.x - x).hypot(f64::from(s.end_pose.y - y));
                if d.is_finite() {
                    distances.push(d);
                }
            }
            let f = standardise(&robot_features(&s.velocities, cx.fps));
            all.push(f.clone());
            group.push(f);
        }
        groups.push(group);
    }
    let real: Vec<Vec<f64>> = real.iter().map(|f| standardise(f)).collect();
    GoalReport {
        cells: cells.len(),
        samples_per_cell: per_cell,
        samples: total,
        failed,
        success: percent(reached, total),
        mean_end_distance_m: metrics::mean(&distances),
        diversity: cx.diversity(&all, 3),
        real_diversity: cx.diversity(&real, 4),
        mmod: mmod(&groups),
    }
}

struct HumanPrompt<'a> {
    text: String,
    /// The text uses a test-only phrasing (a synonym never seen in training).
    novel_phrasing: bool,
    labels: Vec<usize>,
    /// The real motion's HumanML3D features.
    features: &'a [f32],
}

fn joints_of(outcome: &Outcome) -> Option<&[Pose]> {
    match outcome {
        Ok(Sample::Human(s)) => Some(&s.joints),
        _ => None,
    }
}

fn human_task(
    cx: &Context,
    classifier: &ActionClassifier,
    prompts: &[HumanPrompt],
    task: Task,
) -> Result<HumanReport, EvalError> {
    let (phase, mmod_phase, label) = if task == Task::Answer {
        (Phase::Answer, Phase::AnswerMmod, "Q&A")
    } else {
        (Phase::Human, Phase::HumanMmod, "text to human")
    };
    cx.note(&format!("{label}: {} prompts", prompts.len()));
    let job = |i: usize, p: &HumanPrompt, samples: usize, phase: Phase| Job {
        task,
        input: Prompt::Text(p.text.clone()),
        samples,
        seed: phase_seed(cx.options.seed, phase, i),
        sampling: cx.options.sampling,
    };
    let jobs: Vec<Job> = prompts
        .iter()
        .enumerate()
        .map(|(i, p)| job(i, p, 1, phase))
        .collect();
    let outcomes: Vec<Outcome> = cx
        .run(&jobs, label)
        .into_iter()
        .map(|mut o| o.pop().unwrap_or_else(|| Err("no sample".into())))
        .collect();
    let fps = cx.fps;
    let generated: Vec<(usize, Vec<f32>)> = outcomes
        .iter()
        .enumerate()
        .filter_map(|(i, o)| joints_of(o).map(|j| (i, joint_features(j, fps))))
        .collect();
    let failed = prompts.len() - generated.len();
    let classified = classifier.classify(generated.iter().map(|(_, f)| f.as_slice()))?;
    let correct: Vec<usize> = generated
        .iter()
        .zip(&classified)
        .filter(|((i, _), c)| set_match(&c.scores, &prompts[*i].labels))
        .map(|((i, _), _)| *i)
        .collect();
    let hits = correct.len();
    let group = |novel: bool| {
        let prompts_in = prompts.iter().filter(|p| p.novel_phrasing == novel).count();
        let hits_in = correct
            .iter()
            .filter(|&&i| prompts[i].novel_phrasing == novel)
            .count();
        AccuracyGroup {
            prompts: prompts_in,
            accuracy: percent(hits_in, prompts_in),
        }
    };
    let real: Vec<(usize, Vec<f32>)> = prompts
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            human_joint_features(p.features, motionglot_core::motion::human::FPS).map(|f| (i, f))
        })
        .collect();
    let real_classified = classifier.classify(real.iter().map(|(_, f)| f.as_slice()))?;
    let real_hits = real
        .iter()
        .zip(&real_classified)
        .filter(|((i, _), c)| set_match(&c.scores, &prompts[*i].labels))
        .count();
    let gen_embeddings: Vec<Vec<f64>> = classified.into_iter().map(|c| c.embedding).collect();
    let real_embeddings: Vec<Vec<f64>> = real_classified.into_iter().map(|c| c.embedding).collect();
    let mmod_prompts = mmod_prompt_count(cx, prompts.len());
    cx.note(&format!(
        "{label} MMod: {mmod_prompts} prompts x {}",
        cx.options.mmod_samples
    ));
    let mmod_jobs: Vec<Job> = prompts[..mmod_prompts]
        .iter()
        .enumerate()
        .map(|(i, p)| job(i, p, cx.options.mmod_samples, mmod_phase))
        .collect();
    let mut groups = Vec::with_capacity(mmod_prompts);
    for outs in cx.run(&mmod_jobs, &format!("{label} MMod")) {
        let features: Vec<Vec<f32>> = outs
            .iter()
            .filter_map(joints_of)
            .map(|j| joint_features(j, fps))
            .collect();
        let classified = classifier.classify(features.iter().map(Vec::as_slice))?;
        groups.push(classified.into_iter().map(|c| c.embedding).collect());
    }
    let salt = if task == Task::Answer { 7 } else { 5 };
    Ok(HumanReport {
        prompts: prompts.len(),
        samples: prompts.len(),
        failed,
        accuracy: percent(hits, prompts.len()),
        seen_phrasing: group(false),
        novel_phrasing: group(true),
        real_accuracy: percent(real_hits, real.len()),
        fid: fid(&gen_embeddings, &real_embeddings),
        diversity: cx.diversity(&gen_embeddings, salt),
        real_diversity: cx.diversity(&real_embeddings, salt + 1),
        mmod: mmod(&groups),
        mmod_prompts,
        mmod_samples: cx.options.mmod_samples,
    })
}

fn caption_task(cx: &Context, task: Task, items: Vec<(MotionInput, Vec<String>)>) -> CaptionReport {
    let phase = if task == Task::CaptionHuman {
        Phase::CaptionHuman
    } else {
        Phase::CaptionRobot
    };
    cx.note(&format!("{task}: {} motions", items.len()));
    let mut jobs = Vec::new();
    let mut owners = Vec::new();
    let mut references = Vec::with_capacity(items.len());
    for (i, (motion, captions)) in items.into_iter().enumerate() {
        references.push(captions.iter().map(|c| tokenize(c)).collect::<Vec<_>>());
        jobs.push(Job {
            task,
            input: Prompt::Motion(motion),
            samples: 1,
            seed: phase_seed(cx.options.seed, phase, i),
            sampling: SamplingParams::greedy(),
        });
        owners.push(i);
    }
    let mut texts = vec![None; references.len()];
    for (owner, mut out) in owners.into_iter().zip(cx.run(&jobs, task.name())) {
        if let Some(Ok(Sample::Caption(c))) = out.pop() {
            texts[owner] = Some(c.text);
        }
    }
    let failed = texts.iter().filter(|t| t.is_none()).count();
    let candidates: Vec<Vec<String>> = texts
        .iter()
        .map(|t| t.as_deref().map(tokenize).unwrap_or_default())
        .collect();
    let bleu = corpus_bleu(&candidates, &references);
    let lengths: Vec<f64> = candidates
        .iter()
        .zip(&texts)
        .filter(|(_, t)| t.is_some())
        .map(|(c, _)| c.len() as f64)
        .collect();
    // References among themselves: the first against the rest.
    let (ref_candidates, ref_rest): (Vec<Vec<String>>, Vec<Vec<Vec<String>>>) = references
        .iter()
        .filter(|r| r.len() >= 2)
        .map(|r| (r[0].clone(), r[1..].to_vec()))
        .unzip();
    let ref_bleu = corpus_bleu(&ref_candidates, &ref_rest);
    CaptionReport {
        samples: references.len(),
        failed,
        bleu1: scaled(bleu.map(|b| b.at(1))),
        bleu4: scaled(bleu.map(|b| b.at(4))),
        rouge_l: scaled(corpus_rouge_l(&candidates, &references)),
        mean_words: metrics::mean(&lengths),
        reference_bleu1: scaled(ref_bleu.map(|b| b.at(1))),
        reference_bleu4: scaled(ref_bleu.map(|b| b.at(4))),
        reference_rouge_l: scaled(corpus_rouge_l(&ref_candidates, &ref_rest)),
    }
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
        assert_eq!(report.text_to_robot.mmod_prompts, 2);
        assert_eq!(report.goal.samples, report.goal.cells * 3);
        assert!(report.goal.cells >= 1);
        assert_eq!(report.text_to_human.prompts, 4);
        assert_eq!(report.qa.prompts, 4);
        assert_eq!(report.caption_human.samples, 4);
        assert_eq!(report.caption_robot.samples, 4);
        assert!(report.text_to_robot.direction_adherence.is_some());
        assert!(report.text_to_human.real_accuracy.is_some());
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
