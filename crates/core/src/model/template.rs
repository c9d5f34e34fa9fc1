//! The instruction template of the six tasks: building prompts, the tokens that are legal at
//! each step of an answer, and parsing generated ids back into motion codes or text.
//!
//! Canonical sequence (spec/model.md §3): `<prefix><input><eop><task start>[<gait>]<output><task end>`.

use serde::{Deserialize, Serialize};

use super::tokenizer::{TextCodec, TokenizerError};
use super::vocabulary::{TokenRange, VocabLayout};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// Text to robot motion (with a gait chosen from the phrasing).
    Robot,
    /// Text to human motion.
    Human,
    /// Goal cell to robot motion.
    Goal,
    /// A situational question answered with human motion.
    Answer,
    /// Human motion to text.
    CaptionHuman,
    /// Robot motion to text.
    CaptionRobot,
}

impl Task {
    pub const ALL: [Task; 6] = [
        Task::Robot,
        Task::Human,
        Task::Goal,
        Task::Answer,
        Task::CaptionHuman,
        Task::CaptionRobot,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Task::Robot => "robot",
            Task::Human => "human",
            Task::Goal => "goal",
            Task::Answer => "answer",
            Task::CaptionHuman => "caption-human",
            Task::CaptionRobot => "caption-robot",
        }
    }

    pub fn output(self) -> OutputKind {
        match self {
            Task::Robot | Task::Goal => OutputKind::RobotMotion,
            Task::Human | Task::Answer => OutputKind::HumanMotion,
            Task::CaptionHuman | Task::CaptionRobot => OutputKind::Text,
        }
    }
}

impl std::str::FromStr for Task {
    type Err = TemplateError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| TemplateError::UnknownTask(s.to_string()))
    }
}

impl std::fmt::Display for Task {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OutputKind {
    RobotMotion,
    HumanMotion,
    Text,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Gait {
    Trot,
    Gallop,
}

impl Gait {
    pub fn name(self) -> &'static str {
        match self {
            Gait::Trot => "trot",
            Gait::Gallop => "gallop",
        }
    }
}

impl std::str::FromStr for Gait {
    type Err = TemplateError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "trot" => Ok(Gait::Trot),
            "gallop" => Ok(Gait::Gallop),
            other => Err(TemplateError::UnknownGait(other.to_string())),
        }
    }
}

/// The text that starts each task's prompt (a bundle may use other strings).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TaskPrefixes {
    pub robot: String,
    pub human: String,
    pub goal: String,
    pub answer: String,
    pub caption_human: String,
    pub caption_robot: String,
}

impl Default for TaskPrefixes {
    /// The paper's prefixes; robot captioning has none in the paper, so it shares human
    /// captioning's (inferred).
    fn default() -> Self {
        Self {
            robot: "give robot motion: ".into(),
            human: "give human motion: ".into(),
            goal: "reach goal: ".into(),
            answer: "give human motion: ".into(),
            caption_human: "give text description: ".into(),
            caption_robot: "give text description: ".into(),
        }
    }
}

impl TaskPrefixes {
    pub fn get(&self, task: Task) -> &str {
        match task {
            Task::Robot => &self.robot,
            Task::Human => &self.human,
            Task::Goal => &self.goal,
            Task::Answer => &self.answer,
            Task::CaptionHuman => &self.caption_human,
            Task::CaptionRobot => &self.caption_robot,
        }
    }
}

/// What a task is asked about.
#[derive(Debug, Clone, PartialEq)]
pub enum TaskInput {
    Text(String),
    HumanCodes(Vec<u32>),
    RobotCodes(Vec<u32>),
    GoalCell(u32),
}

#[derive(Debug, thiserror::Error)]
pub enum TemplateError {
    #[error("unknown task {0:?} (expected one of robot, human, goal, answer, caption-human, caption-robot)")]
    UnknownTask(String),
    #[error("unknown gait {0:?} (expected trot or gallop)")]
    UnknownGait(String),
    #[error("task {task} takes {expected}, got {got}")]
    WrongInput {
        task: Task,
        expected: &'static str,
        got: &'static str,
    },
    #[error("{what} code {code} is out of range (the vocabulary has {count})")]
    CodeOutOfRange {
        what: &'static str,
        code: u32,
        count: u32,
    },
    #[error("the input is empty")]
    EmptyInput,
    #[error("a gait can only be forced for the robot task")]
    GaitNotApplicable,
    #[error(transparent)]
    Tokenizer(#[from] TokenizerError),
}

/// What went wrong in a generated answer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OutputError {
    #[error("token {id} at position {position} is not allowed in {expected}")]
    ForeignToken {
        position: usize,
        id: u32,
        expected: &'static str,
    },
    #[error("the answer has no end token")]
    MissingEnd,
    #[error("the answer is empty")]
    Empty,
}

