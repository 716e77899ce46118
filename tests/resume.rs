//! Runs that survive, as a user runs them: a headless `l2d run` killed with SIGKILL at named
//! moments (during an episode, during optimisation, at each step of a checkpoint write) and
//! resumed with `l2d run --resume DIR` ends with the same weights (bytes of
//! `model.safetensors`), episode records and events as the run that was never killed;
//! undo works across a resume; SIGINT/SIGTERM stop a run with exit code 130/143, resumable;
//! a checkpoint that cannot be written stops the run and leaves the previous one intact;
//! every damaged file is refused with an error naming it; a second process is locked out.
//!
//! The moments are hit deterministically with `L2D_PAUSE_AT=<point>:<n>` (see
//! `l2d_agent::pause`): the process stops there and says so on stderr, then the test acts.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// A tiny run: 16×16 images, two conv layers, 20 optimisation steps, 6 s episodes.
const TINY: &[&str] = &[
    "--seed",
    "3",
    "--set",
    "camera.width=16",
    "--set",
    "camera.height=16",
    "--set",
    "learner.conv_layers=2",
    "--set",
    "learner.optimise_steps=20",
    "--set",
    "learner.batch_size=8",
    "--set",
    "learner.exploration_episodes=1",
    "--set",
    "sim.time_limit_s=6",
    "--set",
    "sim.test_route_length_m=30",
];

/// The task script of the kill tests: training, an undo, more training, a test drive.
const TASKS: &str = "train*2,undo,train,test";

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("l2d-resume-{}-{name}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    dir
}

/// `l2d args...` to the end: exit code and stderr.
fn l2d(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_l2d"))
        .args(args)
        .env_remove("L2D_PAUSE_AT")
        .output()
        .expect("run l2d");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn new_run(dir: &Path, tasks: &str) -> Vec<String> {
    let mut a = vec![
        "run".to_string(),
        "--tasks".into(),
        tasks.into(),
        "--run-dir".into(),
        dir.display().to_string(),
    ];
    a.extend(TINY.iter().map(|s| s.to_string()));
    a
}

fn run_ok(args: &[String]) -> String {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, err) = l2d(&args);
    assert_eq!(code, 0, "l2d {args:?} failed:\n{err}");
    err
}

fn resume(dir: &Path) -> (i32, String) {
    l2d(&["run", "--resume", dir.to_str().unwrap()])
}

/// A process stopped at a pause point.
struct Paused {
    child: Child,
    stderr: mpsc::Receiver<String>,
}

/// Start `l2d args` with `L2D_PAUSE_AT=point` and wait until it has paused there.
fn run_until(args: &[String], point: &str, continue_file: Option<&Path>) -> Paused {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_l2d"));
    cmd.args(args)
        .env("L2D_PAUSE_AT", point)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if let Some(f) = continue_file {
        cmd.env("L2D_CONTINUE_FILE", f);
    }
    let mut child = cmd.spawn().expect("start l2d");
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let mut seen = Vec::new();
    loop {
        match rx.recv_timeout(Duration::from_secs(120)) {
            Ok(line) if line.starts_with("l2d: paused at") => break,
            Ok(line) => seen.push(line),
            Err(_) => {
                child.kill().ok();
                panic!("l2d never paused at {point}:\n{}", seen.join("\n"));
            }
        }
    }
    Paused { child, stderr: rx }
}

impl Paused {
    fn kill(mut self) {
        self.child.kill().expect("SIGKILL");
        self.child.wait().unwrap();
    }

    fn signal(&self, sig: &str) {
        let ok = Command::new("kill")
            .args([&format!("-{sig}"), &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -{sig}");
    }

    /// Wait for the end: exit code and the rest of stderr.
    fn wait(mut self) -> (i32, String) {
        let status = self.child.wait().unwrap();
        let rest: Vec<String> = self.stderr.iter().collect();
        (status.code().unwrap_or(-1), rest.join("\n"))
    }
}

/// Drop the wall-clock fields (`optimise_s` of an episode, `time_s` of the training
/// totals, which counts optimisation time) from a JSON value.
fn without_wall_clock(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.remove("optimise_s");
            m.remove("time_s");
            m.values_mut().for_each(without_wall_clock);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(without_wall_clock),
        _ => {}
    }
}

/// What must be identical between two runs: the weights' bytes, the episode records and
/// the events, but for wall-clock times.
fn outcome(dir: &Path) -> (Vec<u8>, serde_json::Value, Vec<serde_json::Value>) {
    let model = std::fs::read(dir.join("checkpoint/model.safetensors")).unwrap();
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    let mut episodes = summary["episodes"].clone();
    without_wall_clock(&mut episodes);
    let events = std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            without_wall_clock(&mut v);
            v
        })
        .collect();
    (model, episodes, events)
}

