//! Synthetic training data for MotionGlot: robot locomotion from direction commands
//! (QUAD-LOCO-like), goal-reaching pairs, human actions on the HumanML3D skeleton with
//! captions, and situational questions (QUES-CAP-like). Everything is generated
//! deterministically from a seed and labelled as synthetic (see `summary.json`); none of it
//! is recorded data.
//!
//! # Sets
//! - **robot**: programs of one to three steps (walk forward / backward, side-step, turn by
//!   an angle, turn around, spin, arc, circle, stop; with distances, durations, angles,
//!   radii, paces; sentiment words select the gallop gait) rendered by a simulated expert
//!   tele-operator to SE(2) body velocities at 20 fps, 1 to 20 s, padded with standing
//!   frames to whole 4-frame tokens, velocities within [`VelocityLimits::default`]. Each
//!   sampled program yields six samples: as driven and mirrored (left and right swapped in
//!   text and motion), each in real time, slower (x0.8..0.95) and faster (x1.05..1.25, within
//!   the limits). Three paraphrased captions per sample.
//! - **goal**: every robot trajectory, and six stretches of it (prefixes and sub-segments),
//!   that end inside the [`GoalGrid::default`] grid (14 m, 784 cells), paired with the end
//!   cell; one cell in eight is a test-only goal ([`is_held_out_cell`]).
//! - **human**: one or two of 14 actions ([`ActionKind`]) performed on
//!   [`Skeleton::default`], 40 to 196 feature frames (whole tokens), converted with
//!   [`joints_to_features`]; three HumanML3D-style captions each.
//! - **questions**: a situational question per sample, answered by a fresh motion of the
//!   fitting action.
//!
//! # Splits
//! 80 / 10 / 10 % ([`split_counts`]). Validation is in-distribution; every test sample holds
//! something out (a step transition, a composition or a phrasing), as fixed and listed in
//! [`splits`] and in `summary.json` under `held_out`.
//!
//! # Files
//! [`build_dataset`] writes, under its output directory:
//!
//! ```text
//! summary.json                    DatasetSummary (counts, durations, labels, held-out ids)
//! robot/{train,val,test}.jsonl    one RobotSample per line
//! robot/{split}.safetensors       motion  F32 [rows, 3]    (forward m/s, left m/s, yaw rad/s)
//!                                 offsets I64 [samples + 1]
//! goal/{split}.jsonl              one GoalSample per line
//! goal/{split}.safetensors        motion  F32 [rows, 3], offsets I64 [samples + 1]
//! human/{split}.jsonl             one HumanSample per line
//! human/{split}.safetensors       motion  F32 [rows, 263]  (HumanML3D features, unnormalised)
//!                                 offsets I64 [samples + 1]
//! questions/{split}.jsonl         one QuestionSample per line
//! questions/{split}.safetensors   motion  F32 [rows, 263], offsets I64 [samples + 1]
//! ```
//!
//! Line `i` of a JSONL file is sample `i`; its motion is rows `offsets[i] .. offsets[i + 1]`
//! of `motion`, and its `frames` field equals that row count. The JSON records are the serde
//! form of the sample types without their motion field, for example (robot, abridged):
//!
//! ```json
//! {"id":"robot-train-000004-t1m","split":"train","source":4,"mirrored":true,
//!  "time_scale":0.87,"program":{"steps":[{"motion":{"kind":"forward"},
//!  "amount":{"unit":"meters","value":2.0},"pace":"slow"},{"motion":{"kind":"turn",
//!  "side":"left"},"amount":{"unit":"unspecified"},"pace":"normal"}],"gait":"trot"},
//!  "captions":[{"text":"walk forward 2 meters slowly, then turn left",
//!  "templates":["voice.imperative","step.forward.walk","amount.meters","pace.slow.slowly",
//!  "join.then","step.turn.turn","amount.none","pace.normal"]}, ...],
//!  "spans":[{"start":3,"end":120},{"start":124,"end":170}],"held_out":[],"frames":176}
//! ```
//!
//! Human records carry `actions` (for example `{"kind":"wave","side":"right"}`) and their
//! `segments` (feature frames per action); question records carry `question`, `action` and
//! `answer` captions; goal records carry `cell` (row-major, see [`GoalGrid`]), `end` and
//! `robot_id`. Spans and segments are half-open frame ranges. [`load_split`] reads a split
//! back into the same types.
//!
//! [`VelocityLimits::default`]: motionglot_core::motion::robot::VelocityLimits
//! [`GoalGrid::default`]: motionglot_core::motion::robot::GoalGrid
//! [`GoalGrid`]: motionglot_core::motion::robot::GoalGrid
//! [`Skeleton::default`]: motionglot_core::motion::human::Skeleton
//! [`joints_to_features`]: motionglot_core::motion::human::joints_to_features

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use motionglot_core::motion::human::HumanMotionError;
use motionglot_core::motion::robot::{GoalGrid, RobotMotionError};

