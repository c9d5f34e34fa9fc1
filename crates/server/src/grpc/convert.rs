//! Protobuf messages to domain requests and engine results to protobuf messages.

use tonic::Status;

use motionglot_core::engine::batcher::Report;
use motionglot_core::engine::output::{CaptionSample, HumanSample, RobotSample};
use motionglot_core::engine::request::{Goal, MotionInput};
use motionglot_core::engine::stepper::FinishReason;
use motionglot_core::model::template::Gait;
use motionglot_core::motion::human::{Pose, FEATURE_DIM};
use motionglot_core::motion::robot::{BodyVelocity, Pose2};

use super::pb;
use crate::frontend::{ClientOptions, Finished};

impl From<Option<pb::GenerationOptions>> for ClientOptions {
    fn from(o: Option<pb::GenerationOptions>) -> Self {
        let o = o.unwrap_or_default();
        ClientOptions {
            n: o.n.map(|n| n as usize),
            seed: o.seed,
            max_tokens: o.max_tokens.map(|n| n as usize),
            min_tokens: o.min_tokens.map(|n| n as usize),
            temperature: o.temperature,
            top_k: o.top_k.map(|k| k as usize),
            top_p: o.top_p,
            greedy: o.greedy,
            best_of: o.best_of.map(|n| n as usize),
            split_clauses: o.split_clauses,
        }
    }
}

pub fn gait_of(g: i32) -> Result<Option<Gait>, Status> {
    match pb::Gait::try_from(g) {
        Ok(pb::Gait::Unspecified) => Ok(None),
        Ok(pb::Gait::Trot) => Ok(Some(Gait::Trot)),
        Ok(pb::Gait::Gallop) => Ok(Some(Gait::Gallop)),
        Err(_) => Err(Status::invalid_argument(format!("unknown gait {g}"))),
    }
}

pub fn gait_pb(g: Option<Gait>) -> i32 {
    match g {
        None => pb::Gait::Unspecified as i32,
        Some(Gait::Trot) => pb::Gait::Trot as i32,
        Some(Gait::Gallop) => pb::Gait::Gallop as i32,
    }
}

pub fn goal(point: pb::GoalPoint) -> Goal {
    Goal::Point {
        x: point.x,
        y: point.y,
    }
}

fn finish_pb(f: FinishReason) -> i32 {
    match f {
        FinishReason::EndToken => pb::FinishReason::EndToken as i32,
        FinishReason::Length => pb::FinishReason::Length as i32,
    }
}

pub fn velocity_pb(v: BodyVelocity) -> pb::Velocity {
    pb::Velocity {
        v_forward: v.forward,
        v_left: v.left,
        yaw_rate: v.yaw_rate,
    }
}

pub fn pose_pb(p: Pose2) -> pb::Pose2D {
    pb::Pose2D {
        x: p.x,
        y: p.y,
        heading: p.heading,
    }
}

fn stats_pb<T>(r: &Report<T>) -> pb::Stats {
    let s = &r.stats;
    pb::Stats {
        prompt_tokens: s.prompt_tokens as u32,
        prompt_truncated: s.prompt_truncated,
        replaced_words: s
            .replaced_words
            .iter()
            .map(|r| pb::ReplacedWord {
                word: r.word.clone(),
                read_as: r.read_as.clone(),
            })
            .collect(),
        generated_tokens: s.generated_tokens as u32,
        best_of: s.best_of as u32,
        clauses: s.clauses.clone(),
        queue_ms: s.queue_ms,
        inference_ms: s.inference_ms,
        total_ms: s.total_ms,
    }
}