fn assert_same(a: &Path, b: &Path, what: &str) {
    let (ma, ea, va) = outcome(a);
    let (mb, eb, vb) = outcome(b);
    assert!(ma == mb, "{what}: model.safetensors differs");
    assert_eq!(ea, eb, "{what}: episode records differ");
    assert_eq!(va, vb, "{what}: events differ");
}

#[test]
fn a_run_killed_at_any_moment_resumes_bit_identical() {
    let reference = scratch("reference");
    run_ok(&new_run(&reference, TASKS));
    let (_, episodes, _) = outcome(&reference);
    assert_eq!(episodes.as_array().unwrap().len(), 4, "{episodes}");
    // Each point with the pass to stop at (the run passes `event` and each save point
    // once per task; the first save is the run's creation).
    let moments = [
        ("step:150", "during the training episode after the undo"),
        (
            "optimise:30",
            "during the optimisation after the second episode",
        ),
        (
            "event:3",
            "after the undo's event line, before its checkpoint",
        ),
        ("save:chunks:3", "after the replay chunks of a checkpoint"),
        ("save:state:4", "after the state file of a checkpoint"),
        (
            "save:committed:5",
            "after a checkpoint's commit, before summary and weights",
        ),
        ("save:derived:2", "after a checkpoint's summary and weights"),
        // The seventh save is `done`'s: killed after it, the run is complete, and the
        // resume must not append a second `done` (found by benches/kill20.sh).
        (
            "save:committed:7",
            "after done's checkpoint commit, before summary and weights",
        ),
        (
            "save:derived:7",
            "after done's checkpoint, summary and weights",
        ),
        (
            "save:state:1",
            "while the run's first checkpoint was written",
        ),
    ];
    for (point, what) in moments {
        let dir = scratch(&point.replace(':', "-"));
        run_until(&new_run(&dir, TASKS), point, None).kill();
        if point == "save:state:1" {
            // No task finished: the folder holds no run yet and starts again.
            let (code, err) = resume(&dir);
            assert_ne!(code, 0, "{what}: {err}");
            assert!(err.contains("config.json is missing"), "{what}: {err}");
            run_ok(&new_run(&dir, TASKS));
        } else {
            let (code, err) = resume(&dir);
            assert_eq!(code, 0, "{what}: resume failed:\n{err}");
        }
        assert_same(&reference, &dir, what);
        std::fs::remove_dir_all(&dir).ok();
    }
    // Killed twice: in an episode, and again in the resumed run's next episode.
    let dir = scratch("twice");
    run_until(&new_run(&dir, TASKS), "step:70", None).kill();
    let resume_args: Vec<String> = ["run", "--resume", dir.to_str().unwrap()]
        .map(String::from)
        .to_vec();
    run_until(&resume_args, "step:100", None).kill();
    let (code, err) = resume(&dir);
    assert_eq!(code, 0, "{err}");
    assert_same(&reference, &dir, "killed twice");
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&reference).ok();
}

