//! `l2d sim render` and `l2d bench` as a user runs them: files written, one-line
//! errors and exit code 2 for bad arguments.

use std::path::PathBuf;

mod common;
use common::l2d;

/// A fresh folder `<temp>/l2d-sim-cli-<pid>-<test>` for one test's files (each test removes
/// its own at the end, so a failing test leaves them to look at).
fn scratch(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("l2d-sim-cli-{}-{test}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn render_writes_a_png_of_the_asked_size() {
    let dir = scratch("render");
    let out = dir.join("frame.png");
    let (code, _, err) = l2d(&[
        "sim",
        "render",
        "--seed",
        "4",
        "--weather",
        "fog",
        "--size",
        "96x48",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let bytes = std::fs::read(&out).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    // IHDR: width and height, big-endian, at bytes 16..24.
    assert_eq!(u32::from_be_bytes(bytes[16..20].try_into().unwrap()), 96);
    assert_eq!(u32::from_be_bytes(bytes[20..24].try_into().unwrap()), 48);
    // Same arguments, same bytes.
    let again = dir.join("frame2.png");
    let (code, _, _) = l2d(&[
        "sim",
        "render",
        "--seed",
        "4",
        "--weather",
        "fog",
        "--size",
        "96x48",
        "--out",
        again.to_str().unwrap(),
    ]);
    assert_eq!(code, 0);
    assert_eq!(bytes, std::fs::read(&again).unwrap());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_render_arguments_give_one_line_and_exit_code_2() {
    let dir = scratch("bad-render");
    let out = dir.join("bad.png");
    let out = out.to_str().unwrap();
    let cases: [(&[&str], &str); 4] = [
        (
            &["sim", "render", "--weather", "snow", "--out", out],
            "unknown weather 'snow' (valid: clear, overcast, dusk, fog, rain)",
        ),
        (&["sim", "render", "--size", "0x64", "--out", out], "--size"),
        (&["sim", "render", "--size", "big", "--out", out], "--size"),
        (
            &["sim", "render", "--out", "/nonexistent-dir/x/frame.png"],
            "/nonexistent-dir/x/frame.png",
        ),
    ];
    for (args, needle) in cases {
        let (code, _, err) = l2d(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    assert!(
        !dir.join("bad.png").exists(),
        "a refused render wrote its file"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bench_prints_json_with_the_sim_figure() {
    let (code, out, err) = l2d(&["bench", "--json", "--only", "sim", "--seconds", "0.2"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect(&out);
    assert!(v["sim_steps_per_s"].as_f64().unwrap() > 0.0, "{v}");
    assert!(v["cores"].as_u64().unwrap() >= 1);
    let (code, _, err) = l2d(&["bench", "--only", "gpu"]);
    assert_eq!(code, 2);
    assert!(err.contains("unknown benchmark 'gpu'"), "{err}");
}

#[test]
fn bench_prints_json_with_the_learner_figures() {
    let (code, out, err) = l2d(&[
        "bench",
        "--json",
        "--only",
        "inference",
        "--input",
        "3x31x35",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect(&out);
    assert!(v["actor_inference_ms"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(v["input"], "3x31x35");
    assert!(v["cores"].as_u64().unwrap() >= 1);
    // the real learner's optimisation, with the hidden knob for a short run
    let (code, out, err) = l2d(&[
        "bench",
        "--json",
        "--only",
        "optimise",
        "--input",
        "3x31x35",
        "--optimise-steps",
        "2",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect(&out);
    assert!(v["optimise_2_steps_s"].as_f64().unwrap() > 0.0, "{v}");
    // the default learner (TD3, LayerNorm, shifts) differs from the paper's DDPG: both timed
    assert!(
        v["optimise_2_steps_configured_s"].as_f64().unwrap() > 0.0,
        "{v}"
    );
    assert!(v["threads"].as_u64().unwrap() >= 1, "{v}");
    let (code, _, err) = l2d(&["bench", "--only", "inference", "--input", "3x2x64"]);
    assert_eq!(code, 2);
    assert!(err.contains("invalid --input '3x2x64'"), "{err}");
}