mod body;
mod curves;
pub mod files;
mod gait;
pub mod goal;
pub mod human_actions;
pub mod human_set;
pub mod human_text;
mod lexicon;
mod parallel;
pub mod questions;
mod rng;
pub mod robot_commands;
pub mod robot_render;
pub mod robot_set;
pub mod robot_text;
pub mod splits;
pub mod summary;
mod text;
pub mod thesaurus;

pub use files::{load_samples, load_split, write_records, LoadedSplit, SetKind, StoredSample};
pub use goal::{goal_samples, is_held_out_cell, GoalSample};
pub use human_actions::{Action, ActionKind};
pub use human_set::{generate_human_samples, HumanSample};
pub use questions::{generate_question_samples, QuestionSample};
pub use robot_commands::{Amount, Gait, RobotProgram, Step, StepMotion, StepType};
pub use robot_set::{generate_robot_samples, RobotSample, ROBOT_AUGMENTATIONS};
pub use splits::{split_counts, Split};
pub use summary::DatasetSummary;

use parallel::parallel_map;

/// How many samples to generate, over all three splits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SetCounts {
    /// Robot samples, rounded up to whole augmentation groups of [`ROBOT_AUGMENTATIONS`].
    pub robot: usize,
    pub human: usize,
    pub questions: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetSize {
    /// For tests: a second or two.
    Tiny,
    /// For quick experiments.
    Small,
    /// The default model's training set: twice the robot programs of `small`, with more
    /// human motions and questions (the weaker tasks), still built in about a minute.
    Medium,
    /// The paper's scale for the robot set (about 48,000 pairs).
    Full,
    Custom(SetCounts),
}

impl DatasetSize {
    pub fn counts(self) -> SetCounts {
        match self {
            DatasetSize::Tiny => SetCounts {
                robot: 120,
                human: 40,
                questions: 40,
            },
            DatasetSize::Small => SetCounts {
                robot: 4_800,
                human: 1_500,
                questions: 700,
            },
            DatasetSize::Medium => SetCounts {
                robot: 9_600,
                human: 4_000,
                questions: 2_000,
            },
            DatasetSize::Full => FULL_COUNTS,
            DatasetSize::Custom(counts) => counts,
        }
    }
}

const FULL_COUNTS: SetCounts = SetCounts {
    robot: 48_000,
    human: 14_616,
    questions: 4_200,
};

