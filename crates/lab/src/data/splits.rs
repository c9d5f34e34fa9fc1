//! Train / validation / test splits and what the test split holds out.
//!
//! Validation is in-distribution: fresh samples of the same programs, actions, compositions
//! and phrasings as training. Test measures generalisation: every test sample contains at
//! least one element that no training or validation sample contains. Those elements are
//! fixed by the code below (not by the seed), so every dataset built by this crate holds out
//! the same things:
//!
//! - robot: the ordered step transitions of [`HELD_OUT_ROBOT_TRANSITIONS`] (closed under
//!   mirroring, so mirror augmentation never moves one into training), and the test-only
//!   phrasings of [`super::robot_text::held_out_templates`];
//! - human: the ordered action compositions of [`HELD_OUT_HUMAN_PAIRS`], and the test-only
//!   phrasings of [`super::human_text::held_out_templates`];
//! - questions: the test-only situations and question frames of
//!   [`super::questions::held_out_templates`];
//! - words: a quarter of the WordNet and VADER lexicon (verbs, adverbs, directions, mood
//!   words; `split = test` in `crates/lab/data/lexicon/*.tsv`, chosen by a hash of the word
//!   so that a word is test-only in every group and set). Training and validation texts
//!   never use them; test texts may, and the held-out-phrasing half of the test split forces
//!   one into (or another test-only phrasing onto) the first caption. They are listed with
//!   the phrasings above and in `summary.json` under `held_out.lexicon_words`.
//!
//! Half of the test samples of each set carry a held-out combination, the other half a
//! held-out phrasing (first caption) on a combination seen in training; each sample lists
//! what it holds out in its `held_out` field. Goal pairs follow the split of the robot
//! trajectory they come from (so every test goal is on a held-out route), and one goal cell
//! in eight is test-only ([`super::goal::is_held_out_cell`]): no training or validation pair
//! ends there.

use serde::{Deserialize, Serialize};

use super::human_actions::ActionKind;
use super::robot_commands::StepType;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train = 0,
    Val = 1,
    Test = 2,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How many of `total` items each split gets: 80 % / 10 % / 10 %, validation and test
/// rounded up so that small sets still have both.
pub fn split_counts(total: usize) -> [usize; 3] {
    let val = total.div_ceil(10).min(total);
    let test = total.div_ceil(10).min(total - val);
    [total - val - test, val, test]
}

/// Whether a test sample should carry a held-out combination (even indices) or a held-out
/// phrasing (odd indices); alternating keeps the two halves equal at every size.
pub(crate) fn test_holds_combination(index: usize) -> bool {
    index.is_multiple_of(2)
}

/// Consecutive robot steps that only test programs contain. Each pair's mirror image is in
/// the list too.
pub const HELD_OUT_ROBOT_TRANSITIONS: [(StepType, StepType); 12] = [
    (StepType::Backward, StepType::TurnLeft),
    (StepType::Backward, StepType::TurnRight),
    (StepType::SideStepLeft, StepType::Forward),
    (StepType::SideStepRight, StepType::Forward),
    (StepType::SpinLeft, StepType::Backward),
    (StepType::SpinRight, StepType::Backward),
    (StepType::ArcLeft, StepType::Stop),
    (StepType::ArcRight, StepType::Stop),
    (StepType::CircleLeft, StepType::SideStepRight),
    (StepType::CircleRight, StepType::SideStepLeft),
    (StepType::Stop, StepType::TurnAroundLeft),
    (StepType::Stop, StepType::TurnAroundRight),
];

/// Ordered two-action human compositions (first, then second) that only test samples contain.
pub const HELD_OUT_HUMAN_PAIRS: [(ActionKind, ActionKind); 12] = [
    (ActionKind::Wave, ActionKind::Run),
    (ActionKind::Clap, ActionKind::Walk),
    (ActionKind::Squat, ActionKind::Kick),
    (ActionKind::Jump, ActionKind::Bow),
    (ActionKind::TurnAround, ActionKind::Clap),
    (ActionKind::RaiseArms, ActionKind::WalkBackward),
    (ActionKind::Kick, ActionKind::Stretch),
    (ActionKind::WalkCircle, ActionKind::Wave),
    (ActionKind::Bow, ActionKind::SitDown),
    (ActionKind::Run, ActionKind::RaiseArms),
    (ActionKind::Stretch, ActionKind::Jump),
    (ActionKind::WalkBackward, ActionKind::Squat),
];

pub fn is_held_out_transition(from: StepType, to: StepType) -> bool {
    HELD_OUT_ROBOT_TRANSITIONS.contains(&(from, to))
}

pub fn is_held_out_pair(first: ActionKind, second: ActionKind) -> bool {
    HELD_OUT_HUMAN_PAIRS.contains(&(first, second))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_counts_cover_the_total_and_keep_small_sets_evaluable() {
        assert_eq!(split_counts(0), [0, 0, 0]);
        assert_eq!(split_counts(1), [0, 1, 0]);
        assert_eq!(split_counts(10), [8, 1, 1]);
        assert_eq!(split_counts(8000), [6400, 800, 800]);
        for total in 0..200 {
            assert_eq!(split_counts(total).iter().sum::<usize>(), total);
        }
    }

    #[test]
    fn held_out_transitions_are_closed_under_mirroring() {
        for (from, to) in HELD_OUT_ROBOT_TRANSITIONS {
            assert!(is_held_out_transition(from.mirrored(), to.mirrored()));
        }
    }
}
