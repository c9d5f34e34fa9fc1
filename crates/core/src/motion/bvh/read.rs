//! The BVH reader: a parser for files of any skeleton and the forward kinematics that turns
//! their channel values back into joint positions.

use super::rotation::{axis_rotation, matmul, rotate, Mat3, IDENTITY};
use super::{BvhError, Channel};
use crate::motion::human::{Pose, JOINT_COUNT, JOINT_NAMES};
use crate::motion::vec3::{add, Vec3};

/// Error messages quote at most this many characters of an offending token.
const QUOTE_CHARS: usize = 32;

/// One joint of a parsed BVH hierarchy.
#[derive(Debug, Clone, PartialEq)]
pub struct BvhJoint {
    pub name: String,
    /// Index of the parent in [`Bvh::joints`]; parents come before their children.
    pub parent: Option<usize>,
    pub offset: [f64; 3],
    pub channels: Vec<Channel>,
    /// Offset of the End Site, for joints that have one.
    pub end_site: Option<[f64; 3]>,
}

/// A parsed BVH file: hierarchy, frame time and the channel values of every frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Bvh {
    joints: Vec<BvhJoint>,
    frame_time: f64,
    channel_count: usize,
    /// Frame after frame, `channel_count` values each.
    values: Vec<f64>,
}

impl Bvh {
    /// Reads a BVH file of any skeleton (one ROOT). Keywords and channel names are
    /// case-insensitive; the motion values may be split across lines in any way, but their
    /// number must be the frame count times the channel count.
    pub fn parse(text: &str) -> Result<Self, BvhError> {
        let mut tokens = Tokens::new(text);
        tokens.keyword("HIERARCHY")?;
        tokens.keyword("ROOT")?;
        let mut joints: Vec<BvhJoint> = Vec::new();
        // Joints whose closing brace is still to come. An explicit stack rather than
        // recursion, so that deeply nested input cannot overflow the call stack.
        let mut open: Vec<usize> = Vec::new();
        let mut name = tokens.next("a joint name")?.1;
        'hierarchy: loop {
            tokens.keyword("{")?;
            tokens.keyword("OFFSET")?;
            let offset = tokens.vec3()?;
            tokens.keyword("CHANNELS")?;
            let count = tokens.count("a channel count")?;
            let mut channels = Vec::new();
            for _ in 0..count {
                let (line, token) = tokens.next("a channel name")?;
                channels.push(
                    Channel::parse(token).ok_or_else(|| syntax(line, "a channel name", token))?,
                );
            }
            joints.push(BvhJoint {
                name: name.to_owned(),
                parent: open.last().copied(),
                offset,
                channels,
                end_site: None,
            });
            open.push(joints.len() - 1);
            loop {
                const ITEM: &str = "JOINT, End Site or `}`";
                let (line, token) = tokens.next(ITEM)?;
                if token.eq_ignore_ascii_case("JOINT") {
                    name = tokens.next("a joint name")?.1;
                    continue 'hierarchy;
                } else if token.eq_ignore_ascii_case("End") {
                    tokens.keyword("Site")?;
                    tokens.keyword("{")?;
                    tokens.keyword("OFFSET")?;
                    let end_site = tokens.vec3()?;
                    tokens.keyword("}")?;
                    if let Some(joint) = open.last().and_then(|&j| joints.get_mut(j)) {
                        joint.end_site = Some(end_site);
                    }
                } else if token == "}" {
                    open.pop();
                    if open.is_empty() {
                        break 'hierarchy;
                    }
                } else {
                    return Err(syntax(line, ITEM, token));
                }
            }
        }