impl FromStr for DatasetSize {
    type Err = DataError;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        match name.to_ascii_lowercase().as_str() {
            "tiny" => Ok(DatasetSize::Tiny),
            "small" => Ok(DatasetSize::Small),
            "medium" => Ok(DatasetSize::Medium),
            "full" => Ok(DatasetSize::Full),
            _ => Err(DataError::UnknownSize(name.to_owned())),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct DatasetOptions {
    pub seed: u64,
    pub size: DatasetSize,
}

/// Generates all four sets and writes them under `out` (created if missing; existing files
/// of the same names are replaced). See the module documentation for the layout.
pub fn build_dataset(
    options: &DatasetOptions,
    out: &Path,
    progress: bool,
) -> Result<DatasetSummary, DataError> {
    let counts = options.size.counts();
    let seed = options.seed;
    let robot_groups = split_counts(counts.robot.div_ceil(ROBOT_AUGMENTATIONS));
    let human = split_counts(counts.human);
    let questions = split_counts(counts.questions);
    let work: usize = [robot_groups, human, questions].iter().flatten().sum();
    let bar = progress_bar(progress, work as u64);
    std::fs::create_dir_all(out).map_err(|source| DataError::io(out, source))?;
    let mut sets = SetSummaries::new();
    let grid = GoalGrid::default();
    for (i, split) in Split::ALL.into_iter().enumerate() {
        bar.set_message(format!("robot {split}"));
        let robot: Vec<RobotSample> = parallel_map(robot_groups[i], &bar, |group| {
            Ok(robot_set::robot_group(seed, split, group))
        })?
        .into_iter()
        .flatten()
        .collect();
        files::write_split(out, split, &robot)?;
        let goals = goal_samples(&robot, &grid, seed)?;
        files::write_split(out, split, &goals)?;
        record(
            &mut sets,
            SetKind::Robot,
            split,
            summary::robot_summary(&robot),
        );
        record(
            &mut sets,
            SetKind::Goal,
            split,
            summary::goal_summary(&goals),
        );
    }
    for (i, split) in Split::ALL.into_iter().enumerate() {
        bar.set_message(format!("human {split}"));
        let samples = parallel_map(human[i], &bar, |index| {
            human_set::finish(human_set::performance(seed, split, index)?)
        })?;
        files::write_split(out, split, &samples)?;
        record(
            &mut sets,
            SetKind::Human,
            split,
            summary::human_summary(&samples),
        );
    }
    for (i, split) in Split::ALL.into_iter().enumerate() {
        bar.set_message(format!("questions {split}"));
        let samples = parallel_map(questions[i], &bar, |index| {
            questions::question_sample(seed, split, index)
        })?;
        files::write_split(out, split, &samples)?;
        record(
            &mut sets,
            SetKind::Questions,
            split,
            summary::question_summary(&samples),
        );
    }
    bar.finish_with_message("dataset written");
    let summary = DatasetSummary {
        note: summary::SYNTHETIC_NOTE.to_owned(),
        seed,
        requested: counts,
        sets,
        held_out: summary::HeldOut::current(),
    };
    let path = out.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).map_err(|source| DataError::Json {
        path: path.clone(),
        line: 0,
        source,
    })?;
    std::fs::write(&path, json).map_err(|source| DataError::io(&path, source))?;
    Ok(summary)
}

/// Set name -> split name -> summary.
type SetSummaries = BTreeMap<String, BTreeMap<String, summary::SplitSummary>>;

fn record(sets: &mut SetSummaries, kind: SetKind, split: Split, summary: summary::SplitSummary) {
    sets.entry(kind.dir_name().to_owned())
        .or_default()
        .insert(split.name().to_owned(), summary);
}

fn progress_bar(visible: bool, total: u64) -> ProgressBar {
    if !visible {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template(
        "{msg:>14} [{elapsed_precise}] {wide_bar} {pos}/{len} ({eta} left)",
    ) {
        bar.set_style(style);
    }
    bar
}

/// Captions per motion sample.
pub const CAPTIONS_PER_SAMPLE: usize = 3;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub fn mirrored(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }

    pub fn word(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pace {
    Slow,
    Normal,
    Fast,
}

/// Frames `start..end` of a motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameSpan {
    pub start: usize,
    pub end: usize,
}

/// One text of a sample and the ids of the phrase variants it was written from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Caption {
    pub text: String,
    pub templates: Vec<String>,
}

#[derive(Debug, Error)]
pub enum DataError {
    #[error("human motion: {0}")]
    Human(#[from] HumanMotionError),
    #[error("robot motion: {0}")]
    Robot(#[from] RobotMotionError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}:{line}: {source}", path.display())]
    Json {
        path: PathBuf,
        line: usize,
        source: serde_json::Error,
    },
    #[error("{}: {source}", path.display())]
    Tensor {
        path: PathBuf,
        source: candle_core::Error,
    },
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
    #[error("unknown dataset size {0:?} (expected tiny, small, medium or full)")]
    UnknownSize(String),
    #[error("no timing of [{0}] fits in 9.8 s")]
    Unfit(String),
    #[error("a generator thread stopped unexpectedly")]
    Worker,
}

impl DataError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        DataError::Io {
            path: path.to_owned(),
            source,
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use super::*;
    use crate::data::splits::{HELD_OUT_HUMAN_PAIRS, HELD_OUT_ROBOT_TRANSITIONS};

    fn is_held_out_template(held: &[&str], captions: &[Caption]) -> bool {
        captions
            .iter()
            .flat_map(|c| &c.templates)
            .any(|id| held.contains(&id.as_str()))
    }

    #[test]
    fn robot_splits_are_disjoint_in_transitions_and_phrasings() {
        let held = robot_text::held_out_templates();
        let mut test_transitions = BTreeSet::new();
        for split in Split::ALL {
            for sample in generate_robot_samples(17, split, 240) {
                let transitions: Vec<_> = sample
                    .program
                    .step_types()
                    .windows(2)
                    .map(|w| (w[0], w[1]))
                    .filter(|pair| HELD_OUT_ROBOT_TRANSITIONS.contains(pair))
                    .collect();
                let novel_text = is_held_out_template(&held, &sample.captions);
                if split == Split::Test {
                    assert!(!transitions.is_empty() || novel_text, "{}", sample.id);
                    assert!(!sample.held_out.is_empty());
                    test_transitions.extend(transitions);
                } else {
                    assert!(transitions.is_empty() && !novel_text, "{}", sample.id);
                    assert!(sample.held_out.is_empty());
                }
            }
        }
        assert!(
            test_transitions.len() >= 6,
            "test covers {test_transitions:?}"
        );
    }

    #[test]
    fn human_and_question_splits_are_disjoint_in_compositions_and_phrasings() {
        let held = human_text::held_out_templates();
        let mut test_pairs = BTreeSet::new();
        for split in Split::ALL {
            for sample in generate_human_samples(17, split, 24).unwrap() {
                let pair = match sample.actions.as_slice() {
                    [a, b] => Some((a.kind(), b.kind())),
                    _ => None,
                };
                let held_pair = pair.filter(|p| HELD_OUT_HUMAN_PAIRS.contains(p));
                let novel_text = is_held_out_template(&held, &sample.captions);
                if split == Split::Test {
                    assert!(held_pair.is_some() || novel_text, "{}", sample.id);
                    test_pairs.extend(held_pair);
                } else {
                    assert!(held_pair.is_none() && !novel_text, "{}", sample.id);
                    assert!(sample.held_out.is_empty());
                }
            }
        }
        assert!(test_pairs.len() >= 4, "test covers {test_pairs:?}");
        let held = questions::held_out_templates();
        let mut train_questions = BTreeSet::new();
        for split in Split::ALL {
            for sample in generate_question_samples(17, split, 28).unwrap() {
                let novel = sample.templates.iter().any(|t| held.contains(&t.as_str()));
                assert_eq!(novel, split == Split::Test, "{}", sample.id);
                if split == Split::Test {
                    assert!(!train_questions.contains(&sample.question));
                } else {
                    train_questions.insert(sample.question);
                }
            }
        }
    }

    #[test]
    fn tiny_build_writes_readable_deterministic_files() {
        let options = DatasetOptions {
            seed: 5,
            size: DatasetSize::Tiny,
        };
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let summary = build_dataset(&options, a.path(), false).unwrap();
        assert_eq!(build_dataset(&options, b.path(), false).unwrap(), summary);
        assert!(summary.note.starts_with("Synthetic data"));
        for kind in SetKind::ALL {
            for split in Split::ALL {
                let (records, motions) = files::split_paths(a.path(), kind, split);
                for path in [&records, &motions] {
                    let twin = b.path().join(path.strip_prefix(a.path()).unwrap());
                    assert_eq!(std::fs::read(path).unwrap(), std::fs::read(twin).unwrap());
                }
                let loaded = load_split(a.path(), kind, split).unwrap();
                let expected = summary.sets[kind.dir_name()][split.name()].samples;
                assert_eq!(loaded.len(), expected, "{kind:?} {split}");
                assert!(expected > 0, "{kind:?} {split} is empty");
            }
        }
        let train = load_samples::<RobotSample>(a.path(), Split::Train).unwrap();
        assert_eq!(train, generate_robot_samples(5, Split::Train, train.len()));
        let human = load_samples::<HumanSample>(a.path(), Split::Val).unwrap();
        assert_eq!(
            human,
            generate_human_samples(5, Split::Val, human.len()).unwrap()
        );
        let written: DatasetSummary =
            serde_json::from_str(&std::fs::read_to_string(a.path().join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(written, summary);
    }

    #[test]
    fn sizes_parse_from_names() {
        assert_eq!("tiny".parse::<DatasetSize>().unwrap(), DatasetSize::Tiny);
        assert_eq!(
            "Full".parse::<DatasetSize>().unwrap().counts().robot,
            48_000
        );
        assert!(matches!(
            "huge".parse::<DatasetSize>(),
            Err(DataError::UnknownSize(_))
        ));
    }
}