/// A parsed answer.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    Motion { gait: Option<Gait>, codes: Vec<u32> },
    Text(String),
}

/// Which ids may come next: the engine masks everything else (and computes logits for these
/// rows only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Phase {
    /// Text-to-robot answers open with a gait token.
    Gait,
    /// The first output token: content only, so an answer is never empty.
    First,
    /// Content or the task's end token.
    Rest,
}

#[derive(Debug, Clone)]
pub struct Template {
    pub layout: VocabLayout,
    pub prefixes: TaskPrefixes,
}

impl Template {
    pub fn new(layout: VocabLayout, prefixes: TaskPrefixes) -> Self {
        Self { layout, prefixes }
    }

    pub fn start_token(&self, task: Task) -> u32 {
        let c = &self.layout.control;
        match task {
            Task::Robot => c.tor.id,
            Task::Human | Task::Answer => c.toh.id,
            Task::Goal => c.tog.id,
            Task::CaptionHuman => c.mtt.id,
            Task::CaptionRobot => c.rmtt.id,
        }
    }

    pub fn end_token(&self, task: Task) -> u32 {
        let c = &self.layout.control;
        match task {
            Task::Robot => c.eog_ttrm.id,
            Task::Human | Task::Answer => c.eog_tthm.id,
            Task::Goal => c.eog_rmg.id,
            Task::CaptionHuman => c.eog_hmtt.id,
            Task::CaptionRobot => c.eog_rmtt.id,
        }
    }

    pub fn gait_token(&self, gait: Gait) -> u32 {
        match gait {
            Gait::Trot => self.layout.control.trott.id,
            Gait::Gallop => self.layout.control.gallop.id,
        }
    }

    pub fn gait_of(&self, id: u32) -> Option<Gait> {
        [Gait::Trot, Gait::Gallop]
            .into_iter()
            .find(|&g| self.gait_token(g) == id)
    }

    pub fn content_range(&self, task: Task) -> &TokenRange {
        match task.output() {
            OutputKind::RobotMotion => &self.layout.robot_motion,
            OutputKind::HumanMotion => &self.layout.human_motion,
            OutputKind::Text => &self.layout.text,
        }
    }

    /// The prompt ids: prefix and input, `<eop>`, the task start token and, when forced, the
    /// gait token (so the model continues with motion in that gait).
    pub fn prompt(
        &self,
        codec: &TextCodec,
        task: Task,
        input: &TaskInput,
        gait: Option<Gait>,
    ) -> Result<Vec<u32>, TemplateError> {
        if gait.is_some() && task != Task::Robot {
            return Err(TemplateError::GaitNotApplicable);
        }
        let prefix = self.prefixes.get(task);
        let mut ids = match (task, input) {
            (Task::Robot | Task::Human | Task::Answer, TaskInput::Text(text)) => {
                if text.trim().is_empty() {
                    return Err(TemplateError::EmptyInput);
                }
                codec.encode(&format!("{prefix}{text}"))?
            }
            (Task::CaptionHuman, TaskInput::HumanCodes(codes)) => self.with_codes(
                codec,
                prefix,
                &self.layout.human_motion,
                "human motion",
                codes,
            )?,
            (Task::CaptionRobot, TaskInput::RobotCodes(codes)) => self.with_codes(
                codec,
                prefix,
                &self.layout.robot_motion,
                "robot motion",
                codes,
            )?,
            (Task::Goal, TaskInput::GoalCell(cell)) => {
                self.with_codes(codec, prefix, &self.layout.goal, "goal cell", &[*cell])?
            }
            (task, input) => {
                return Err(TemplateError::WrongInput {
                    task,
                    expected: expected_input(task),
                    got: input_name(input),
                })
            }
        };
        ids.push(self.layout.control.eop.id);
        ids.push(self.start_token(task));
        if let Some(g) = gait {
            ids.push(self.gait_token(g));
        }
        Ok(ids)
    }

    fn with_codes(
        &self,
        codec: &TextCodec,
        prefix: &str,
        range: &TokenRange,
        what: &'static str,
        codes: &[u32],
    ) -> Result<Vec<u32>, TemplateError> {
        if codes.is_empty() {
            return Err(TemplateError::EmptyInput);
        }
        let mut ids = codec.encode(prefix)?;
        for &code in codes {
            ids.push(range.id(code).ok_or(TemplateError::CodeOutOfRange {
                what,
                code,
                count: range.count,
            })?);
        }
        Ok(ids)
    }

