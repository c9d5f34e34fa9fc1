//! The model-developer CLI, run as a user runs it: parity with the original implementations on
//! the shared fixtures, bundles, generation, and clear errors (never a panic) on bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use candle_core::{DType, Device, Tensor};
use serde_json::Value;

fn fixtures() -> Option<PathBuf> {
    let dir = std::env::var_os("MOTIONGLOT_FIXTURES")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures"));
    if dir.is_dir() {
        Some(dir)
    } else if std::env::var_os("MOTIONGLOT_REQUIRE_FIXTURES").is_some() {
        panic!(
            "parity fixtures not found at {} (MOTIONGLOT_REQUIRE_FIXTURES is set)",
            dir.display()
        )
    } else {
        eprintln!("skipping: parity fixtures not found at {}", dir.display());
        None
    }
}

fn motionglot(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_motionglot"))
        .args(args)
        .output()
        .expect("run motionglot")
}

/// Runs a command that must succeed and returns its JSON output.
fn json(args: &[&str]) -> Value {
    let out = motionglot(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

/// Runs a command that must fail cleanly and returns its stderr.
fn failure(args: &[&str]) -> String {
    let out = motionglot(args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{args:?} should fail");
    assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    assert!(stderr.contains("error:"), "{args:?}: {stderr}");
    stderr
}

fn tiny_bundle() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("tiny");
        json(&[
            "bundle",
            "init",
            "--random",
            "--preset",
            "tiny",
            "--out",
            out.to_str().unwrap(),
        ]);
        dir
    })
    .path()
    .join("tiny")
    .leak()
}

fn ids_of(value: &Value) -> Vec<u64> {
    value
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect()
}

