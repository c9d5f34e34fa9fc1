//! The data an evaluation reads: one held-out split of every set (robot commands, goal pairs,
//! human motions, questions) and the train split of the human sets for the action
//! classifier, either generated in memory by the dataset generator or read from a dataset
//! directory written by `motionglot dataset build`.

use std::path::Path;

use crate::data::{
    generate_human_samples, generate_question_samples, generate_robot_samples, goal_samples,
    load_samples, split_counts, DataError, DatasetSize, GoalSample, HumanSample, QuestionSample,
    RobotSample, Split, ROBOT_AUGMENTATIONS,
};
use motionglot_core::motion::robot::GoalGrid;

/// The seed `motionglot dataset build` uses by default, so that the in-memory sets are the
/// ones a default build writes.
pub const DEFAULT_DATA_SEED: u64 = 2024;

pub struct EvalData {
    /// The split evaluated (test or val).
    pub split: Split,
    /// Where the data came from, for the report.
    pub source: String,
    pub robot: Vec<RobotSample>,
    pub goals: Vec<GoalSample>,
    pub human: Vec<HumanSample>,
    pub questions: Vec<QuestionSample>,
    /// Train-split motions for the action classifier (never evaluated on).
    pub train_human: Vec<HumanSample>,
    pub train_questions: Vec<QuestionSample>,
}

impl EvalData {
    /// The sets a dataset of `size` built with `seed` holds, generated in memory: all of
    /// `split`, and at most `max_train` train samples of the human and question sets each.
    pub fn generate(
        seed: u64,
        size: DatasetSize,
        split: Split,
        max_train: usize,
    ) -> Result<Self, DataError> {
        let counts = size.counts();
        let index = split as usize;
        let robot_groups = split_counts(counts.robot.div_ceil(ROBOT_AUGMENTATIONS))[index];
        let robot = generate_robot_samples(seed, split, robot_groups * ROBOT_AUGMENTATIONS);
        let goals = goal_samples(&robot, &GoalGrid::default(), seed)?;
        let human = generate_human_samples(seed, split, split_counts(counts.human)[index])?;
        let questions =
            generate_question_samples(seed, split, split_counts(counts.questions)[index])?;
        let train = |total: usize| split_counts(total)[Split::Train as usize].min(max_train);
        let train_human = generate_human_samples(seed, Split::Train, train(counts.human))?;
        let train_questions =
            generate_question_samples(seed, Split::Train, train(counts.questions))?;
        let size_name = match size {
            DatasetSize::Tiny => "tiny".to_owned(),
            DatasetSize::Small => "small".to_owned(),
            DatasetSize::Medium => "medium".to_owned(),
            DatasetSize::Full => "full".to_owned(),
            DatasetSize::Custom(c) => format!(
                "custom (robot {}, human {}, questions {})",
                c.robot, c.human, c.questions
            ),
        };
        Ok(Self {
            split,
            source: format!("generated in memory (seed {seed}, size {size_name})"),
            robot,
            goals,
            human,
            questions,
            train_human,
            train_questions,
        })
    }

    /// A dataset directory's `split` and the first `max_train` train samples of its human and
    /// question sets.
    pub fn load(dir: &Path, split: Split, max_train: usize) -> Result<Self, DataError> {
        let mut train_human: Vec<HumanSample> = load_samples(dir, Split::Train)?;
        train_human.truncate(max_train);
        let mut train_questions: Vec<QuestionSample> = load_samples(dir, Split::Train)?;
        train_questions.truncate(max_train);
        Ok(Self {
            split,
            source: dir.display().to_string(),
            robot: load_samples(dir, split)?,
            goals: load_samples(dir, split)?,
            human: load_samples(dir, split)?,
            questions: load_samples(dir, split)?,
            train_human,
            train_questions,
        })
    }
}

/// At most `limit` of `len` indices, evenly spread (all of them without a limit), so that a
/// limited run still covers the whole split rather than its first augmentation groups.
pub fn spread_indices(len: usize, limit: Option<usize>) -> Vec<usize> {
    let take = limit.map_or(len, |l| l.min(len));
    (0..take).map(|i| i * len / take.max(1)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_indices_cover_the_range() {
        assert_eq!(spread_indices(10, Some(3)), vec![0, 3, 6]);
        assert_eq!(spread_indices(3, Some(10)), vec![0, 1, 2]);
        assert_eq!(spread_indices(4, None), vec![0, 1, 2, 3]);
        assert!(spread_indices(0, Some(5)).is_empty());
        assert!(spread_indices(5, Some(0)).is_empty());
    }

    #[test]
    fn generated_and_built_data_agree() {
        let dir = tempfile::tempdir().unwrap();
        let options = crate::data::DatasetOptions {
            seed: 9,
            size: DatasetSize::Tiny,
        };
        crate::data::build_dataset(&options, dir.path(), false).unwrap();
        let built = EvalData::load(dir.path(), Split::Test, 10).unwrap();
        let generated = EvalData::generate(9, DatasetSize::Tiny, Split::Test, 10).unwrap();
        assert_eq!(built.robot, generated.robot);
        assert_eq!(built.goals, generated.goals);
        assert_eq!(built.human, generated.human);
        assert_eq!(built.questions, generated.questions);
        assert_eq!(built.train_human, generated.train_human);
        assert_eq!(built.train_questions.len(), 10);
        assert!(EvalData::load(&dir.path().join("missing"), Split::Test, 1).is_err());
    }
}