    /// The phase of decoding after `generated` answer tokens (`gait_forced`: the prompt already
    /// ends with a gait token).
    pub fn phase(&self, task: Task, gait_forced: bool, generated: &[u32]) -> Phase {
        let needs_gait = task == Task::Robot && !gait_forced;
        match (needs_gait, generated.len()) {
            (true, 0) => Phase::Gait,
            (true, 1) | (false, 0) => Phase::First,
            _ => Phase::Rest,
        }
    }

    /// The ids allowed in a phase, ascending.
    pub fn legal_ids(&self, task: Task, phase: Phase) -> Vec<u32> {
        if phase == Phase::Gait {
            let mut ids = vec![self.gait_token(Gait::Trot), self.gait_token(Gait::Gallop)];
            ids.sort_unstable();
            return ids;
        }
        let mut ids: Vec<u32> = self.content_range(task).ids().collect();
        if phase == Phase::Rest {
            ids.push(self.end_token(task));
        }
        ids
    }

    /// Parses a generated answer (the ids after the prompt). With `require_end`, an answer cut
    /// off by a length limit is an error; without, it is accepted as it stands.
    pub fn parse(
        &self,
        codec: &TextCodec,
        task: Task,
        generated: &[u32],
        require_end: bool,
    ) -> Result<Answer, OutputError> {
        let end = self.end_token(task);
        let eot = self.layout.end_of_text.id;
        let stop = generated.iter().position(|&id| id == end || id == eot);
        if stop.is_none() && require_end {
            return Err(OutputError::MissingEnd);
        }
        let body = &generated[..stop.unwrap_or(generated.len())];
        match task.output() {
            OutputKind::Text => {
                let expected = "text";
                if let Some(position) = body.iter().position(|&id| !self.layout.is_text(id)) {
                    return Err(OutputError::ForeignToken {
                        position,
                        id: body[position],
                        expected,
                    });
                }
                if body.is_empty() {
                    return Err(OutputError::Empty);
                }
                let text = codec.decode(body).map_err(|_| OutputError::Empty)?;
                Ok(Answer::Text(text.trim().to_string()))
            }
            kind => self.parse_motion(kind, body),
        }
    }

    fn parse_motion(&self, kind: OutputKind, body: &[u32]) -> Result<Answer, OutputError> {
        let (range, expected) = match kind {
            OutputKind::RobotMotion => (&self.layout.robot_motion, "a robot motion"),
            _ => (&self.layout.human_motion, "a human motion"),
        };
        let gait = body.first().and_then(|&id| self.gait_of(id));
        let skip = usize::from(gait.is_some());
        let mut codes = Vec::with_capacity(body.len());
        for (position, &id) in body.iter().enumerate().skip(skip) {
            match range.code(id) {
                Some(code) => codes.push(code),
                None => {
                    return Err(OutputError::ForeignToken {
                        position,
                        id,
                        expected,
                    })
                }
            }
        }
        if codes.is_empty() {
            return Err(OutputError::Empty);
        }
        Ok(Answer::Motion { gait, codes })
    }
}

fn expected_input(task: Task) -> &'static str {
    match task {
        Task::Robot | Task::Human | Task::Answer => "text",
        Task::CaptionHuman => "human motion codes",
        Task::CaptionRobot => "robot motion codes",
        Task::Goal => "a goal cell",
    }
}