fn to_f32(values: &Value) -> Vec<f32> {
    fn walk(v: &Value, out: &mut Vec<f32>) {
        match v {
            Value::Array(items) => items.iter().for_each(|i| walk(i, out)),
            Value::Number(n) => out.push(n.as_f64().unwrap() as f32),
            other => panic!("unexpected {other}"),
        }
    }
    let mut out = Vec::new();
    walk(values, &mut out);
    out
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn flat(t: &Tensor) -> Vec<f32> {
    t.to_dtype(DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

#[test]
fn lm_greedy_matches_hf_generate() {
    let Some(dir) = fixtures() else { return };
    let model = dir.join("hf_gpt2_tiny");
    let io: Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("io.json")).unwrap()).unwrap();
    for seq in ["seq0", "seq1"] {
        let ids: Vec<String> = ids_of(&io[seq]["ids"]).iter().map(u64::to_string).collect();
        let out = json(&[
            "lm",
            "--model",
            model.to_str().unwrap(),
            "--ids",
            &ids.join(","),
            "--max-new-tokens",
            "16",
            "--greedy",
        ]);
        assert_eq!(ids_of(&out["ids"]), ids_of(&io[seq]["greedy16"]), "{seq}");
    }
}

#[test]
fn vq_encode_and_decode_match_t2m_gpt() {
    let Some(dir) = fixtures() else { return };
    let work = tempfile::tempdir().unwrap();
    for name in ["human", "robot"] {
        let stem = format!("t2mgpt_vqvae_{name}_small");
        let arch = dir.join(format!("{stem}.arch.json"));
        let io = candle_core::safetensors::load(
            dir.join(format!("{stem}.io.safetensors")),
            &Device::Cpu,
        )
        .unwrap();
        let input = io["input"].get(0).unwrap();
        let npy = work.path().join(format!("{name}.npy"));
        input.write_npy(&npy).unwrap();
        let expected_codes: Vec<i64> = io["encode_codes"].get(0).unwrap().to_vec1().unwrap();
        let decode_codes: Vec<i64> = io["decode_codes"].to_vec1().unwrap();
        let codes_arg = decode_codes
            .iter()
            .map(i64::to_string)
            .collect::<Vec<_>>()
            .join(",");
        for ext in ["pth", "safetensors"] {
            let ckpt = dir.join(format!("{stem}.{ext}"));
            let args = [
                "--checkpoint",
                ckpt.to_str().unwrap(),
                "--arch",
                arch.to_str().unwrap(),
            ];
            let enc = json(
                &[
                    &["vq", "encode"],
                    &args[..],
                    &["--features", npy.to_str().unwrap()],
                ]
                .concat(),
            );
            let codes: Vec<i64> = ids_of(&enc["codes"]).iter().map(|&c| c as i64).collect();
            assert_eq!(codes, expected_codes, "{stem}.{ext} encode");
            let dec = json(&[&["vq", "decode"], &args[..], &["--codes", &codes_arg]].concat());
            let diff = max_diff(&to_f32(&dec["features"]), &flat(&io["decode_output"]));
            assert!(diff < 1e-4, "{stem}.{ext} decode differs by {diff}");
        }
    }
}

#[test]
fn motion_joints_match_recover_from_ric() {
    let Some(dir) = fixtures() else { return };
    let io = candle_core::safetensors::load(
        dir.join("humanml3d_recover_from_ric.safetensors"),
        &Device::Cpu,
    )
    .unwrap();
    let work = tempfile::tempdir().unwrap();
    let npy = work.path().join("features.npy");
    io["features"].write_npy(&npy).unwrap();
    let out_npy = work.path().join("joints.npy");
    let out = json(&[
        "motion",
        "joints",
        "--features",
        npy.to_str().unwrap(),
        "--out",
        out_npy.to_str().unwrap(),
    ]);
    let expected = flat(&io["joints"]);
    assert!(max_diff(&to_f32(&out["joints"]), &expected) < 1e-5);
    let written = Tensor::read_npy(&out_npy).unwrap();
    assert_eq!(written.dims(), &[40, 22, 3]);
    assert!(max_diff(&flat(&written), &expected) < 1e-5);
}

#[test]
fn every_task_generates_on_a_random_bundle() {
    let bundle = tiny_bundle().to_str().unwrap();
    let run =
        |extra: &[&str]| json(&[&["generate", "--bundle", bundle, "--seed", "7"], extra].concat());
    let robot = run(&[
        "--task",
        "robot",
        "--text",
        "a robot walks forward",
        "-n",
        "2",
    ]);
    assert_eq!(robot["seed"], 7);
    let samples = robot["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 2);
    for s in samples {
        let frames = s["velocities"].as_array().unwrap().len();
        assert_eq!(frames, 4 * s["tokens"].as_array().unwrap().len());
        assert_eq!(s["path"].as_array().unwrap().len(), frames);
        assert!(["trot", "gallop"].contains(&s["gait"].as_str().unwrap()));
    }
    let gallop = run(&["--task", "robot", "--text", "run", "--gait", "gallop"]);
    assert_eq!(gallop["samples"][0]["gait"], "gallop");
    let human = run(&[
        "--task",
        "human",
        "--text",
        "a person waves",
        "--include-features",
    ]);
    let h = &human["samples"][0];
    let joints = h["joints"].as_array().unwrap();
    assert_eq!(joints.len(), 4 * h["tokens"].as_array().unwrap().len());
    assert_eq!(joints[0].as_array().unwrap().len(), 22);
    assert_eq!(h["features"][0].as_array().unwrap().len(), 263);
    run(&[
        "--task",
        "answer",
        "--text",
        "How would someone greet a friend?",
    ]);
    run(&["--task", "goal", "--goal", "2.0,-1.5"]);
    run(&["--task", "goal", "--goal-cell", "400"]);
    let caption = run(&["--task", "caption-robot", "--codes", "1,2,3,4"]);
    assert!(caption["samples"][0]["text"].is_string());
    run(&["--task", "caption-human", "--codes", "5,6,7"]);
    // Same seed, same answer.
    assert_eq!(
        run(&["--task", "goal", "--goal-cell", "3"]),
        run(&["--task", "goal", "--goal-cell", "3"])
    );
}

#[test]
fn captioning_accepts_raw_motion() {
    let bundle = tiny_bundle().to_str().unwrap();
    let work = tempfile::tempdir().unwrap();
    let velocities = work.path().join("v.npy");
    Tensor::ones((16, 3), DType::F32, &Device::Cpu)
        .unwrap()
        .write_npy(&velocities)
        .unwrap();
    json(&[
        "generate",
        "--bundle",
        bundle,
        "--task",
        "caption-robot",
        "--features",
        velocities.to_str().unwrap(),
    ]);
    let features = work.path().join("f.npy");
    Tensor::zeros((12, 263), DType::F32, &Device::Cpu)
        .unwrap()
        .write_npy(&features)
        .unwrap();
    json(&[
        "generate",
        "--bundle",
        bundle,
        "--task",
        "caption-human",
        "--features",
        features.to_str().unwrap(),
    ]);
}

#[test]
fn bad_input_gives_clear_errors() {
    let bundle = tiny_bundle().to_str().unwrap();
    let work = tempfile::tempdir().unwrap();
    let gen = |extra: &[&str]| failure(&[&["generate", "--bundle", bundle], extra].concat());
    assert!(gen(&["--task", "dance", "--text", "x"]).contains("unknown task"));
    assert!(gen(&["--task", "caption-robot", "--codes", "1,128"]).contains("out of range"));
    assert!(gen(&["--task", "goal", "--goal", "9,0"]).contains("outside"));
    assert!(gen(&["--task", "robot"]).contains("--text"));
    assert!(gen(&["--task", "robot", "--text", "go", "--gait", "hop"]).contains("unknown gait"));
    assert!(
        gen(&["--task", "robot", "--text", "go", "-n", "0"]).contains("n must be between 1 and")
    );
    assert!(
        gen(&["--task", "robot", "--text", "go", "--temperature", "0"]).contains("temperature")
    );

    let nan = work.path().join("nan.npy");
    Tensor::new(&[[f32::NAN; 263]; 8], &Device::Cpu)
        .unwrap()
        .write_npy(&nan)
        .unwrap();
    assert!(gen(&[
        "--task",
        "caption-human",
        "--features",
        nan.to_str().unwrap()
    ])
    .contains("NaN"));
    assert!(failure(&["motion", "joints", "--features", nan.to_str().unwrap()]).contains("NaN"));
    let narrow = work.path().join("narrow.npy");
    Tensor::zeros((8, 10), DType::F32, &Device::Cpu)
        .unwrap()
        .write_npy(&narrow)
        .unwrap();
    assert!(failure(&["motion", "joints", "--features", narrow.to_str().unwrap()]).contains("263"));

    let Some(dir) = fixtures() else { return };
    let ckpt = dir.join("t2mgpt_vqvae_robot_small.pth");
    let arch = dir.join("t2mgpt_vqvae_robot_small.arch.json");
    let vq = |extra: &[&str]| {
        failure(
            &[
                &["vq"],
                extra,
                &[
                    "--checkpoint",
                    ckpt.to_str().unwrap(),
                    "--arch",
                    arch.to_str().unwrap(),
                ],
            ]
            .concat(),
        )
    };
    assert!(vq(&["decode", "--codes", "1,99"]).contains("out of range"));
    assert!(vq(&["decode", "--codes", "1,x"]).contains("--codes"));
    assert!(vq(&["encode", "--features", narrow.to_str().unwrap()]).contains("3"));
    assert!(vq(&["encode", "--features", nan.to_str().unwrap()]).contains("NaN"));
    let model = dir.join("hf_gpt2_tiny");
    assert!(
        failure(&["lm", "--model", model.to_str().unwrap(), "--ids", "51694"])
            .contains("outside the vocabulary")
    );
}

/// Copies the tiny bundle so that one file can be broken.
fn broken_copy(edit: impl FnOnce(&Path)) -> (tempfile::TempDir, String) {
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(tiny_bundle()).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), dir.path().join(entry.file_name())).unwrap();
    }
    edit(dir.path());
    let path = dir.path().to_str().unwrap().to_string();
    (dir, path)
}

