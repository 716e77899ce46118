//! `l2d sim roads` as a user runs it on a finished run: the test of the run's own route is
//! the run's test task, bit for bit; other routes are tested the same way; the run folder
//! is left as it was; bad arguments give one line and the right exit code.

mod common;
use common::{l2d, scratch};
use serde_json::Value;

/// A short run (two training episodes on 60 m roads, a test) in a fresh folder.
fn short_run(name: &str) -> std::path::PathBuf {
    let dir = scratch(name);
    let (code, _, err) = l2d(&[
        "run",
        "--tasks",
        "train*2,test",
        "--seed",
        "3",
        "--run-dir",
        dir.to_str().unwrap(),
        "--set",
        "learner.optimise_steps=20",
        "--set",
        "sim.test_route_length_m=60",
    ]);
    assert_eq!(code, 0, "{err}");
    dir
}

/// `l2d sim roads --run RUN EXTRA...`: its exit code and stderr.
fn roads(run: &std::path::Path, extra: &[&str]) -> (i32, String) {
    let mut args = vec!["sim", "roads", "--run", run.to_str().unwrap()];
    args.extend_from_slice(extra);
    let (code, _, err) = l2d(&args);
    (code, err)
}

fn json(path: &std::path::Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn the_runs_own_route_drives_as_its_test_task_and_other_routes_likewise() {
    let run = short_run("roads");
    let summary = json(&run.join("summary.json"));
    let test: Vec<&Value> = summary["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["task"] == "test")
        .collect();
    let disengagements = test.iter().filter(|e| e["disengagement"] == true).count();
    let total: f64 = test.iter().map(|e| e["distance_m"].as_f64().unwrap()).sum();
    let before = std::fs::read(run.join("summary.json")).unwrap();

    let out = run.join("roads.json");
    let (code, err) = roads(
        &run,
        &[
            "--first",
            "3",
            "--count",
            "3",
            "--json",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(code, 0, "{err}");
    let r = json(&out);
    let routes = r["routes"].as_array().unwrap();
    assert_eq!(routes.len(), 3);
    assert_eq!(
        routes
            .iter()
            .map(|d| d["route"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        [3, 4, 5]
    );
    // route 3 is the test route of seed 3: the same drive as the run's test task
    let own = &routes[0];
    assert_eq!(
        own["disengagements"].as_u64().unwrap() as usize,
        disengagements
    );
    assert_eq!(own["first_segment_m"], test[0]["distance_m"]);
    assert!(
        (own["distance_m"].as_f64().unwrap() - total).abs() < 1e-3,
        "{own} vs {total}"
    );
    let clean = routes.iter().filter(|d| d["disengagements"] == 0).count();
    assert_eq!(r["clean"].as_u64().unwrap() as usize, clean);
    for d in routes {
        assert!(d["distance_m"].as_f64().unwrap() > 0.0, "{d}");
        assert!(!d["weather"].as_str().unwrap().is_empty());
    }
    assert!(
        err.contains(&format!(
            "{clean} of 3 routes (3..=5) driven without a disengagement"
        )),
        "{err}"
    );
    assert_eq!(err.lines().filter(|l| l.starts_with("route ")).count(), 3);
    // the run folder is only read
    assert_eq!(before, std::fs::read(run.join("summary.json")).unwrap());

    // a setting over the run's config: the same route in another light
    let (code, err) = roads(
        &run,
        &["--first", "3", "--count", "1", "--set", "sim.weather=dusk"],
    );
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("route 3 (dusk)"), "{err}");
    std::fs::remove_dir_all(&run).ok();
}

#[test]
fn bad_roads_arguments_say_what_is_wrong() {
    let missing = scratch("roads-missing");
    let (code, err) = roads(&missing, &[]);
    assert_eq!(code, 1);
    assert!(
        err.contains("holds no run: config.json is missing"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");

    let run = short_run("roads-args");
    let cases: [(&[&str], &str); 3] = [
        (&["--count", "0"], "invalid --count 0"),
        (&["--config", "x.json"], "drives with the run's config.json"),
        (&["--set", "learner.hidden=9"], "model.safetensors"),
    ];
    for (args, want) in cases {
        let (code, err) = roads(&run, args);
        assert!(err.contains(want), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        let expected = if want == "model.safetensors" { 1 } else { 2 };
        assert_eq!(code, expected, "{args:?}: {err}");
    }
    std::fs::remove_dir_all(&run).ok();
}