/// `learner.ensemble = 2`: undo is exact (the policy after `train*2,undo,train` is the one
/// after `train*2`), a run killed while the members optimise (in parallel) resumes bit-identical,
/// and `l2d sim roads` loads both members and drives the test route as the test task did.
#[test]
fn an_ensemble_undoes_resumes_and_reloads_exactly() {
    let ensemble = |dir: &Path, tasks: &str| {
        let mut a = new_run(dir, tasks);
        a.extend(["--set".to_string(), "learner.ensemble=2".to_string()]);
        a
    };
    let reference = scratch("ens-ref");
    run_ok(&ensemble(&reference, TASKS));
    let plain = scratch("ens-plain");
    run_ok(&ensemble(&plain, "train*2,test"));
    let (rm, re, _) = outcome(&reference);
    assert!(rm == outcome(&plain).0, "undo + redo changed the weights");
    let test_of = |e: &serde_json::Value| -> Vec<serde_json::Value> {
        let e = e.as_array().unwrap();
        e.iter().filter(|e| e["task"] == "test").cloned().collect()
    };
    assert_eq!(test_of(&re), test_of(&outcome(&plain).1));
    // Both members' networks are in the file, the second prefixed.
    let header_len = u64::from_le_bytes(rm[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&rm[8..8 + header_len]).unwrap();
    let names: Vec<&String> = header.as_object().unwrap().keys().collect();
    assert!(names.iter().any(|n| n.starts_with("actor.")), "{names:?}");
    assert!(
        names.iter().any(|n| n.starts_with("member1.actor.")),
        "{names:?}"
    );
    assert!(
        !names.iter().any(|n| n.starts_with("member2.")),
        "{names:?}"
    );
    let single = scratch("ens-single");
    let mut one = new_run(&single, "train*2,test");
    one.extend(["--set".to_string(), "learner.ensemble=1".to_string()]);
    run_ok(&one);
    assert!(
        rm != outcome(&single).0,
        "the ensemble is not the single learner"
    );

    // Optimisation of 20 steps per member, 40 in all: pass 30 is before both have finished.
    let dir = scratch("ens-kill");
    run_until(&ensemble(&dir, TASKS), "optimise:30", None).kill();
    let (code, err) = resume(&dir);
    assert_eq!(code, 0, "resume failed:\n{err}");
    assert_same(&reference, &dir, "killed while the members optimised");

    // sim roads: the run's own route (seed 3) drives as its test task did.
    let (code, err) = l2d(&[
        "sim",
        "roads",
        "--run",
        reference.to_str().unwrap(),
        "--first",
        "3",
        "--count",
        "1",
    ]);
    assert_eq!(code, 0, "{err}");
    let tests = test_of(&re);
    let dis = tests.iter().filter(|e| e["disengagement"] == true).count();
    let want = if dis == 0 {
        "clean".to_string()
    } else {
        format!("{dis} disengagements")
    };
    assert!(
        err.contains("route 3 (") && err.contains(&want),
        "{want}: {err}"
    );
    // A policy of another size refuses the file.
    let (code, err) = l2d(&[
        "sim",
        "roads",
        "--run",
        reference.to_str().unwrap(),
        "--count",
        "1",
        "--set",
        "learner.ensemble=1",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("holds networks this policy does not have"),
        "{err}"
    );
    for d in [reference, plain, single, dir] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn undo_and_more_tasks_work_across_a_resume() {
    let reference = scratch("undo-ref");
    run_ok(&new_run(&reference, "train*2,undo,undo,train"));
    let dir = scratch("undo");
    run_ok(&new_run(&dir, "train*2"));
    // The finished run takes more tasks: both undos reach snapshots saved before the resume.
    let (code, err) = l2d(&[
        "run",
        "--resume",
        dir.to_str().unwrap(),
        "--tasks",
        "undo,undo,train",
    ]);
    assert_eq!(code, 0, "{err}");
    let (_, episodes, events) = outcome(&dir);
    let undone: Vec<bool> = episodes
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["undone"].as_bool().unwrap())
        .collect();
    assert_eq!(undone, [true, true, false]);
    // The reference has one `done` line, the resumed run two (one per process).
    let (rm, re, rv) = outcome(&reference);
    assert!(rm == outcome(&dir).0, "model.safetensors differs");
    assert_eq!(re, episodes);
    let tasks = |v: &[serde_json::Value]| -> Vec<String> {
        v.iter()
            .map(|e| e["task"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(
        tasks(&rv),
        ["train", "train", "undo", "undo", "train", "done"]
    );
    assert_eq!(
        tasks(&events),
        ["train", "train", "done", "undo", "undo", "train", "done"]
    );
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&reference).ok();
}

#[test]
fn sigint_and_sigterm_stop_the_run_resumably_with_130_and_143() {
    let reference = scratch("sig-ref");
    run_ok(&new_run(&reference, "train*2,test"));
    for (sig, code) in [("INT", 130), ("TERM", 143)] {
        let dir = scratch(&format!("sig{sig}"));
        let go = dir.with_extension("go");
        std::fs::remove_file(&go).ok();
        // Paused in the middle of the test drive: the signal arrives, then it steps on.
        let p = run_until(&new_run(&dir, "train*2,test"), "step:150", Some(&go));
        p.signal(sig);
        std::thread::sleep(Duration::from_millis(200));
        std::fs::write(&go, "").unwrap();
        let (got, err) = p.wait();
        assert_eq!(got, code, "SIG{sig}:\n{err}");
        // The interrupted test drive is not part of the run: two finished tasks.
        let (_, episodes, _) = outcome(&dir);
        assert_eq!(episodes.as_array().unwrap().len(), 2, "{episodes}");
        let (c, err) = resume(&dir);
        assert_eq!(c, 0, "{err}");
        assert_same(&reference, &dir, &format!("SIG{sig}"));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::remove_file(&go).ok();
    }
    std::fs::remove_dir_all(&reference).ok();
}

#[test]
fn a_checkpoint_that_cannot_be_written_stops_the_run_and_keeps_the_previous_one() {
    let reference = scratch("full-ref");
    run_ok(&new_run(&reference, "train*2,test"));
    let dir = scratch("full");
    let go = dir.with_extension("go");
    std::fs::remove_file(&go).ok();
    // Paused after the second task's event line: its state file cannot be created (a
    // folder stands in its place, as root ignores permissions).
    let p = run_until(&new_run(&dir, "train*2,test"), "event:2", Some(&go));
    let blocker = dir.join("checkpoint/state-000002.safetensors");
    std::fs::create_dir(&blocker).unwrap();
    std::fs::write(&go, "").unwrap();
    let (code, err) = p.wait();
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("cannot save the run after train")
            && err.contains("state-000002.safetensors")
            && err.contains("the car is stopped"),
        "{err}"
    );
    // Printed once (not also as the log's ERROR line and an `error:` event line).
    assert_eq!(
        err.matches("cannot save the run after train").count(),
        1,
        "{err}"
    );
    std::fs::remove_dir(&blocker).unwrap();
    let (code, err) = resume(&dir);
    assert_eq!(code, 0, "{err}");
    assert_same(&reference, &dir, "after a failed checkpoint");
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_file(&go).ok();
    std::fs::remove_dir_all(&reference).ok();
}

#[test]
fn a_second_process_on_a_run_is_refused() {
    let dir = scratch("lock");
    let go = dir.with_extension("go");
    std::fs::remove_file(&go).ok();
    let p = run_until(&new_run(&dir, "train*2"), "step:90", Some(&go));
    let (code, err) = resume(&dir);
    assert_ne!(code, 0);
    assert!(err.contains("in use by another l2d process"), "{err}");
    let (code, err) = l2d(&new_run(&dir, "train")
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    assert_ne!(code, 0);
    assert!(err.contains("l2d.lock"), "{err}");
    std::fs::write(&go, "").unwrap();
    let (code, err) = p.wait();
    assert_eq!(code, 0, "{err}");
    // A finished run is no place for a new one either.
    let (code, err) = l2d(&new_run(&dir, "train")
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>());
    assert_ne!(code, 0);
    assert!(err.contains("already holds a run"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_file(&go).ok();
}

/// Damage one file of a copy of `good` and resume it: refused, naming the file; the
/// folder is left as it was.
fn refused(good: &Path, name: &str, damage: impl Fn(&Path), needle: &str) {
    let dir = scratch(&format!("damaged-{}", name.replace(['/', '.'], "-")));
    copy_dir(good, &dir);
    damage(&dir);
    let before = listing(&dir);
    let (code, err) = resume(&dir);
    assert_eq!(code, 1, "{name}: {err}");
    let file = dir.join(name);
    assert!(
        err.contains(&file.display().to_string()) && err.contains(needle),
        "{name}: the error should name {} and say {needle:?}:\n{err}",
        file.display()
    );
    let mut after = listing(&dir);
    // The lock records the process id; nothing else changes.
    after.retain(|(n, _)| n != "l2d.log" && n != "l2d.lock");
    let mut before = before;
    before.retain(|(n, _)| n != "l2d.log" && n != "l2d.lock");
    let changed: Vec<&str> = before
        .iter()
        .chain(&after)
        .filter(|f| !(before.contains(f) && after.contains(f)))
        .map(|(n, _)| n.as_str())
        .collect();
    assert!(
        changed.is_empty(),
        "{name}: the refused resume changed {changed:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

/// Every file under `dir` with its bytes.
fn listing(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            if e.path().is_dir() {
                stack.push(e.path());
            } else {
                let name = e.path().strip_prefix(dir).unwrap().display().to_string();
                out.push((name, std::fs::read(e.path()).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// A way to damage a run folder.
type Damage = Box<dyn Fn(&Path)>;

fn edit(path: &Path, f: impl Fn(&mut Vec<u8>)) {
    let mut b = std::fs::read(path).unwrap();
    f(&mut b);
    std::fs::write(path, b).unwrap();
}

fn flip_middle(b: &mut [u8]) {
    let i = b.len() / 2;
    b[i] ^= 0x40;
}

fn truncate_half(b: &mut Vec<u8>) {
    b.truncate(b.len() / 2);
}

#[test]
fn every_damaged_file_is_refused_with_its_name() {
    // A run killed after its third task's event line, before that task's checkpoint: a
    // resume would cut the line, a refused one must not.
    let good = scratch("damaged-good");
    run_until(&new_run(&good, "train*3"), "event:3", None).kill();
    let ckpt = good.join("checkpoint");
    let state = std::fs::read_dir(&ckpt)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .find(|n| n.starts_with("state-"))
        .unwrap();
    let mut chunks: Vec<String> = std::fs::read_dir(ckpt.join("replay"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    chunks.sort();
    let state = format!("checkpoint/{state}");
    let chunk = format!("checkpoint/replay/{}", chunks[0]);
    let at = |name: &str| {
        let name = name.to_string();
        move |d: &Path| d.join(&name)
    };
    let cases: Vec<(&str, Damage, &str)> = vec![
        (
            "checkpoint/manifest.json",
            Box::new(|d| edit(&d.join("checkpoint/manifest.json"), truncate_half)),
            "truncated",
        ),
        (
            "checkpoint/manifest.json",
            Box::new(|d| edit(&d.join("checkpoint/manifest.json"), |b| flip_middle(b))),
            "damaged",
        ),
        (
            "checkpoint/manifest.json",
            Box::new(|d| std::fs::remove_file(d.join("checkpoint/manifest.json")).unwrap()),
            "missing",
        ),
        (
            &state,
            Box::new({
                let p = at(&state);
                move |d| edit(&p(d), |b| flip_middle(b))
            }),
            "checksum mismatch",
        ),
        (
            &state,
            Box::new({
                let p = at(&state);
                move |d| edit(&p(d), truncate_half)
            }),
            "truncated",
        ),
        (
            &chunk,
            Box::new({
                let p = at(&chunk);
                move |d| edit(&p(d), truncate_half)
            }),
            "truncated",
        ),
        (
            &chunk,
            Box::new({
                let p = at(&chunk);
                move |d| edit(&p(d), |b| flip_middle(b))
            }),
            "checksum mismatch",
        ),
        (
            &chunk,
            Box::new({
                let p = at(&chunk);
                move |d| std::fs::remove_file(p(d)).unwrap()
            }),
            "missing",
        ),
        (
            "config.json",
            Box::new(|d| {
                edit(&d.join("config.json"), |b| {
                    let t = String::from_utf8(b.clone()).unwrap();
                    *b = t.replacen("\"seed\": 3", "\"seed\": 4", 1).into_bytes();
                })
            }),
            "differs from the config",
        ),
        (
            "config.json",
            Box::new(|d| edit(&d.join("config.json"), truncate_half)),
            "differs from the config",
        ),
        (
            "events.jsonl",
            Box::new(|d| edit(&d.join("events.jsonl"), truncate_half)),
            "truncated",
        ),
        (
            "events.jsonl",
            Box::new(|d| edit(&d.join("events.jsonl"), |b| b[10] ^= 0x40)),
            "damaged",
        ),
        (
            "summary.json",
            Box::new(|d| edit(&d.join("summary.json"), |b| flip_middle(b))),
            "damaged",
        ),
        (
            "checkpoint/model.safetensors",
            Box::new(|d| edit(&d.join("checkpoint/model.safetensors"), |b| flip_middle(b))),
            "damaged",
        ),
    ];
    for (name, damage, needle) in &cases {
        refused(&good, name, damage, needle);
    }
    // The undamaged copy resumes.
    let (code, err) = resume(&good);
    assert_eq!(code, 0, "{err}");
    std::fs::remove_dir_all(&good).ok();
}

#[test]
fn resume_refuses_config_options_and_a_folder_without_a_run() {
    let dir = scratch("norun");
    let (code, err) = resume(&dir);
    assert_eq!(code, 1);
    assert!(err.contains(&dir.display().to_string()), "{err}");
    let (code, err) = l2d(&["run", "--resume", dir.to_str().unwrap(), "--set", "seed=2"]);
    assert_eq!(code, 2);
    assert!(err.contains("keeps the run's config"), "{err}");
}