fn bundle_error(edit: impl FnOnce(&Path)) -> String {
    let (_dir, path) = broken_copy(edit);
    failure(&["bundle", "info", "--bundle", &path])
}

fn edit_tensors(path: &Path, edit: impl FnOnce(&mut std::collections::HashMap<String, Tensor>)) {
    let mut tensors = candle_core::safetensors::load(path, &Device::Cpu).unwrap();
    edit(&mut tensors);
    candle_core::safetensors::save(&tensors, path).unwrap();
}

#[test]
fn broken_bundles_name_the_file_and_the_problem() {
    let e = bundle_error(|d| std::fs::remove_file(d.join("tokenizer.json")).unwrap());
    assert!(e.contains("tokenizer.json: file not found"), "{e}");

    let e = bundle_error(|d| {
        edit_tensors(&d.join("gpt2.safetensors"), |t| {
            t.insert(
                "h.0.mlp.c_fc.weight".into(),
                Tensor::zeros((3, 3), DType::F32, &Device::Cpu).unwrap(),
            );
        })
    });
    assert!(e.contains("gpt2.safetensors") && e.contains("shape"), "{e}");

    let e = bundle_error(|d| {
        edit_tensors(&d.join("vqvae_robot.safetensors"), |t| {
            let w = t["quantizer.codebook"].clone();
            let nan = w.ones_like().unwrap().affine(f64::NAN, 0.0).unwrap();
            t.insert("quantizer.codebook".into(), nan);
        })
    });
    assert!(
        e.contains("vqvae_robot.safetensors")
            && e.contains("quantizer.codebook")
            && e.contains("NaN"),
        "{e}"
    );

    let e = bundle_error(|d| {
        let path = d.join("config.json");
        let mut config: Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        config["gpt"]["vocab_size"] = 50257.into();
        std::fs::write(&path, config.to_string()).unwrap();
    });
    assert!(e.contains("config.json") && e.contains("vocab_size"), "{e}");

    let e = bundle_error(|d| std::fs::write(d.join("config.json"), "{ not json").unwrap());
    assert!(e.contains("config.json"), "{e}");

    let e = bundle_error(|d| {
        std::fs::write(
            d.join("synonyms.tsv"),
            "rearward\tbackward\n3 m\tthree meters\n",
        )
        .unwrap()
    });
    assert!(e.contains("synonyms.tsv") && e.contains("line 2"), "{e}");

    let e =
        bundle_error(|d| std::fs::write(d.join("known_words.txt"), "walk\nturn left\n").unwrap());
    assert!(e.contains("known_words.txt") && e.contains("line 2"), "{e}");
}

