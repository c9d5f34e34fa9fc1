//! Where each kind of token lives in a bundle's vocabulary.
//!
//! The published MotionGlot layout (51,694 ids) is the reference, but a bundle's config carries
//! its own layout, so a compact text vocabulary uses the same code.

use serde::{Deserialize, Serialize};

/// A contiguous run of ids `start .. start + count`, the token for code `c` being
/// `name_pattern` with `{}` replaced by `c`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TokenRange {
    pub start: u32,
    pub count: u32,
    #[serde(default)]
    pub name_pattern: Option<String>,
}

impl TokenRange {
    pub fn contains(&self, id: u32) -> bool {
        id >= self.start && id < self.end()
    }

    pub fn end(&self) -> u32 {
        self.start + self.count
    }

    /// The code of an id of this range.
    pub fn code(&self, id: u32) -> Option<u32> {
        self.contains(id).then(|| id - self.start)
    }

    /// The id of a code, if the code is in range.
    pub fn id(&self, code: u32) -> Option<u32> {
        (code < self.count).then(|| self.start + code)
    }

    pub fn ids(&self) -> std::ops::Range<u32> {
        self.start..self.end()
    }

    fn name(&self, code: u32) -> Option<String> {
        self.name_pattern
            .as_ref()
            .map(|p| p.replace("{}", &code.to_string()))
    }
}

/// A token known by its name in the tokenizer and its id in the model.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NamedToken {
    pub name: String,
    pub id: u32,
}

/// The 13 control tokens, in the published order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ControlTokens {
    /// End of prompt.
    pub eop: NamedToken,
    /// Task starts: to human, to robot, goal task, human motion to text, robot motion to text.
    pub toh: NamedToken,
    pub tor: NamedToken,
    pub tog: NamedToken,
    pub mtt: NamedToken,
    pub rmtt: NamedToken,
    /// Gaits.
    pub trott: NamedToken,
    pub gallop: NamedToken,
    /// Task ends.
    pub eog_tthm: NamedToken,
    pub eog_ttrm: NamedToken,
    pub eog_hmtt: NamedToken,
    pub eog_rmtt: NamedToken,
    pub eog_rmg: NamedToken,
}

impl ControlTokens {
    /// The published names, numbered consecutively from `first`.
    fn published_from(first: u32) -> Self {
        let names = [
            "<eop>",
            "<toh>",
            "<tor>",
            "<tog>",
            "<mtt>",
            "<rmtt>",
            "<trott>",
            "<gallop>",
            "<eog_tthm>",
            "<eog_ttrm>",
            "<eog_hmtt>",
            "<eog_rmtt>",
            "<eog_rmg>",
        ];
        let t: Vec<NamedToken> = (first..)
            .zip(names)
            .map(|(id, name)| NamedToken {
                name: name.to_string(),
                id,
            })
            .collect();
        let [eop, toh, tor, tog, mtt, rmtt, trott, gallop, eog_tthm, eog_ttrm, eog_hmtt, eog_rmtt, eog_rmg]: [NamedToken; 13] =
            t.try_into().expect("13 names");
        Self {
            eop,
            toh,
            tor,
            tog,
            mtt,
            rmtt,
            trott,
            gallop,
            eog_tthm,
            eog_ttrm,
            eog_hmtt,
            eog_rmtt,
            eog_rmg,
        }
    }

