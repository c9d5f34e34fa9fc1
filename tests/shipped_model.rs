//! The shipped default model: it loads, its config validates, it fits the size budget, and for
//! fixed prompts and seeds its robot motions go the commanded way, held-out words included,
//! goal requests reach the goal cell and waves raise the named hand.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn bundle() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/motionglot-tiny")
}

fn generate(args: &[&str]) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_motionglot"))
        .args(["generate", "--bundle"])
        .arg(bundle())
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn the_shipped_bundle_loads_and_fits_the_budget() {
    let bundle =
        motionglot_core::model::bundle::ModelBundle::load(&bundle(), &candle_core::Device::Cpu)
            .expect("models/motionglot-tiny loads and validates");
    assert!(bundle.config.validate().is_ok());
    assert!(
        bundle.size_on_disk() <= 40_000_000,
        "{} bytes",
        bundle.size_on_disk()
    );
    assert!(
        bundle.dir.join("README.md").is_file(),
        "the model card ships with the model"
    );
}

/// End poses of `n` samples of a text-to-robot prompt.
fn end_poses(text: &str, seed: &str) -> Vec<(f64, f64, f64)> {
    let out = generate(&["--task", "robot", "--text", text, "--seed", seed, "-n", "4"]);
    out["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let p = &s["end_pose"];
            (
                p["x"].as_f64().unwrap(),
                p["y"].as_f64().unwrap(),
                p["heading"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn robot_motion_goes_the_commanded_way() {
    for (x, _, _) in end_poses("walk forward", "1") {
        assert!(x > 0.3, "walk forward ended at x = {x}");
    }
    for (x, _, _) in end_poses("walk backward", "2") {
        assert!(x < -0.3, "walk backward ended at x = {x}");
    }
    for (_, _, heading) in end_poses("turn left", "3") {
        assert!(heading > 0.3, "turn left ended with heading {heading}");
    }
    for (_, _, heading) in end_poses("turn right", "4") {
        assert!(heading < -0.3, "turn right ended with heading {heading}");
    }
}

#[test]
fn sentiment_selects_the_gait() {
    let happy = generate(&[
        "--task",
        "robot",
        "--text",
        "happily walk forward",
        "--seed",
        "5",
        "-n",
        "4",
    ]);
    let calm = generate(&[
        "--task",
        "robot",
        "--text",
        "walk forward",
        "--seed",
        "5",
        "-n",
        "4",
    ]);
    for s in happy["samples"].as_array().unwrap() {
        assert_eq!(s["gait"], "gallop");
    }
    for s in calm["samples"].as_array().unwrap() {
        assert_eq!(s["gait"], "trot");
    }
}

#[test]
fn every_task_answers() {
    let human = generate(&[
        "--task",
        "human",
        "--text",
        "a person waves with their right hand",
        "--seed",
        "1",
    ]);
    assert!(!human["samples"][0]["joints"].as_array().unwrap().is_empty());
    let answer = generate(&[
        "--task",
        "answer",
        "--text",
        "How would someone greet a friend across the street?",
        "--seed",
        "1",
    ]);
    assert!(!answer["samples"][0]["joints"]
        .as_array()
        .unwrap()
        .is_empty());
    let goal = generate(&["--task", "goal", "--goal", "2,0", "--seed", "1"]);
    assert!(goal["samples"][0]["velocities"].as_array().unwrap().len() >= 4);
    let caption = generate(&[
        "--task",
        "caption-robot",
        "--codes",
        "1,2,3,4,5",
        "--seed",
        "1",
        "--greedy",
    ]);
    assert!(!caption["samples"][0]["text"].as_str().unwrap().is_empty());
}

/// Prompts of every task, as the engine builds them, followed by answers the model gave.
fn task_prompts(bundle: &motionglot_core::model::bundle::ModelBundle) -> Vec<Vec<u32>> {
    use motionglot_core::model::template::{Task, TaskInput};
    let text = |t: &str| TaskInput::Text(t.to_string());
    [
        (Task::Robot, text("walk forward, then turn left")),
        (Task::Robot, text("happily walk backward for two meters")),
        (Task::Human, text("a person waves with the right hand")),
        (
            Task::Answer,
            text("How would someone greet a friend across the street?"),
        ),
        (Task::Goal, TaskInput::GoalCell(468)),
        (
            Task::CaptionRobot,
            TaskInput::RobotCodes(vec![3, 17, 17, 40, 5, 5, 9]),
        ),
    ]
    .into_iter()
    .map(|(task, input)| {
        bundle
            .template
            .prompt(&bundle.text, task, &input, None)
            .unwrap()
    })
    .collect()
}

#[test]
fn q8_0_weights_keep_the_shipped_models_choices() {
    use motionglot_core::model::bundle::ModelBundle;
    use motionglot_core::model::gpt2::{logit_agreement, Weights};
    let device = candle_core::Device::Cpu;
    let f32 = ModelBundle::load(&bundle(), &device).unwrap();
    let q8 = ModelBundle::load_with_weights(&bundle(), &device, Weights::Q8_0).unwrap();
    let a = logit_agreement(&f32.gpt, &q8.gpt, &task_prompts(&f32)).unwrap();
    eprintln!("q8_0 vs f32 on the shipped model: {a:?}");
    assert!(a.top1 >= 0.97, "{a:?}");
    assert!(a.max_error <= 0.05 * a.max_logit, "{a:?}");
    assert_eq!(a.clear_disagreements, 0, "{a:?}");
}

/// How many of `samples` pass `check`.
fn passing(samples: &Value, check: impl Fn(&Value) -> bool) -> usize {
    samples
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| check(s))
        .count()
}

fn robot_samples(text: &str, seed: &str) -> Value {
    generate(&["--task", "robot", "--text", text, "--seed", seed, "-n", "8"])["samples"].clone()
}

#[test]
fn held_out_synonyms_are_understood() {
    // Test-only lemmas of the lexicon (crates/lab/data/lexicon/words.tsv): no training or
    // validation text contains them. These two the model gets without the bundle's synonyms
    // (each is made of words it read: "move", "back", "clockwise").
    let back = robot_samples("move back two meters", "21");
    let n = passing(&back, |s| s["end_pose"]["x"].as_f64().unwrap() < -0.3);
    assert!(n >= 6, "\"move back\" went backward in {n} of 8 samples");
    let turn = robot_samples("rotate anticlockwise", "22");
    let n = passing(&turn, |s| s["end_pose"]["heading"].as_f64().unwrap() > 0.3);
    assert!(n >= 6, "\"anticlockwise\" turned left in {n} of 8 samples");
}

#[test]
fn words_around_a_command_leave_it_alone() {
    // "hey", "buddy", "okay", "so" and "thanks" are in no training text and not in the bundle's
    // synonyms: the model reads the command between them.
    let forward = robot_samples("hey buddy, walk forward 2 meters", "5");
    let n = passing(&forward, |s| {
        let (x, y) = (
            s["end_pose"]["x"].as_f64().unwrap(),
            s["end_pose"]["y"].as_f64().unwrap(),
        );
        (1.33..=2.67).contains(&x) && y.abs() < 0.5
    });
    assert!(
        n >= 6,
        "{n} of 8 samples walked 2 m forward (within a third)"
    );
    let left = robot_samples("okay so turn left 90 degrees, thanks", "6");
    let n = passing(&left, |s| {
        (1.05..=2.09).contains(&s["end_pose"]["heading"].as_f64().unwrap())
    });
    assert!(
        n >= 6,
        "{n} of 8 samples turned 90 degrees left (within a third)"
    );
}

#[test]
fn a_chain_of_commands_is_answered_clause_by_clause() {
    // The bundle answers chained clauses one by one (config.json `split_clauses`): each of the
    // three steps ends where it should, amounts within a third.
    let text = "walk forward one meter, then sidestep left one meter, then turn right 90 degrees";
    let out = generate(&["--task", "robot", "--text", text, "--seed", "43", "-n", "8"]);
    assert_eq!(
        out["clauses"],
        serde_json::json!([
            "walk forward one meter",
            "sidestep left one meter",
            "turn right 90 degrees"
        ])
    );
    let n = passing(&out["samples"], |s| {
        let pose = |k: &str| s["end_pose"][k].as_f64().unwrap();
        (0.67..=1.33).contains(&pose("x"))
            && (0.67..=1.33).contains(&pose("y"))
            && (-2.09..=-1.05).contains(&pose("heading"))
    });
    assert!(
        n >= 7,
        "{n} of 8 samples ended 1 m ahead, 1 m left, turned 90 degrees right"
    );
}

/// `generate` without the bundle's synonyms.tsv.
fn robot_samples_as_written(text: &str, seed: &str) -> Value {
    let args = [
        "--task",
        "robot",
        "--text",
        text,
        "--seed",
        seed,
        "-n",
        "8",
        "--no-synonyms",
    ];
    generate(&args)["samples"].clone()
}

#[test]
fn held_out_words_the_model_never_read_are_read_as_synonyms() {
    // "rearward" (a test-only direction word), "halts" and "cheerfully" / "merrily" (test-only
    // mood words) occur in no training text; the bundle's synonyms.tsv reads them as WordNet
    // synonyms the model did read.
    let out = generate(&[
        "--task",
        "robot",
        "--text",
        "walk rearward two meters",
        "--seed",
        "31",
        "-n",
        "8",
    ]);
    assert_eq!(
        out["replaced_words"],
        serde_json::json!([{"word": "rearward", "read_as": "back"}])
    );
    let n = passing(&out["samples"], |s| {
        s["end_pose"]["x"].as_f64().unwrap() < -0.3
    });
    assert!(n >= 6, "\"rearward\" went backward in {n} of 8 samples");
    // "side-step" (test-only) is read in the training texts' spelling, "sidestep".
    let left = robot_samples("side-step to the left", "41");
    let n = passing(&left, |s| s["end_pose"]["y"].as_f64().unwrap() > 0.3);
    assert!(
        n >= 6,
        "\"side-step to the left\" went left in {n} of 8 samples"
    );
    // Written as two words, the compound is read the same way; the model alone turns instead
    // of stepping sideways.
    let sideways = |s: &Value| {
        let end = &s["end_pose"];
        end["y"].as_f64().unwrap() > 0.3 && end["heading"].as_f64().unwrap().abs() < 0.5
    };
    let n = passing(&robot_samples("side step to the left", "41"), sideways);
    assert!(
        n >= 6,
        "\"side step to the left\" stepped left in {n} of 8 samples"
    );
    let alone = passing(
        &robot_samples_as_written("side step to the left", "41"),
        sideways,
    );
    assert!(
        alone < n,
        "\"side step to the left\" stepped left in {alone} of 8 samples without synonyms"
    );
    // "halts" is a form of the test-only "halt": the thesaurus's inflected rows read it as
    // the training texts' "stops".
    let still = |s: &Value| {
        let end = &s["end_pose"];
        ["x", "y", "heading"]
            .iter()
            .all(|axis| end[*axis].as_f64().unwrap().abs() < 0.2)
    };
    let n = passing(&robot_samples("halts for two seconds", "51"), still);
    assert!(n >= 6, "\"halts\" stood still in {n} of 8 samples");
    let alone = passing(
        &robot_samples_as_written("halts for two seconds", "51"),
        still,
    );
    assert!(
        alone < n,
        "\"halts\" stood still in {alone} of 8 samples without synonyms"
    );
    for (text, seed) in [
        ("cheerfully walk forward", "32"),
        ("merrily walk forward", "33"),
    ] {
        let gallops = |samples: &Value| passing(samples, |s| s["gait"] == "gallop");
        let n = gallops(&robot_samples(text, seed));
        assert!(n >= 6, "{text:?} galloped in {n} of 8 samples");
        // The model alone does not know the word: the synonym is what selects the gait.
        let alone = gallops(&robot_samples_as_written(text, seed));
        assert!(
            alone < n,
            "{text:?} galloped in {alone} of 8 samples without synonyms"
        );
    }
}

#[test]
fn goal_requests_reach_the_goal_cell_held_out_cells_included() {
    use motionglot_core::motion::robot::GoalGrid;
    let grid = GoalGrid::default();
    // Two metres ahead: a cell of the training pairs; and the test-only cell nearest (2, 1).
    let seen = grid.cell_of(2.25, 0.25).unwrap();
    assert!(!motionglot_lab::data::is_held_out_cell(seen));
    let distance_to = |c: u32, x: f32, y: f32| {
        let (cx, cy) = grid.cell_center(c).unwrap();
        (x - cx).hypot(y - cy)
    };
    let held_out = (0..grid.cell_count())
        .filter(|&c| motionglot_lab::data::is_held_out_cell(c))
        .min_by(|&a, &b| distance_to(a, 2.0, 1.0).total_cmp(&distance_to(b, 2.0, 1.0)))
        .unwrap();
    for (cell, seed) in [(seen, "24"), (held_out, "25")] {
        let goal = |replan: &str, samples: &str| {
            generate(&[
                "--task",
                "goal",
                "--goal-cell",
                &cell.to_string(),
                "--seed",
                seed,
                "-n",
                samples,
                "--replan-tokens",
                replan,
            ])
        };
        // In receding horizon (the service's default) most samples end inside the 0.5 m cell.
        let planned = goal("4", "8");
        let reached = passing(&planned["samples"], |s| s["goal"]["reached"] == true);
        assert!(
            reached >= 5,
            "cell {cell}: {reached} of 8 samples reached it"
        );
        // The model alone, open loop, rarely lands in the cell but more often than not heads
        // for it (16 samples: for the held-out cell, 1.5 m away, it is about three in five).
        let open = goal("0", "16");
        let start = distance_to(cell, 0.0, 0.0);
        let nearer = passing(&open["samples"], |s| {
            let end = &s["end_pose"];
            let (x, y) = (end["x"].as_f64().unwrap(), end["y"].as_f64().unwrap());
            distance_to(cell, x as f32, y as f32) < start
        });
        assert!(
            nearer > 8,
            "cell {cell}: {nearer} of 16 open-loop samples ended nearer than the start"
        );
    }
}

#[test]
fn a_wave_raises_the_named_hand_above_the_shoulder() {
    // SMPL joints: 16 / 17 shoulders, 20 / 21 wrists (left / right); y is up.
    for (text, shoulder, wrist) in [
        ("a person waves with their right hand", 17, 21),
        ("a person waves with the left hand", 16, 20),
    ] {
        let out = generate(&["--task", "human", "--text", text, "--seed", "26", "-n", "8"]);
        let n = passing(&out["samples"], |s| {
            s["joints"].as_array().unwrap().iter().any(|frame| {
                let y = |j: usize| frame[j][1].as_f64().unwrap();
                y(wrist) > y(shoulder)
            })
        });
        assert!(
            n >= 6,
            "{text:?}: the hand rose above the shoulder in {n} of 8 samples"
        );
    }
}

#[test]
fn a_light_verb_with_the_noun_of_an_act_is_read_as_its_verb() {
    // "takes a leap" is a test-only phrasing of a jump; the synonyms read it as "leaps", a
    // training word. Read as written, the pelvis barely leaves its standing height.
    let rise = |out: &Value| -> Vec<f64> {
        out["samples"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                let joints = s["joints"].as_array().unwrap();
                let pelvis_height = |frame: &Value| frame[0][1].as_f64().unwrap();
                let highest = joints.iter().map(pelvis_height).fold(f64::MIN, f64::max);
                highest - pelvis_height(&joints[0])
            })
            .collect()
    };
    let text = "a person takes a leap forward";
    let args = ["--task", "human", "--text", text, "--seed", "26", "-n", "8"];
    let out = generate(&args);
    assert_eq!(
        out["replaced_words"],
        serde_json::json!([{"word": "takes a leap", "read_as": "leaps"}])
    );
    let jumps = rise(&out).iter().filter(|&&r| r > 0.12).count();
    assert!(jumps >= 6, "the pelvis rose 0.12 m in {jumps} of 8 samples");
    let as_written = generate(&[&args[..], &["--no-synonyms"]].concat());
    let jumps = rise(&as_written).iter().filter(|&&r| r > 0.12).count();
    assert!(jumps <= 2, "as written, {jumps} of 8 samples jumped");
}

#[test]
fn words_the_model_never_read_and_has_no_synonym_for_are_left_out() {
    // "helps" is in no training text and has no synonym among them: read, its pieces end like
    // "hops" and "leaps"; the bundle's known_words.txt leaves it out, as it does "whilst" and
    // "humming" here.
    let answer = generate(&[
        "--task",
        "answer",
        "--text",
        "Which motion helps a person greet a friend across the street?",
        "--seed",
        "1",
    ]);
    let left_out = |out: &Value| -> Vec<String> {
        out["replaced_words"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["read_as"] == "")
            .map(|r| r["word"].as_str().unwrap().to_owned())
            .collect()
    };
    assert!(left_out(&answer).contains(&"helps".to_owned()), "{answer}");
    let out = generate(&[
        "--task",
        "robot",
        "--text",
        "walk back two meters whilst humming",
        "--seed",
        "31",
        "-n",
        "8",
    ]);
    assert_eq!(left_out(&out), ["whilst", "humming"]);
    let n = passing(&out["samples"], |s| {
        s["end_pose"]["x"].as_f64().unwrap() < -0.3
    });
    assert!(n >= 6, "went backward in {n} of 8 samples");
}