#[test]
fn import_assembles_a_bundle_from_checkpoints() {
    let Some(dir) = fixtures() else { return };
    let work = tempfile::tempdir().unwrap();
    // VQ-VAEs whose codebooks fit the published vocabulary: the tiny bundle's, as checkpoints.
    let tiny = tiny_bundle();
    let config: Value =
        serde_json::from_str(&std::fs::read_to_string(tiny.join("config.json")).unwrap()).unwrap();
    let mut args: Vec<String> = ["bundle", "import", "--gpt"].map(String::from).to_vec();
    args.push(dir.join("hf_gpt2_tiny").to_str().unwrap().into());
    for name in ["human", "robot"] {
        let arch = work.path().join(format!("{name}.arch.json"));
        std::fs::write(&arch, config[format!("{name}_vqvae")].to_string()).unwrap();
        args.extend([
            format!("--{name}-vqvae"),
            tiny.join(format!("vqvae_{name}.safetensors"))
                .to_str()
                .unwrap()
                .into(),
        ]);
        args.extend([format!("--{name}-arch"), arch.to_str().unwrap().into()]);
    }
    let out = work.path().join("imported");
    args.extend(["--out".into(), out.to_str().unwrap().into()]);
    let info = json(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(info["vocab_size"], 51694);
    // The imported GPT gives the same greedy tokens as the HF directory it came from.
    let io: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("hf_gpt2_tiny/io.json")).unwrap())
            .unwrap();
    let ids: Vec<String> = ids_of(&io["seq0"]["ids"])
        .iter()
        .map(u64::to_string)
        .collect();
    let lm = json(&[
        "lm",
        "--model",
        out.to_str().unwrap(),
        "--ids",
        &ids.join(","),
        "--max-new-tokens",
        "16",
        "--greedy",
    ]);
    assert_eq!(ids_of(&lm["ids"]), ids_of(&io["seq0"]["greedy16"]));
    json(&[
        "generate",
        "--bundle",
        out.to_str().unwrap(),
        "--task",
        "goal",
        "--goal-cell",
        "1",
        "--seed",
        "1",
    ]);

    // The fixture VQ-VAEs (32 and 16 codes) do not fit a 512/128-code vocabulary: refused.
    let p = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let e = failure(&[
        "bundle",
        "import",
        "--gpt",
        &p("hf_gpt2_tiny"),
        "--human-vqvae",
        &p("t2mgpt_vqvae_human_small.pth"),
        "--human-arch",
        &p("t2mgpt_vqvae_human_small.arch.json"),
        "--robot-vqvae",
        &p("t2mgpt_vqvae_robot_small.safetensors"),
        "--robot-arch",
        &p("t2mgpt_vqvae_robot_small.arch.json"),
        "--out",
        work.path().join("bad").to_str().unwrap(),
    ]);
    assert!(e.contains("nb_code"), "{e}");
}