    /// All 13, in the published order.
    pub fn all(&self) -> impl Iterator<Item = &NamedToken> {
        [
            &self.eop,
            &self.toh,
            &self.tor,
            &self.tog,
            &self.mtt,
            &self.rmtt,
            &self.trott,
            &self.gallop,
            &self.eog_tthm,
            &self.eog_ttrm,
            &self.eog_hmtt,
            &self.eog_rmtt,
            &self.eog_rmg,
        ]
        .into_iter()
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct VocabLayout {
    /// Ids of the text BPE (without `<|endoftext|>`).
    pub text: TokenRange,
    /// `<|endoftext|>`: bos = eos = pad.
    pub end_of_text: NamedToken,
    pub human_motion: TokenRange,
    pub robot_motion: TokenRange,
    pub goal: TokenRange,
    pub control: ControlTokens,
    /// Rows of the embedding matrix.
    pub size: u32,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LayoutError {
    #[error("vocabulary layout: {0}")]
    Invalid(String),
}

impl VocabLayout {
    /// The published MotionGlot layout: GPT-2 BPE, 512 human codes, 128 robot codes, 784 goal cells.
    pub fn published() -> Self {
        Self::after_text(50256, 512, 128, 784)
    }

    /// The MotionGlot token structure after a text vocabulary of `text_count` ids: then
    /// `<|endoftext|>`, human, robot and goal tokens, then the control tokens.
    pub fn after_text(text_count: u32, human: u32, robot: u32, goal: u32) -> Self {
        let range = |start: u32, count: u32, pattern: &str| TokenRange {
            start,
            count,
            name_pattern: Some(pattern.to_string()),
        };
        let human_motion = range(text_count + 1, human, "<human_motion_id_{}>");
        let robot_motion = range(human_motion.end(), robot, "<robot_motion_id_{}>");
        let goal = range(robot_motion.end(), goal, "<goal_id_{}>");
        let control = ControlTokens::published_from(goal.end());
        Self {
            text: TokenRange {
                start: 0,
                count: text_count,
                name_pattern: None,
            },
            end_of_text: NamedToken {
                name: super::tokenizer::END_OF_TEXT.to_string(),
                id: text_count,
            },
            human_motion,
            robot_motion,
            goal,
            size: control.eog_rmg.id + 1,
            control,
        }
    }

    /// Names of the motion and goal tokens in id order (what a tokenizer must add).
    pub fn motion_token_names(&self) -> impl Iterator<Item = String> + '_ {
        [&self.human_motion, &self.robot_motion, &self.goal]
            .into_iter()
            .flat_map(|r| (0..r.count).filter_map(move |c| r.name(c)))
    }

    /// Every named token with its id, for checking a tokenizer against the layout.
    pub fn named_ids(&self) -> Vec<(String, u32)> {
        let mut named = vec![(self.end_of_text.name.clone(), self.end_of_text.id)];
        for range in [&self.human_motion, &self.robot_motion, &self.goal] {
            named.extend((0..range.count).filter_map(|c| Some((range.name(c)?, range.start + c))));
        }
        named.extend(self.control.all().map(|t| (t.name.clone(), t.id)));
        named
    }

    /// Ranges must not overlap and every id must lie below `size`.
    pub fn validate(&self) -> Result<(), LayoutError> {
        let mut spans: Vec<(u32, u32, String)> = vec![
            (self.text.start, self.text.end(), "text".into()),
            (
                self.human_motion.start,
                self.human_motion.end(),
                "human_motion".into(),
            ),
            (
                self.robot_motion.start,
                self.robot_motion.end(),
                "robot_motion".into(),
            ),
            (self.goal.start, self.goal.end(), "goal".into()),
            (
                self.end_of_text.id,
                self.end_of_text.id + 1,
                self.end_of_text.name.clone(),
            ),
        ];
        spans.extend(self.control.all().map(|t| (t.id, t.id + 1, t.name.clone())));
        for (start, end, name) in &spans {
            if end > &self.size {
                return Err(LayoutError::Invalid(format!(
                    "{name} reaches id {} but the vocabulary has {} ids",
                    end - 1,
                    self.size
                )));
            }
            if start >= end && name != "text" {
                return Err(LayoutError::Invalid(format!("{name} is empty")));
            }
        }
        spans.sort();
        for pair in spans.windows(2) {
            if pair[0].1 > pair[1].0 {
                return Err(LayoutError::Invalid(format!(
                    "{} and {} overlap",
                    pair[0].2, pair[1].2
                )));
            }
        }
        Ok(())
    }

    pub fn is_text(&self, id: u32) -> bool {
        self.text.contains(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn published_layout_matches_the_spec() {
        let v = VocabLayout::published();
        v.validate().unwrap();
        assert_eq!(v.size, 51694);
        assert_eq!(v.human_motion.start, 50257);
        assert_eq!(v.robot_motion.id(0), Some(50769));
        assert_eq!(v.goal.start, 50897);
        assert_eq!(v.goal.end(), 51681);
        assert_eq!(v.control.eop.id, 51681);
        assert_eq!(v.control.tor.id, 51683);
        assert_eq!(v.control.gallop.id, 51688);
        assert_eq!(v.control.eog_rmg.id, 51693);
        assert_eq!(v.named_ids().len(), 1 + 512 + 128 + 784 + 13);
    }

    #[test]
    fn compact_layout_keeps_the_structure() {
        let v = VocabLayout::after_text(1000, 64, 32, 784);
        v.validate().unwrap();
        assert_eq!(v.end_of_text.id, 1000);
        assert_eq!(v.human_motion.start, 1001);
        assert_eq!(v.size, 1001 + 64 + 32 + 784 + 13);
    }

    #[test]
    fn overlapping_ranges_are_rejected() {
        let mut v = VocabLayout::published();
        v.robot_motion.start -= 1;
        assert!(v.validate().is_err());
        let mut v = VocabLayout::published();
        v.size -= 1;
        assert!(v.validate().is_err());
    }
}