        tokens.keyword("MOTION")?;
        tokens.keyword("Frames:")?;
        let frames = tokens.count("a frame count")?;
        tokens.keyword("Frame")?;
        tokens.keyword("Time:")?;
        let frame_time = tokens.number("a frame time")?;
        if frame_time <= 0.0 {
            return Err(BvhError::InvalidFrameTime { frame_time });
        }
        let channel_count: usize = joints.iter().map(|joint| joint.channels.len()).sum();
        if channel_count == 0 {
            return Err(BvhError::NoChannels);
        }
        let mut values = Vec::new();
        while let Some(value) = tokens.try_number("a motion value")? {
            values.push(value);
        }
        if frames.checked_mul(channel_count) != Some(values.len()) {
            return Err(BvhError::FrameData {
                frames,
                channels: channel_count,
                values: values.len(),
            });
        }
        Ok(Self {
            joints,
            frame_time,
            channel_count,
            values,
        })
    }

    /// Joints in file order, which is also the order of their channels in each frame.
    pub fn joints(&self) -> &[BvhJoint] {
        &self.joints
    }

    /// Seconds per frame.
    pub fn frame_time(&self) -> f64 {
        self.frame_time
    }

    pub fn channel_count(&self) -> usize {
        self.channel_count
    }

    pub fn frame_count(&self) -> usize {
        self.values.len() / self.channel_count
    }

    /// The channel values of each frame, in file order.
    pub fn frames(&self) -> impl Iterator<Item = &[f64]> + '_ {
        self.values.chunks_exact(self.channel_count)
    }

    /// World positions of every joint (file order) in every frame, by forward kinematics.
    ///
    /// A joint sits at its parent's position plus its offset turned by the parent's
    /// accumulated rotation; its own rotation is the product of its rotation channels in
    /// file order. Position channels replace the offset's coordinate on their axis, so the
    /// root's position channels are its world position, as Blender reads them.
    pub fn joint_positions(&self) -> Vec<Vec<[f64; 3]>> {
        self.frames()
            .map(|frame| {
                let mut values = frame.iter().copied();
                let mut positions: Vec<Vec3<f64>> = Vec::with_capacity(self.joints.len());
                let mut rotations: Vec<Mat3> = Vec::with_capacity(self.joints.len());
                for joint in &self.joints {
                    let mut translation = joint.offset;
                    let mut rotation = IDENTITY;
                    for channel in &joint.channels {
                        let value = values.next().unwrap_or(0.0);
                        match channel {
                            Channel::Position(axis) => translation[axis.index()] = value,
                            Channel::Rotation(axis) => {
                                rotation =
                                    matmul(rotation, axis_rotation(*axis, value.to_radians()));
                            }
                        }
                    }
                    let parent = joint
                        .parent
                        .and_then(|p| Some((*positions.get(p)?, *rotations.get(p)?)));
                    let (position, global) = match parent {
                        Some((origin, frame)) => (
                            add(origin, rotate(frame, translation)),
                            matmul(frame, rotation),
                        ),
                        None => (translation, rotation),
                    };
                    positions.push(position);
                    rotations.push(global);
                }
                positions
            })
            .collect()
    }

    /// The 22 SMPL joint positions of every frame, found by their [`JOINT_NAMES`].
    pub fn to_poses(&self) -> Result<Vec<Pose>, BvhError> {
        let mut index = [0; JOINT_COUNT];
        for (slot, name) in index.iter_mut().zip(JOINT_NAMES) {
            *slot = self
                .joints
                .iter()
                .position(|joint| joint.name == name)
                .ok_or(BvhError::MissingJoint { name })?;
        }
        Ok(self
            .joint_positions()
            .iter()
            .map(|positions| index.map(|i| positions[i].map(|v| v as f32)))
            .collect())
    }
}

fn syntax(line: usize, expected: &'static str, found: &str) -> BvhError {
    BvhError::Syntax {
        line,
        expected,
        found: found.chars().take(QUOTE_CHARS).collect(),
    }
}

