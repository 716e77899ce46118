//! Learning from pixels through the product's own path: `l2d run` with the default config
//! (five DDPG learners with TD3's critics on the camera frames through the paper's conv
//! encoder, driving with their mean action) trains for 10 episodes on seed 1, then drives the
//! 250 m test route; it must average more than twice the zero policy's metres per
//! disengagement on the same route (measured 2026-12-19: no disengagement, 250.0 m, vs 10.9 m,
//! at one thread and at two).
//!
//! About two and a half minutes on the development machine's 2 cores (138 s when quiet,
//! 2026-12-19), so it runs in CI, but only in the default-features invocation of
//! `.ci/run` (the `camera` feature changes nothing here).
//! After 10 episodes the route is clean on most seeds but not on all (see
//! `benches/learning.sh` and the README). `cargo test -p l2d-agent --test learning` checks
//! the same learner on the true lane pose in seconds.

mod common;
use common::{l2d, scratch};

/// Metres per disengagement of the run's test drive, from its summary.json.
fn meters_per_disengagement(dir: &std::path::Path) -> f64 {
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let t = &s["table"]["test"];
    match t["meters_per_disengagement"].as_f64() {
        Some(m) => m,
        None => t["distance_m"].as_f64().unwrap(), // no disengagement: the whole route
    }
}

fn run(dir: &std::path::Path, extra: &[&str]) -> f64 {
    let d = dir.to_str().unwrap();
    let mut args = vec!["run", "--seed", "1", "--run-dir", d];
    args.extend_from_slice(extra);
    let (code, _, err) = l2d(&args);
    assert_eq!(code, 0, "l2d run failed: {err}");
    meters_per_disengagement(dir)
}

#[test]
#[cfg_attr(feature = "camera", ignore = "run by the default-features invocation")]
fn ten_episodes_from_pixels_beat_the_zero_policy() {
    let (zero_dir, learned_dir) = (scratch("pixels-zero"), scratch("pixels-learned"));
    let zero = run(&zero_dir, &["--policy", "zero", "--tasks", "test"]);
    let learned = run(&learned_dir, &["--tasks", "train*10,test"]);
    assert!(
        learned > 2.0 * zero,
        "after 10 training episodes from pixels: {learned:.1} m per disengagement; the zero \
         policy: {zero:.1} m (run folders {} and {})",
        zero_dir.display(),
        learned_dir.display()
    );
    std::fs::remove_dir_all(&zero_dir).ok();
    std::fs::remove_dir_all(&learned_dir).ok();
}