fn robot_sample_pb(s: RobotSample) -> pb::RobotSample {
    pb::RobotSample {
        gait: gait_pb(s.gait),
        tokens: s.tokens,
        finish_reason: finish_pb(s.finish_reason),
        fps: s.fps,
        duration_s: s.duration_s,
        velocities: s.velocities.into_iter().map(velocity_pb).collect(),
        path: s.path.into_iter().map(pose_pb).collect(),
        end_pose: Some(pose_pb(s.end_pose)),
        goal: s.goal.map(|g| pb::GoalOutcome {
            cell: g.cell,
            end_cell: g.end_cell,
            reached: g.reached,
        }),
    }
}

fn human_frame_pb(pose: &Pose) -> pb::HumanFrame {
    pb::HumanFrame {
        joints: pose
            .iter()
            .map(|j| pb::Joint {
                x: j[0],
                y: j[1],
                z: j[2],
            })
            .collect(),
    }
}

fn human_sample_pb(s: HumanSample) -> pb::HumanSample {
    pb::HumanSample {
        tokens: s.tokens,
        finish_reason: finish_pb(s.finish_reason),
        fps: s.fps,
        duration_s: s.duration_s,
        frames: s.joints.iter().map(human_frame_pb).collect(),
        features: s
            .features
            .map(|f| f.into_iter().flatten().collect())
            .unwrap_or_default(),
    }
}

fn caption_pb(s: CaptionSample) -> pb::CaptionSample {
    pb::CaptionSample {
        text: s.text,
        finish_reason: finish_pb(s.finish_reason),
    }
}

/// Fills a response message of the shape every unary RPC of a task family shares.
macro_rules! responses {
    ($($sample:ty => $convert:ident: $($message:ident),+;)+) => {$($(
        impl From<Finished<$sample>> for pb::$message {
            fn from(f: Finished<$sample>) -> Self {
                pb::$message {
                    id: f.id,
                    task: f.task.into(),
                    seed: f.seed,
                    stats: Some(stats_pb(&f.report)),
                    samples: f.report.samples.into_iter().map($convert).collect(),
                }
            }
        }
    )+)+};
}

responses! {
    RobotSample => robot_sample_pb: GenerateRobotMotionResponse, ReachGoalResponse;
    HumanSample => human_sample_pb: GenerateHumanMotionResponse, AnswerQuestionResponse;
}

macro_rules! caption_responses {
    ($($message:ident),+) => {$(
        impl From<Finished<CaptionSample>> for pb::$message {
            fn from(f: Finished<CaptionSample>) -> Self {
                pb::$message {
                    id: f.id,
                    task: f.task.into(),
                    seed: f.seed,
                    stats: Some(stats_pb(&f.report)),
                    input_tokens: f.report.input_codes,
                    samples: f.report.samples.into_iter().map(caption_pb).collect(),
                }
            }
        }
    )+};
}

caption_responses!(CaptionHumanMotionResponse, CaptionRobotMotionResponse);

pub fn human_motion(
    motion: Option<pb::caption_human_motion_request::Motion>,
) -> Result<MotionInput, Status> {
    use pb::caption_human_motion_request::Motion;
    Ok(match motion {
        Some(Motion::Joints(frames)) => MotionInput::HumanJoints(
            frames
                .frames
                .into_iter()
                .enumerate()
                .map(|(i, f)| pose(i, f))
                .collect::<Result<_, _>>()?,
        ),
        Some(Motion::Features(f)) => {
            if !f.values.len().is_multiple_of(FEATURE_DIM) {
                return Err(Status::invalid_argument(format!(
                    "features has {} values, not a multiple of {FEATURE_DIM}",
                    f.values.len()
                )));
            }
            MotionInput::HumanFeatures(f.values)
        }
        Some(Motion::Tokens(t)) => MotionInput::HumanCodes(t.tokens),
        None => return Err(Status::invalid_argument("give joints, features or tokens")),
    })
}

fn pose(i: usize, frame: pb::HumanFrame) -> Result<Pose, Status> {
    let joints: Vec<[f32; 3]> = frame.joints.iter().map(|j| [j.x, j.y, j.z]).collect();
    joints.try_into().map_err(|j: Vec<[f32; 3]>| {
        Status::invalid_argument(format!("joints[{i}] has {} joints, expected 22", j.len()))
    })
}

