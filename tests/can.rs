//! The CAN car through the binary: a zero-policy test drive over `--can-interface sim`
//! against the direct simulator, its candump log, and the fast failures of a missing CAN
//! interface and a missing camera.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use l2d_vehicle::can::candump::read_log;
use l2d_vehicle::can::protocol::{self, Decoder, Node};

fn l2d(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_l2d"))
        .args(args)
        .output()
        .expect("the l2d binary runs")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("l2d-can-cli-{}-{name}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn summary(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn a_zero_policy_drive_over_the_sim_bus_matches_the_direct_simulator() {
    let dir = tmp("drive");
    let log = dir.join("bus.log");
    let (can_dir, sim_dir) = (dir.join("can"), dir.join("sim"));
    let common = ["run", "--policy", "zero", "--tasks", "test", "--seed", "3"];
    let can_dir_s = can_dir.display().to_string();
    let log_s = log.display().to_string();
    let mut args = common.to_vec();
    args.extend([
        "--vehicle",
        "can",
        "--can-interface",
        "sim",
        "--can-log",
        &log_s,
        "--run-dir",
        &can_dir_s,
    ]);
    let o = l2d(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let sim_dir_s = sim_dir.display().to_string();
    let mut args = common.to_vec();
    args.extend(["--vehicle", "sim", "--run-dir", &sim_dir_s]);
    let o = l2d(&args);
    assert!(o.status.success(), "{}", stderr(&o));

    let (can, sim) = (summary(&can_dir), summary(&sim_dir));
    let dist = |s: &serde_json::Value| s["table"]["test"]["distance_m"].as_f64().unwrap();
    let first = |s: &serde_json::Value| s["episodes"][0]["distance_m"].as_f64().unwrap();
    assert!(
        (dist(&can) - dist(&sim)).abs() < 1.0,
        "test distance over CAN {} m, direct {} m",
        dist(&can),
        dist(&sim)
    );
    assert!(
        (first(&can) - first(&sim)).abs() < 1.0,
        "first episode over CAN {} m, direct {} m",
        first(&can),
        first(&sim)
    );
    assert_eq!(
        can["episodes"][0]["end"], "disengaged:steering_override",
        "the simulated driver's takeover arrives over CAN"
    );

    // The log: candump lines, every frame valid, both directions, counters in sequence.
    let text = std::fs::read_to_string(&log).unwrap();
    let line = |l: &str| {
        let (ts, rest) = l.split_once(") ").unwrap();
        let ts = ts.strip_prefix('(').unwrap();
        let (s, us) = ts.split_once('.').unwrap();
        assert!(
            s.len() >= 10
                && us.len() == 6
                && (s.to_owned() + us).bytes().all(|b| b.is_ascii_digit()),
            "{l}"
        );
        let (iface, frame) = rest.split_once(' ').unwrap();
        assert_eq!(iface, "sim");
        let (id, data) = frame.split_once('#').unwrap();
        assert_eq!(id.len(), 3, "{l}");
        assert_eq!(data.len(), 16, "{l}");
        assert!(
            frame.bytes().all(|b| b == b'#' || b.is_ascii_hexdigit()),
            "{l}"
        );
    };
    text.lines().for_each(line);
    let recs = read_log(&log).unwrap();
    let (mut from_car, mut to_car) = (Decoder::new(Node::L2d), Decoder::new(Node::Dbw));
    for r in &recs {
        let sender = protocol::parse(&r.frame).unwrap().msg.spec().sender;
        let d = if sender == Node::Dbw {
            &mut from_car
        } else {
            &mut to_car
        };
        d.decode(&r.frame).unwrap();
    }
    assert!(from_car.accepted() > 10_000 && to_car.accepted() > 10_000);
    assert!(recs.windows(2).all(|w| w[0].time_us <= w[1].time_us));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_missing_can_interface_fails_fast_naming_it() {
    let dir = tmp("can0");
    let d = dir.join("run").display().to_string();
    let start = Instant::now();
    let o = l2d(&[
        "run",
        "--policy",
        "zero",
        "--tasks",
        "test",
        "--vehicle",
        "can",
        "--can-interface",
        "can0",
        "--run-dir",
        &d,
    ]);
    assert!(start.elapsed() < Duration::from_secs(5));
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("CAN interface can0"), "{e}");
    assert!(e.contains("ip link show can0"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_missing_camera_fails_fast_naming_it() {
    if Path::new("/dev/video7").exists() {
        return;
    }
    let dir = tmp("cam7");
    let d = dir.join("run").display().to_string();
    let start = Instant::now();
    let o = l2d(&[
        "run",
        "--policy",
        "zero",
        "--tasks",
        "test",
        "--vehicle",
        "can",
        "--can-interface",
        "can0",
        "--camera",
        "7",
        "--run-dir",
        &d,
    ]);
    assert!(start.elapsed() < Duration::from_secs(5));
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("camera 7: no such V4L2 device (/dev/video7); cameras found: "),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// The soak's CI slice: two simulated minutes (about 30 episodes, every fault at least
/// once) with a fixed seed, every reaction on time; its JSON table has a row per fault.
#[test]
fn the_fault_soak_passes_with_every_fault_on_time() {
    let dir = tmp("soak");
    let json = dir.join("soak.json");
    let o = l2d(&[
        "soak",
        "--minutes",
        "2",
        "--seed",
        "7",
        "--json",
        json.to_str().unwrap(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{out}\n{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), l2d_vehicle::can::soak::Fault::ALL.len());
    for r in rows {
        assert!(r["count"].as_u64().unwrap() >= 1, "{r}");
        assert_eq!(r["misses"], 0, "{r}");
        assert!(
            r["worst_latency_ms"].as_f64().unwrap() <= r["deadline_ms"].as_f64().unwrap(),
            "{r}"
        );
        assert!(out.contains(r["fault"].as_str().unwrap()), "{out}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The soak fails (exit 1, naming the fault) when a reaction does not come: here the
/// policy watchdog is set beyond the soak's 3 s window.
#[test]
fn the_fault_soak_fails_when_a_reaction_is_missing() {
    let o = l2d(&[
        "soak",
        "--minutes",
        "2",
        "--seed",
        "7",
        "--set",
        "can.policy_timeout_ms=5000",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("policy_stall"), "{}", stderr(&o));
    let o = l2d(&["soak", "--minutes", "0"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}