fn input_name(input: &TaskInput) -> &'static str {
    match input {
        TaskInput::Text(_) => "text",
        TaskInput::HumanCodes(_) => "human motion codes",
        TaskInput::RobotCodes(_) => "robot motion codes",
        TaskInput::GoalCell(_) => "a goal cell",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::tokenizer::{extend_with_motion_tokens, gpt2};

    fn published() -> (Template, TextCodec) {
        let layout = VocabLayout::published();
        let codec =
            TextCodec::new(extend_with_motion_tokens(gpt2().unwrap(), &layout).unwrap()).unwrap();
        (Template::new(layout, TaskPrefixes::default()), codec)
    }

    #[test]
    fn prompts_follow_the_template() {
        let (t, codec) = published();
        let robot = t
            .prompt(
                &codec,
                Task::Robot,
                &TaskInput::Text("a robot walks forward".into()),
                None,
            )
            .unwrap();
        let text = codec
            .encode("give robot motion: a robot walks forward")
            .unwrap();
        assert_eq!(&robot[..text.len()], text.as_slice());
        assert_eq!(&robot[text.len()..], &[51681, 51683]);

        let gallop = t
            .prompt(
                &codec,
                Task::Robot,
                &TaskInput::Text("run".into()),
                Some(Gait::Gallop),
            )
            .unwrap();
        assert_eq!(gallop.last(), Some(&51688));

        let goal = t
            .prompt(&codec, Task::Goal, &TaskInput::GoalCell(5), None)
            .unwrap();
        let prefix = codec.encode("reach goal: ").unwrap();
        assert_eq!(&goal[prefix.len()..], &[50897 + 5, 51681, 51684]);

        let caption = t
            .prompt(
                &codec,
                Task::CaptionRobot,
                &TaskInput::RobotCodes(vec![0, 127]),
                None,
            )
            .unwrap();
        assert!(caption.ends_with(&[50769, 50896, 51681, 51686]));

        let human = t
            .prompt(
                &codec,
                Task::CaptionHuman,
                &TaskInput::HumanCodes(vec![511]),
                None,
            )
            .unwrap();
        assert!(human.ends_with(&[50768, 51681, 51685]));
    }

    #[test]
    fn bad_inputs_are_errors() {
        let (t, codec) = published();
        let too_big = TaskInput::RobotCodes(vec![128]);
        assert!(matches!(
            t.prompt(&codec, Task::CaptionRobot, &too_big, None),
            Err(TemplateError::CodeOutOfRange { code: 128, .. })
        ));
        assert!(matches!(
            t.prompt(&codec, Task::Goal, &TaskInput::GoalCell(784), None),
            Err(TemplateError::CodeOutOfRange { .. })
        ));
        assert!(matches!(
            t.prompt(&codec, Task::Human, &TaskInput::GoalCell(1), None),
            Err(TemplateError::WrongInput { .. })
        ));
        assert!(matches!(
            t.prompt(&codec, Task::Human, &TaskInput::Text("  ".into()), None),
            Err(TemplateError::EmptyInput)
        ));
        assert!(matches!(
            t.prompt(
                &codec,
                Task::Human,
                &TaskInput::Text("x".into()),
                Some(Gait::Trot)
            ),
            Err(TemplateError::GaitNotApplicable)
        ));
        assert!("dance".parse::<Task>().is_err());
        assert!("walk".parse::<Gait>().is_err());
    }

    #[test]
    fn parsing_reads_motion_and_reports_malformed_output() {
        let (t, codec) = published();
        let ok = [51688, 50769 + 3, 50769 + 9, 51690];
        assert_eq!(
            t.parse(&codec, Task::Robot, &ok, true).unwrap(),
            Answer::Motion {
                gait: Some(Gait::Gallop),
                codes: vec![3, 9]
            }
        );
        let robot_in_human = [50257, 50769 + 1, 51689];
        assert_eq!(
            t.parse(&codec, Task::Human, &robot_in_human, true),
            Err(OutputError::ForeignToken {
                position: 1,
                id: 50770,
                expected: "a human motion"
            })
        );
        assert_eq!(
            t.parse(&codec, Task::Human, &[50257, 50258], true),
            Err(OutputError::MissingEnd)
        );
        assert_eq!(
            t.parse(&codec, Task::Human, &[50257, 50258], false)
                .unwrap(),
            Answer::Motion {
                gait: None,
                codes: vec![0, 1]
            }
        );
        assert_eq!(
            t.parse(&codec, Task::Goal, &[51693], true),
            Err(OutputError::Empty)
        );
        let mut caption = codec.encode(" a robot turns left").unwrap();
        caption.push(51692);
        assert_eq!(
            t.parse(&codec, Task::CaptionRobot, &caption, true).unwrap(),
            Answer::Text("a robot turns left".into())
        );
    }

    #[test]
    fn legal_ids_follow_the_phase() {
        let (t, _) = published();
        assert_eq!(t.phase(Task::Robot, false, &[]), Phase::Gait);
        assert_eq!(t.legal_ids(Task::Robot, Phase::Gait), vec![51687, 51688]);
        assert_eq!(t.phase(Task::Robot, true, &[]), Phase::First);
        assert_eq!(t.phase(Task::Robot, false, &[51687]), Phase::First);
        let first = t.legal_ids(Task::Robot, Phase::First);
        assert_eq!(first.len(), 128);
        let rest = t.legal_ids(Task::Goal, Phase::Rest);
        assert_eq!(rest.len(), 129);
        assert_eq!(rest.last(), Some(&51693));
        assert_eq!(t.legal_ids(Task::CaptionHuman, Phase::Rest).len(), 50257);
    }
}
