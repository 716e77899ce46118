//! `l2d eval` and `l2d vae show` as a user runs them, with tiny settings (`--set`) so the
//! whole table takes seconds: the table's files and shape, the skip of finished runs on a
//! second invocation, and the VAE picture of a VAE run.

use std::path::Path;

mod common;
use common::{l2d, scratch};

/// Tiny settings: a 30 m route, short episodes, a handful of optimisation steps, a VAE
/// trained on one exploration episode.
const TINY: [&str; 14] = [
    "--set",
    "sim.test_route_length_m=30",
    "--set",
    "sim.time_limit_s=15",
    "--set",
    "learner.optimise_steps=4",
    "--set",
    "learner.batch_size=8",
    "--set",
    "vae.optimise_steps=4",
    "--set",
    "vae.batch_size=8",
    "--set",
    "vae.train_episodes=1",
];

fn eval(out: &Path) -> (i32, String, String) {
    let out_s = out.display().to_string();
    let mut args: Vec<&str> = TINY.to_vec();
    args.extend([
        "eval",
        "--seeds",
        "2",
        "--max-episodes",
        "2",
        "--out",
        &out_s,
    ]);
    l2d(&args)
}

#[test]
fn eval_writes_the_table_and_the_plot_and_skips_finished_runs() {
    let out = scratch("table");
    let (code, stdout, err) = eval(&out);
    assert_eq!(code, 0, "{err}");
    // a progress line per run
    for model in ["random", "zero", "pixels", "vae"] {
        for seed in [1, 2] {
            assert!(
                err.contains(&format!("] {model} seed {seed}: running in")),
                "{model} {seed}: {err}"
            );
            assert!(out.join(format!("s{seed}-{model}/eval.json")).exists());
        }
    }
    let table: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("table.json")).unwrap()).unwrap();
    let rows = table["rows"].as_array().unwrap();
    let models: Vec<&str> = rows.iter().map(|r| r["model"].as_str().unwrap()).collect();
    assert_eq!(models, ["random", "zero", "pixels", "vae"]);
    for r in rows {
        let per_seed = r["per_seed"].as_array().unwrap();
        assert_eq!(per_seed.len(), 2);
        // the mean is the mean of the per-seed values
        let mean = |k: &str| per_seed.iter().map(|p| p[k].as_f64().unwrap()).sum::<f64>() / 2.0;
        assert!((r["test_distance_m"].as_f64().unwrap() - mean("test_distance_m")).abs() < 1e-9);
        assert!(
            (r["test_disengagements"].as_f64().unwrap() - mean("test_disengagements")).abs() < 1e-9
        );
        let learns = matches!(r["model"].as_str(), Some("pixels" | "vae"));
        assert_eq!(r["train_episodes"].is_null(), !learns, "{r}");
        if learns {
            assert!((r["train_episodes"].as_f64().unwrap() - mean("train_episodes")).abs() < 1e-9);
            assert!(r["train_distance_m"].as_f64().unwrap() > 0.0);
            assert!(r["train_time_s"].as_f64().unwrap() > 0.0);
            for p in per_seed {
                let e = p["train_episodes"].as_u64().unwrap();
                assert!((1..=2).contains(&e), "{p}");
                assert!(!p["tests"].as_array().unwrap().is_empty());
            }
        }
    }
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.contains("| Deep RL from VAE |"), "{md}");
    assert_eq!(stdout, md, "the table also goes to stdout");
    let png = std::fs::read(out.join("curves.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");

    // Again: every run is read back, not run, and the table comes out the same.
    let (code, stdout2, err) = eval(&out);
    assert_eq!(code, 0, "{err}");
    assert!(!err.contains("running in"), "{err}");
    assert_eq!(err.matches("done before").count(), 8, "{err}");
    assert_eq!(stdout2, stdout);

    // The VAE run's picture; a pixels run has no VAE.
    let pic = out.join("vae.png");
    let (code, _, err) = l2d(&[
        "vae",
        "show",
        "--run",
        out.join("s1-vae").to_str().unwrap(),
        "--out",
        pic.to_str().unwrap(),
        "--rows",
        "2",
        "--scale",
        "2",
    ]);
    assert_eq!(code, 0, "{err}");
    let bytes = std::fs::read(&pic).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let (code, _, err) = l2d(&[
        "vae",
        "show",
        "--run",
        out.join("s1-pixels").to_str().unwrap(),
        "--out",
        pic.to_str().unwrap(),
    ]);
    assert_ne!(code, 0);
    assert!(
        err.contains("vae.safetensors") && err.contains("--state vae"),
        "{err}"
    );
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn eval_refuses_an_unfinished_run_folder() {
    let out = scratch("unfinished");
    std::fs::create_dir_all(out.join("s1-random")).unwrap();
    let out_s = out.display().to_string();
    let mut args: Vec<&str> = TINY.to_vec();
    args.extend([
        "eval", "--seeds", "1", "--models", "random", "--out", &out_s,
    ]);
    let (code, _, err) = l2d(&args);
    assert_ne!(code, 0);
    assert!(
        err.contains("unfinished run") && err.contains("s1-random"),
        "{err}"
    );
    std::fs::remove_dir_all(&out).ok();
}
