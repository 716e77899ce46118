//! Learning diagnostics on the simulator: train the learned policy for N episodes from
//! pixels, then drive the test route, printing per-episode figures the run folder does not
//! hold (mean steering command, set-point, |lateral offset|, actor saturation).
//!
//! `cargo run --release -p l2d-agent --example drive_diag -- --seed 1 --episodes 10
//!  [--learner '{"tau": 0.05}'] [--control '{"max_steering_change_per_step": 0.3}']`

use anyhow::{Context, Result, bail};
use l2d_agent::LearnerConfig;
use l2d_agent::policy::{ActionScale, LearnedPolicy, Policy};
use l2d_vehicle::camera::CameraConfig;
use l2d_vehicle::control::ControlConfig;
use l2d_vehicle::sim::{SimConfig, SimVehicle};
use l2d_vehicle::{EpisodeKind, Vehicle};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn merged<T: serde::Serialize + serde::de::DeserializeOwned>(base: &T, patch: &str) -> Result<T> {
    let mut v = serde_json::to_value(base)?;
    let p: serde_json::Value = serde_json::from_str(patch).context("patch is not JSON")?;
    for (k, x) in p.as_object().context("patch is not an object")? {
        v[k] = x.clone();
    }
    Ok(serde_json::from_value(v)?)
}

#[derive(Default)]
struct Stats {
    steps: u32,
    dist: f32,
    steer: f32,
    steer_abs: f32,
    setpoint: f32,
    lat_abs: f32,
}

impl Stats {
    fn line(&self) -> String {
        let n = self.steps.max(1) as f32;
        format!(
            "{:6.1} m {:4} steps  steer {:+.2} |{:.2}|  set-point {:4.1} km/h  |lat| {:.2} m",
            self.dist,
            self.steps,
            self.steer / n,
            self.steer_abs / n,
            self.setpoint / n,
            self.lat_abs / n
        )
    }
}

fn drive(
    veh: &mut SimVehicle,
    policy: &mut Policy,
    kind: EpisodeKind,
    explore: bool,
    scale: &ActionScale,
) -> Result<(Stats, l2d_vehicle::EpisodeEnd)> {
    let mut obs = veh.wait_for_reset(kind)?;
    policy.begin_episode();
    let mut st = Stats::default();
    loop {
        let a = policy.act(&obs, explore, scale)?;
        let step = veh.step(a)?;
        st.steps += 1;
        st.dist += step.reward_m;
        st.steer += step.applied.steering;
        st.steer_abs += step.applied.steering.abs();
        st.setpoint += step.applied.speed_setpoint_kmh;
        st.lat_abs += step.truth.map_or(0.0, |t| t.lateral_offset_m.abs());
        if explore {
            let terminal = step.end.is_some_and(|e| e.is_disengagement());
            policy.remember(
                &obs,
                &step.applied,
                step.reward_m,
                &step.obs,
                terminal,
                scale,
            )?;
        }
        obs = step.obs;
        if let Some(end) = step.end {
            return Ok((st, end));
        }
    }
}

/// The truth-state variant: the same car, roads and safety driver, but the learner reads
/// lateral offset, heading error, measured steering and speed instead of pixels (an MLP),
/// which isolates the RL settings from the vision.
fn truth_scalars(t: Option<l2d_vehicle::GroundTruth>, o: &l2d_vehicle::Observation) -> [f32; 4] {
    let t = t.unwrap_or_default();
    [
        t.lateral_offset_m / 1.5,
        t.heading_error_rad / 0.6,
        o.steering,
        o.speed_kmh / 10.0,
    ]
}

fn drive_truth(
    veh: &mut SimVehicle,
    l: &mut l2d_agent::Learner,
    kind: EpisodeKind,
    explore: bool,
    scale: &ActionScale,
) -> Result<(Stats, l2d_vehicle::EpisodeEnd)> {
    let mut obs = veh.wait_for_reset(kind)?;
    let mut s = truth_scalars(None, &obs);
    l.begin_episode();
    let mut st = Stats::default();
    loop {
        let a = l.act(&l2d_agent::Obs::vector(&s), explore)?;
        let step = veh.step(scale.to_action(&a))?;
        let s2 = truth_scalars(step.truth, &step.obs);
        st.steps += 1;
        st.dist += step.reward_m;
        st.steer += step.applied.steering;
        st.steer_abs += step.applied.steering.abs();
        st.setpoint += step.applied.speed_setpoint_kmh;
        st.lat_abs += step.truth.map_or(0.0, |t| t.lateral_offset_m.abs());
        if explore {
            let terminal = step.end.is_some_and(|e| e.is_disengagement());
            l.remember(
                &l2d_agent::Obs::vector(&s),
                &scale.normalise(&step.applied),
                step.reward_m,
                &l2d_agent::Obs::vector(&s2),
                terminal,
            )?;
        }
        obs = step.obs;
        s = s2;
        let _ = &obs;
        if let Some(end) = step.end {
            return Ok((st, end));
        }
    }
}