pub fn robot_motion(
    motion: Option<pb::caption_robot_motion_request::Motion>,
) -> Result<MotionInput, Status> {
    use pb::caption_robot_motion_request::Motion;
    Ok(match motion {
        Some(Motion::Velocities(v)) => MotionInput::RobotVelocities(
            v.frames
                .iter()
                .map(|f| BodyVelocity::new(f.v_forward, f.v_left, f.yaw_rate))
                .collect(),
        ),
        Some(Motion::Tokens(t)) => MotionInput::RobotCodes(t.tokens),
        None => return Err(Status::invalid_argument("give velocities or tokens")),
    })
}

#[cfg(test)]
mod tests {
    //! Whatever a client puts in a request message, the service answers with a request that
    //! passes the checks or with a clear error; nothing panics, nothing is allocated in
    //! proportion to a length before that length is checked.

    use std::sync::OnceLock;

    use proptest::prelude::*;

    use super::*;
    use motionglot_core::engine::generate::GenerateError;
    use motionglot_core::engine::request::TaskRequest;
    use motionglot_core::model::bundle::ModelBundle;
    use motionglot_core::model::presets::{random_bundle, Preset};

    fn bundle() -> &'static ModelBundle {
        static BUNDLE: OnceLock<(tempfile::TempDir, ModelBundle)> = OnceLock::new();
        let (_, bundle) = BUNDLE.get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let bundle = random_bundle(Preset::Tiny, 0)
                .unwrap()
                .write(&dir.path().join("tiny"))
                .unwrap();
            (dir, bundle)
        });
        bundle
    }

    /// Runs the checks and, when they pass, builds the sequences (encoding motions).
    fn answer<T>(request: TaskRequest<T>) -> Result<(), GenerateError> {
        let checked = request.check(bundle())?;
        checked.sequences(bundle()).map(drop)
    }

    fn options() -> impl Strategy<Value = Option<pb::GenerationOptions>> {
        let fields = (
            (
                any::<Option<u32>>(),
                prop_oneof![
                    Just(None),
                    (0u32..6).prop_map(Some),
                    any::<u32>().prop_map(Some)
                ],
            ),
            any::<Option<u64>>(),
            prop_oneof![
                Just(None),
                (0u32..300).prop_map(Some),
                any::<u32>().prop_map(Some)
            ],
            any::<Option<f32>>(),
            any::<Option<u32>>(),
            any::<Option<f32>>(),
            any::<bool>(),
            prop_oneof![
                Just(None),
                (0u32..300).prop_map(Some),
                any::<u32>().prop_map(Some)
            ],
            any::<Option<bool>>(),
        );
        proptest::option::of(fields.prop_map(
            |(
                (n, best_of),
                seed,
                max_tokens,
                temperature,
                top_k,
                top_p,
                greedy,
                min_tokens,
                split_clauses,
            )| {
                pb::GenerationOptions {
                    // Mostly small counts, so that accepted requests stay cheap to build.
                    n: n.map(|n| if n % 4 == 0 { n } else { n % 4 }),
                    seed,
                    max_tokens,
                    temperature,
                    top_k,
                    top_p,
                    greedy,
                    min_tokens,
                    best_of,
                    split_clauses,
                }
            },
        ))
    }

    fn number() -> impl Strategy<Value = f32> {
        prop_oneof![4 => -3.0f32..3.0, 1 => any::<f32>()]
    }

    fn joint() -> impl Strategy<Value = pb::Joint> {
        (number(), number(), number()).prop_map(|(x, y, z)| pb::Joint { x, y, z })
    }

    fn human_motion_message(
    ) -> impl Strategy<Value = Option<pb::caption_human_motion_request::Motion>> {
        use pb::caption_human_motion_request::Motion;
        let frame = prop_oneof![
            4 => proptest::collection::vec(joint(), 22..=22),
            1 => proptest::collection::vec(joint(), 0..30),
        ]
        .prop_map(|joints| pb::HumanFrame { joints });
        proptest::option::of(prop_oneof![
            proptest::collection::vec(frame, 0..24)
                .prop_map(|frames| Motion::Joints(pb::HumanFrames { frames })),
            proptest::collection::vec(number(), 0..263 * 12)
                .prop_map(|values| Motion::Features(pb::FeatureFrames { values })),
            proptest::collection::vec(any::<u32>(), 0..40)
                .prop_map(|tokens| Motion::Tokens(pb::Tokens { tokens })),
        ])
    }

    fn robot_motion_message(
    ) -> impl Strategy<Value = Option<pb::caption_robot_motion_request::Motion>> {
        use pb::caption_robot_motion_request::Motion;
        let velocity =
            (number(), number(), number()).prop_map(|(v_forward, v_left, yaw_rate)| pb::Velocity {
                v_forward,
                v_left,
                yaw_rate,
            });
        proptest::option::of(prop_oneof![
            proptest::collection::vec(velocity, 0..120)
                .prop_map(|frames| Motion::Velocities(pb::Velocities { frames })),
            proptest::collection::vec(0u32..600, 0..40)
                .prop_map(|tokens| Motion::Tokens(pb::Tokens { tokens })),
        ])
    }

    #[test]
    fn well_formed_messages_pass_the_checks() {
        use pb::caption_robot_motion_request::Motion;
        let options = ClientOptions::from(None).params();
        assert!(answer(TaskRequest::robot("walk forward", None, options)).is_ok());
        let velocities = (0..40)
            .map(|_| pb::Velocity {
                v_forward: 0.5,
                v_left: 0.0,
                yaw_rate: 0.1,
            })
            .collect();
        let motion = robot_motion(Some(Motion::Velocities(pb::Velocities {
            frames: velocities,
        })));
        assert!(answer(TaskRequest::caption(motion.unwrap(), options)).is_ok());
        let nan = robot_motion(Some(Motion::Velocities(pb::Velocities {
            frames: vec![
                pb::Velocity {
                    v_forward: f32::NAN,
                    v_left: 0.0,
                    yaw_rate: 0.0
                };
                8
            ],
        })));
        assert!(matches!(
            answer(TaskRequest::caption(nan.unwrap(), options)),
            Err(GenerateError::Invalid(_))
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(96))]

        #[test]
        fn text_requests_are_checked_without_panics(
            text in "\\PC{0,1100}",
            gait in any::<i32>(),
            options in options(),
        ) {
            if let Ok(gait) = gait_of(gait) {
                let _ = answer(TaskRequest::robot(text.clone(), gait, ClientOptions::from(options).params()));
            }
            let _ = answer(TaskRequest::human(text.clone(), ClientOptions::from(options).params()));
            let _ = answer(TaskRequest::answer(text, ClientOptions::from(options).params()));
        }

        #[test]
        fn goal_requests_are_checked_without_panics(
            x in any::<f32>(), y in any::<f32>(), cell in any::<u32>(), options in options(),
        ) {
            let params = ClientOptions::from(options).params();
            let _ = answer(TaskRequest::goal(goal(pb::GoalPoint { x, y }), params));
            let _ = answer(TaskRequest::goal(Goal::Cell(cell), params));
        }

        #[test]
        fn caption_requests_are_checked_without_panics(
            human in human_motion_message(),
            robot in robot_motion_message(),
            options in options(),
        ) {
            let params = ClientOptions::from(options).params();
            if let Ok(motion) = human_motion(human) {
                let _ = answer(TaskRequest::caption(motion, params));
            }
            if let Ok(motion) = robot_motion(robot) {
                let _ = answer(TaskRequest::caption(motion, params));
            }
        }
    }
}