/// Whitespace-separated tokens with their 1-based line numbers.
struct Tokens<'a> {
    tokens: Vec<(usize, &'a str)>,
    next: usize,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str) -> Self {
        let tokens = text
            .lines()
            .enumerate()
            .flat_map(|(i, line)| line.split_whitespace().map(move |token| (i + 1, token)))
            .collect();
        Self { tokens, next: 0 }
    }

    fn next(&mut self, expected: &'static str) -> Result<(usize, &'a str), BvhError> {
        let token = self
            .tokens
            .get(self.next)
            .copied()
            .ok_or(BvhError::UnexpectedEnd { expected })?;
        self.next += 1;
        Ok(token)
    }

    fn keyword(&mut self, word: &'static str) -> Result<(), BvhError> {
        let (line, token) = self.next(word)?;
        if token.eq_ignore_ascii_case(word) {
            Ok(())
        } else {
            Err(syntax(line, word, token))
        }
    }

    fn number(&mut self, expected: &'static str) -> Result<f64, BvhError> {
        self.try_number(expected)?
            .ok_or(BvhError::UnexpectedEnd { expected })
    }

    /// `None` at the end of the file; non-finite numbers are errors.
    fn try_number(&mut self, expected: &'static str) -> Result<Option<f64>, BvhError> {
        let Some(&(line, token)) = self.tokens.get(self.next) else {
            return Ok(None);
        };
        self.next += 1;
        match token.parse::<f64>() {
            Ok(value) if value.is_finite() => Ok(Some(value)),
            _ => Err(syntax(line, expected, token)),
        }
    }

    fn count(&mut self, expected: &'static str) -> Result<usize, BvhError> {
        let (line, token) = self.next(expected)?;
        token.parse().map_err(|_| syntax(line, expected, token))
    }

    fn vec3(&mut self) -> Result<Vec3<f64>, BvhError> {
        const COORDINATE: &str = "an offset coordinate";
        Ok([
            self.number(COORDINATE)?,
            self.number(COORDINATE)?,
            self.number(COORDINATE)?,
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::bvh::testing::procedural_motion;
    use crate::motion::bvh::to_bvh;
    use crate::motion::human::FPS;
    use crate::motion::vec3::distance_squared;

    #[test]
    fn reader_follows_the_blender_channel_convention() {
        // Zrotation 90 then Xrotation 90 means R = Rz(90) Rx(90), which takes +Y to +Z;
        // the opposite product would give -X.
        let text = "HIERARCHY\nROOT hips\n{\n OFFSET 5 5 5\n CHANNELS 6 Xposition Yposition \
                    Zposition Zrotation Xrotation Yrotation\n JOINT spine\n {\n  OFFSET 0 1 0\n  \
                    CHANNELS 3 zrotation xrotation yrotation\n  End Site\n  {\n   OFFSET 0 1 0\n  \
                    }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1 2 3 0 0 0 0 0 0\n\
                    1 2 3 90 90 0\n0 0 0\n";
        let bvh = Bvh::parse(text).unwrap();
        assert_eq!(bvh.frame_count(), 2);
        assert_eq!(bvh.joints()[1].end_site, Some([0.0, 1.0, 0.0]));
        let positions = bvh.joint_positions();
        assert_eq!(positions[0][0], [1.0, 2.0, 3.0]);
        assert_eq!(positions[0][1], [1.0, 3.0, 3.0]);
        let spine = positions[1][1];
        assert!(
            distance_squared(spine, [1.0, 2.0, 4.0]) < 1e-24,
            "{spine:?}"
        );
        assert_eq!(
            bvh.to_poses(),
            Err(BvhError::MissingJoint { name: "pelvis" })
        );
    }

    #[test]
    fn malformed_files_are_rejected() {
        let text = to_bvh(&procedural_motion(2), FPS).unwrap();
        let motion = text.find("MOTION").unwrap();
        // Every cut inside the hierarchy is an error, and no cut anywhere panics.
        for (cut, _) in text.char_indices() {
            let result = Bvh::parse(&text[..cut]);
            if cut < motion + 20 {
                assert!(result.is_err(), "a file cut at {cut} parsed");
            }
        }
        let replace = |from: &str, to: &str| Bvh::parse(&text.replacen(from, to, 1));
        assert!(matches!(
            replace("Frames: 2", "Frames: 3"),
            Err(BvhError::FrameData {
                frames: 3,
                channels: 69,
                values: 138
            })
        ));
        assert!(matches!(
            replace("Frames: 2", "Frames: 18446744073709551615"),
            Err(BvhError::FrameData { .. })
        ));
        assert!(matches!(
            replace("Frames: 2", "Frames: -1"),
            Err(BvhError::Syntax {
                expected: "a frame count",
                ..
            })
        ));
        assert!(matches!(
            replace("Frame Time: 0.05", "Frame Time: 0"),
            Err(BvhError::InvalidFrameTime { .. })
        ));
        assert!(matches!(
            replace("Xposition", "Wposition"),
            Err(BvhError::Syntax {
                line: 5,
                expected: "a channel name",
                ..
            })
        ));
        assert!(matches!(
            replace("HIERARCHY", "HIERARCH"),
            Err(BvhError::Syntax { line: 1, .. })
        ));
        let last_value = text.trim_end().rsplit(' ').next().unwrap();
        let end = text.trim_end().len() - last_value.len();
        let nan = format!("{}NaN\n", &text[..end]);
        assert!(matches!(
            Bvh::parse(&nan),
            Err(BvhError::Syntax {
                expected: "a motion value",
                ..
            })
        ));
        let long = format!("{}{}\n", &text[..end], "x".repeat(10_000));
        match Bvh::parse(&long) {
            Err(BvhError::Syntax { found, .. }) => assert_eq!(found.len(), QUOTE_CHARS),
            other => panic!("{other:?}"),
        }
        let no_channels =
            "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 5\nFrame Time: 1\n";
        assert_eq!(Bvh::parse(no_channels), Err(BvhError::NoChannels));
        let deep = format!(
            "HIERARCHY\nROOT a\n{}",
            "{\nOFFSET 0 0 0\nCHANNELS 0\nJOINT b\n".repeat(100_000)
        );
        assert!(matches!(
            Bvh::parse(&deep),
            Err(BvhError::UnexpectedEnd { .. })
        ));
    }
}