fn main() -> Result<()> {
    let mut seed = 1u64;
    let mut episodes = 10u64;
    let mut learner = LearnerConfig::default();
    let mut ctl = ControlConfig::default();
    let mut max_segments = 20u32;
    let mut truth = false;
    let mut sim = SimConfig::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().context("missing value");
        match a.as_str() {
            "--seed" => seed = val()?.parse()?,
            "--episodes" => episodes = val()?.parse()?,
            "--segments" => max_segments = val()?.parse()?,
            "--learner" => learner = merged(&learner, &val()?)?,
            "--control" => ctl = merged(&ctl, &val()?)?,
            "--truth" => truth = true,
            "--sim" => sim = merged(&sim, &val()?)?,
            _ => bail!("unknown argument {a}"),
        }
    }
    let cam = CameraConfig::default();
    let mut veh = SimVehicle::new(&sim, &cam, &ctl, seed);
    let scale = ActionScale {
        max_setpoint_kmh: ctl.max_setpoint_kmh,
    };
    if truth {
        return main_truth(seed, episodes, max_segments, &learner, veh, scale);
    }
    let mut policy = Policy::Learned(Box::new(LearnedPolicy::new(
        &learner, cam.width, cam.height, seed,
    )?));
    let t0 = std::time::Instant::now();
    for e in 0..episodes {
        let (st, end) = drive(
            &mut veh,
            &mut policy,
            EpisodeKind::Train { episode: e },
            true,
            &scale,
        )?;
        print!("train {e:2} {} {}", st.line(), end.label());
        if policy.end_training_episode() {
            let r = policy.optimise(&mut |_| true)?.ddpg.expect("learned");
            print!(
                "  | critic {:.5} q {:.3} td {:.4} actor {:.3} pre-tanh {:.2}",
                r.critic_loss,
                r.q_mean,
                r.td_abs_mean,
                r.actor_loss.unwrap_or(f32::NAN),
                r.actor_pre_tanh_abs.unwrap_or(f32::NAN)
            );
        }
        println!("  [{:.0} s]", t0.elapsed().as_secs_f32());
    }
    let (mut start_m, mut dis, mut first) = (0.0f32, 0u32, None);
    for seg in 0..max_segments {
        let (st, end) = drive(
            &mut veh,
            &mut policy,
            EpisodeKind::Test { start_m },
            false,
            &scale,
        )?;
        if seg < 3 {
            println!("test.{seg} {} {}", st.line(), end.label());
        }
        first.get_or_insert(st.dist);
        start_m += st.dist.max(0.0);
        if !end.is_disengagement() {
            break;
        }
        dis += 1;
    }
    println!(
        "RESULT seed {seed}: first segment {:.1} m, {dis} disengagements, reached {start_m:.1} m",
        first.unwrap_or(0.0)
    );
    Ok(())
}

fn main_truth(
    seed: u64,
    episodes: u64,
    max_segments: u32,
    cfg: &LearnerConfig,
    mut veh: SimVehicle,
    scale: ActionScale,
) -> Result<()> {
    let spec = l2d_agent::ObsSpec {
        image: None,
        scalars: 4,
        action_dim: 2,
    };
    let mut l = l2d_agent::Learner::new(cfg, spec, seed)?;
    for e in 0..episodes {
        let (st, end) = drive_truth(
            &mut veh,
            &mut l,
            EpisodeKind::Train { episode: e },
            true,
            &scale,
        )?;
        print!("train {e:2} {} {}", st.line(), end.label());
        l.end_training_episode();
        if !l.exploring() {
            let r = l.optimise(&mut |_| true)?;
            print!(
                "  | critic {:.5} q {:.3} actor {:.3} pre-tanh {:.2}",
                r.critic_loss,
                r.q_mean,
                r.actor_loss.unwrap_or(f32::NAN),
                r.actor_pre_tanh_abs.unwrap_or(f32::NAN)
            );
        }
        println!();
    }
    // How the critic ranks steering in a few states (car centred, heading errors), speed 8 km/h.
    for (lat, head) in [
        (0.0f32, 0.0f32),
        (0.5, 0.0),
        (-0.5, 0.0),
        (0.0, 0.2),
        (0.0, -0.2),
    ] {
        let s = [lat / 1.5, head / 0.6, 0.0, 0.8];
        let pi = l.policy(&l2d_agent::Obs::vector(&s))?;
        let qs: Vec<String> = [-1.0f32, -0.5, -0.2, 0.0, 0.2, 0.5, 1.0]
            .iter()
            .map(|&st| {
                let q = l
                    .q_value(&l2d_agent::Obs::vector(&s), &[st, pi[1]])
                    .unwrap();
                format!("{q:.3}")
            })
            .collect();
        println!(
            "Q lat {lat:+.1} head {head:+.1}: steer -1..1 [{}]  pi ({:+.2}, {:+.2})",
            qs.join(" "),
            pi[0],
            pi[1]
        );
    }
    let (mut start_m, mut dis, mut first) = (0.0f32, 0u32, None);
    for seg in 0..max_segments {
        let (st, end) = drive_truth(
            &mut veh,
            &mut l,
            EpisodeKind::Test { start_m },
            false,
            &scale,
        )?;
        if seg < 3 {
            println!("test.{seg} {} {}", st.line(), end.label());
        }
        first.get_or_insert(st.dist);
        start_m += st.dist.max(0.0);
        if !end.is_disengagement() {
            break;
        }
        dis += 1;
    }
    println!(
        "RESULT seed {seed}: first segment {:.1} m, {dis} disengagements, reached {start_m:.1} m",
        first.unwrap_or(0.0)
    );
    Ok(())
}
